"""Modal analysis of a mechanical model: frequencies, damping ratios, shapes, dominant DOF."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class Modes:
    """Normal modes, sorted by frequency.

    ``shapes[:, r]`` is mode r over ``dofs`` (mass-normalized for undamped modes).
    ``dominant[r]`` names the DOF holding most of the mode's kinetic energy
    (``"tst.pitch"``), with that share in ``dominant_share[r]``; a mode that lives in a
    filter rather than the mechanics is named by its state. ``stable[r]`` is False for
    a mode that grows (an inverted pendulum, a loop with the wrong sign).
    """

    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    stable: np.ndarray
    shapes: np.ndarray
    dofs: list[str]
    dominant: list[str]
    dominant_share: np.ndarray

    def __len__(self) -> int:
        return len(self.frequency_hz)

    def to_dict(self) -> dict:
        """``{"modes": [...]}``, one plain dict per mode (for JSON)."""
        return {"modes": [{"frequency_hz": float(f), "damping_ratio": _finite(z), "dominant": d,
                 "dominant_share": float(s), "stable": bool(ok)}
                for f, z, ok, d, s in zip(self.frequency_hz, self.damping_ratio, self.stable,
                                          self.dominant, self.dominant_share)]}

    def __str__(self) -> str:
        rows = [f"{'mode':>4} {'frequency (Hz)':>15} {'damping':>10}  dominant DOF (energy share)"]
        for r, (f, z, ok, d, s) in enumerate(zip(self.frequency_hz, self.damping_ratio, self.stable,
                                                 self.dominant, self.dominant_share), 1):
            flag = "" if ok else "  UNSTABLE"
            rows.append(f"{r:>4} {f:>15.5f} {z:>10.3g}  {d} ({s:.0%}){flag}")
        return "\n".join(rows)


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def modal_analysis(mass: np.ndarray, stiffness: np.ndarray, damping: np.ndarray | None,
                   dofs: list[str]) -> Modes:
    """Undamped modes of (M, K); damping ratios phi' C phi / (2 omega), which is first
    order in the damping and exact for damping that is diagonal in the modes."""
    k = 0.5 * (stiffness + stiffness.T)
    eigenvalue, shapes = scipy.linalg.eigh(k, mass)
    omega = np.sqrt(np.abs(eigenvalue))
    if damping is None or not np.any(damping):
        zeta = np.zeros_like(omega)
    else:
        modal_c = np.einsum("ir,ij,jr->r", shapes, damping, shapes)
        with np.errstate(divide="ignore", invalid="ignore"):
            zeta = np.where(omega > 0, modal_c / (2 * omega), np.nan)
    energy = shapes * (mass @ shapes)
    top = np.argmax(energy, axis=0)
    return Modes(omega / (2 * np.pi), zeta, eigenvalue >= 0, shapes, list(dofs),
                 [dofs[i] for i in top], energy[top, np.arange(len(top))])


def statespace_modes(a: np.ndarray, mass: np.ndarray, dofs: list[str], states: list[str]) -> Modes:
    """Modes from the eigenvalues of a state matrix whose first states are the
    positions and velocities of ``dofs`` (as every model of this package orders them):
    frequency |lambda| / 2 pi, damping -Re(lambda) / |lambda|; one per complex pair."""
    lam, vec = scipy.linalg.eig(a)
    keep = lam.imag >= -1e-12 * np.maximum(np.abs(lam), 1e-300)
    lam, vec = lam[keep], vec[:, keep]
    order = np.argsort(np.abs(lam))
    lam, vec = lam[order], vec[:, order]
    n = len(dofs)
    # kinetic-energy-like share on the DOFs: |lambda x|^2 weighted by M (velocity part)
    velocity = vec[n:2 * n]
    energy = np.real(np.conj(velocity) * (mass @ velocity))
    total = np.sum(np.abs(vec) ** 2, axis=0)
    mechanical = np.sum(np.abs(vec[: 2 * n]) ** 2, axis=0) / total
    names, shares = [], []
    for r in range(len(lam)):
        if mechanical[r] > 0.5 and np.sum(energy[:, r]) > 0:
            i = int(np.argmax(energy[:, r]))
            names.append(dofs[i])
            shares.append(float(energy[i, r] / np.sum(energy[:, r])))
        else:
            i = int(np.argmax(np.abs(vec[:, r])))
            names.append(states[i])
            shares.append(float(np.abs(vec[i, r]) ** 2 / total[r]))
    wn = np.abs(lam)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.where(wn > 0, -lam.real / wn, np.nan)
    # an undamped mode of a closed loop comes out with Re(lambda) ~ 1e-9 |lambda| of rounding
    return Modes(wn / (2 * np.pi), zeta, lam.real <= 1e-8 * np.maximum(wn, 1.0), vec[:n], list(dofs),
                 names, np.array(shares))
