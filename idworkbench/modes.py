"""Modal analysis of a mechanical model: frequencies, damping ratios, shapes, dominant DOF."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class Modes:
    """Normal modes, sorted by frequency.

    ``shapes[:, r]`` is mode r, mass-normalized (shape' M shape = 1), over ``dofs``.
    ``dominant[r]`` names the DOF holding most of the mode's kinetic energy
    (``"tst.pitch"``), with that share in ``dominant_share[r]``. A negative
    ``eigenvalue`` (rad^2/s^2) is an unstable (inverted-pendulum) mode.
    """

    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    eigenvalue: np.ndarray
    shapes: np.ndarray
    dofs: list[str]
    dominant: list[str]
    dominant_share: np.ndarray

    def __len__(self) -> int:
        return len(self.frequency_hz)

    def records(self) -> list[dict]:
        """One plain dict per mode (for JSON)."""
        return [{"frequency_hz": float(f), "damping_ratio": _finite(z), "dominant": d,
                 "dominant_share": float(s), "stable": bool(e >= 0)}
                for f, z, e, d, s in zip(self.frequency_hz, self.damping_ratio, self.eigenvalue,
                                         self.dominant, self.dominant_share)]

    def __str__(self) -> str:
        rows = [f"{'mode':>4} {'frequency (Hz)':>15} {'damping':>10}  dominant DOF (energy share)"]
        for r, (f, z, e, d, s) in enumerate(zip(self.frequency_hz, self.damping_ratio, self.eigenvalue,
                                                self.dominant, self.dominant_share), 1):
            flag = "  UNSTABLE" if e < 0 else ""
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
    return Modes(omega / (2 * np.pi), zeta, eigenvalue, shapes, list(dofs),
                 [dofs[i] for i in top], energy[top, np.arange(len(top))])
