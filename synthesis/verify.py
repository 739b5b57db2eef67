"""Verification of a controller independent of the LMIs that designed it.

- :func:`closed_loop`: the lower linear-fractional transformation of a generalized
  plant and a controller u = K y;
- :func:`hinf_norm`: the H-infinity norm by the Hamiltonian-based two-step algorithm of
  Boyd-Balakrishnan / Bruinsma-Steinbuch (imaginary-axis eigenvalues of a Hamiltonian
  matrix locate the frequencies where the largest singular value crosses a level);
- :func:`h2_norm`: the H2 norm from the controllability gramian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errors import SynthesisError
from .plant import GeneralizedPlant

VERIFY_SLACK = 1e-6    # relative excess of a recomputed norm over its LMI bound still taken as within it


@dataclass(frozen=True)
class Controller:
    """A continuous-time controller u = K(s) y: x' = A x + B y, u = C x + D y.

    ``inputs`` are the measurement names it reads, ``outputs`` the control names it drives."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    @property
    def order(self) -> int:
        return self.A.shape[0]

    @property
    def unstable_poles(self) -> int:
        """Poles of the controller alone with Re >= 0: it runs open loop whenever a loop
        is switched off or saturates, so a real-time system wants none."""
        return int(np.sum(np.linalg.eigvals(self.A).real >= 0)) if self.order else 0

    def statespace(self):
        import control
        return control.ss(self.A, self.B, self.C, self.D, inputs=list(self.inputs) or None,
                          outputs=list(self.outputs) or None, name="controller")

    def response(self, freq_hz) -> np.ndarray:
        """[f, output, input] complex response."""
        return np.moveaxis(self.statespace().horner(2j * np.pi * np.asarray(freq_hz, dtype=float)), -1, 0)

    def __str__(self) -> str:
        return f"Controller: order {self.order}, {len(self.inputs) or self.B.shape[1]} in, " \
               f"{len(self.outputs) or self.C.shape[0]} out"


@dataclass(frozen=True)
class ClosedLoop:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def closed_loop(plant: GeneralizedPlant, k: Controller) -> ClosedLoop:
    """w -> z with u = K y closed (D22 handled exactly: the loop must be well posed)."""
    n, nw, nu, nz, ny = plant.sizes
    nk = k.order
    m = np.eye(nu) - k.D @ plant.D22
    try:
        mi = np.linalg.inv(m)
    except np.linalg.LinAlgError as err:
        raise SynthesisError("the loop is not well posed: I - Dk D22 is singular") from err
    # u = mi (Ck xk + Dk (C2 x + D21 w)); y = C2 x + D21 w + D22 u
    u_x, u_k, u_w = mi @ k.D @ plant.C2, mi @ k.C, mi @ k.D @ plant.D21
    y_x, y_k, y_w = plant.C2 + plant.D22 @ u_x, plant.D22 @ u_k, plant.D21 + plant.D22 @ u_w
    a = np.block([[plant.A + plant.B2 @ u_x, plant.B2 @ u_k],
                  [k.B @ y_x, k.A + k.B @ y_k]]) if nk else plant.A + plant.B2 @ u_x
    b = np.vstack([plant.B1 + plant.B2 @ u_w, k.B @ y_w]) if nk else plant.B1 + plant.B2 @ u_w
    c = np.hstack([plant.C1 + plant.D12 @ u_x, plant.D12 @ u_k]) if nk else plant.C1 + plant.D12 @ u_x
    d = plant.D11 + plant.D12 @ u_w
    return ClosedLoop(a, b, c, d)


def spectral_abscissa(a: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvals(a).real)) if a.size else -np.inf


def is_stable(a: np.ndarray) -> bool:
    return spectral_abscissa(a) < 0


def hinf_norm(a, b, c, d, rtol: float = 1e-7) -> tuple[float, float]:
    """H-infinity norm and the frequency (rad/s) where it is reached, of a stable system.

    Two-step algorithm: the lower bound from the largest singular value at candidate
    frequencies; the Hamiltonian at (1 + 2 rtol) times that bound has imaginary
    eigenvalues exactly where sigma_max crosses the level; their midpoints are the
    next candidates; stop when there are none (then the bound is within rtol)."""
    if not is_stable(a):
        return np.inf, np.nan
    n = a.shape[0]
    if n == 0:
        return float(np.linalg.norm(d, 2)) if d.size else 0.0, 0.0

    def sigma(w):
        return np.linalg.norm(c @ np.linalg.solve(1j * w * np.eye(n) - a, b) + d, 2)

    poles = np.linalg.eigvals(a)
    # the classic starting set: zero, infinity, and the resonance of the least damped pole
    cand = [0.0] + [abs(p) for p in poles if abs(p.imag) > 0]
    lo, w_peak = float(np.linalg.norm(d, 2)), np.inf
    for w in cand:
        s = sigma(w)
        if s > lo:
            lo, w_peak = s, w
    for _ in range(60):
        g = (1 + 2 * rtol) * lo
        # a lightly damped mode that the loop does not couple to its channels leaves
        # Hamiltonian eigenvalues on the axis to the test's tolerance (the quad's
        # undamped yaw, Re -1.4e-5 1/s) where sigma is nowhere near g: only crossings
        # where sigma is g are crossings (else 60 rounds of eigenvalues found nothing)
        w_cross = np.array([w for w in _imaginary_crossings(a, b, c, d, g)
                            if abs(sigma(w) - g) <= 1e-3 * g])
        if not len(w_cross):
            return lo, w_peak
        # sigma is above g between some pair of neighbouring crossings, or beyond the
        # last (a loop whose gain still rises there), or below the first
        mids = np.concatenate([[0.5 * w_cross[0]], 0.5 * (w_cross[:-1] + w_cross[1:]), [2 * w_cross[-1]]])
        raised = False
        for w in mids:
            s = sigma(w)
            if s > lo:
                lo, w_peak, raised = s, w, True
        if not raised:         # no interval above g: the crossings were rounding of the peak itself
            return lo, w_peak
    return lo, w_peak


def _imaginary_crossings(a, b, c, d, g) -> np.ndarray:
    """Sorted frequencies w >= 0 where sigma_max(G(jw)) = g, from the Hamiltonian."""
    nu = b.shape[1]
    r = d.T @ d - g ** 2 * np.eye(nu)
    s = d @ d.T - g ** 2 * np.eye(d.shape[0])
    ri = np.linalg.inv(r)
    h = np.block([[a - b @ ri @ d.T @ c, -g * b @ ri @ b.T],
                  [g * c.T @ np.linalg.inv(s) @ c, -(a - b @ ri @ d.T @ c).T]])
    ev = sla.eigvals(h)
    scale = max(np.abs(ev).max(), 1.0)
    on_axis = ev[np.abs(ev.real) < 1e-7 * scale]
    w = np.sort(np.unique(np.round(np.abs(on_axis.imag), 12)))
    return w


def h2_norm(a, b, c, d) -> float:
    """H2 norm of a stable, strictly proper system (inf if unstable or D != 0)."""
    if not is_stable(a) or np.any(np.abs(d) > 0):
        return np.inf
    p = sla.solve_continuous_lyapunov(a, -b @ b.T)
    return float(np.sqrt(max(np.trace(c @ p @ c.T), 0.0)))


@dataclass(frozen=True)
class Verification:
    """A controller checked on a plant: stability, achieved norms, beside the LMI bound."""

    stable: bool
    spectral_abscissa: float
    hinf: float
    hinf_frequency_hz: float
    h2: float
    controller_poles_max_hz: float

    def __str__(self) -> str:
        return (f"closed loop {'stable' if self.stable else 'UNSTABLE'} (max Re pole "
                f"{self.spectral_abscissa:.3g} 1/s); achieved H-infinity {self.hinf:.6g} at "
                f"{self.hinf_frequency_hz:.4g} Hz; H2 {self.h2:.6g}")


def verify(plant: GeneralizedPlant, k: Controller) -> Verification:
    cl = closed_loop(plant, k)
    hinf, w = hinf_norm(cl.A, cl.B, cl.C, cl.D)
    kp = np.abs(np.linalg.eigvals(k.A)).max() / (2 * np.pi) if k.order else 0.0
    return Verification(is_stable(cl.A), spectral_abscissa(cl.A), hinf, w / (2 * np.pi),
                        h2_norm(cl.A, cl.B, cl.C, cl.D), float(kp))
