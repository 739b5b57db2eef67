"""Balanced truncation of a generalized plant, with its error bound.

Synthesis cost grows like the sixth power of the plant order (the Lyapunov blocks'
cones), so a 100-state plant is reduced first, the controller designed on the reduced
plant and verified on the full one. The unstable (and marginally stable) part is kept
exactly; the stable part is truncated by the square-root method, and
||P - P_r||_inf <= 2 * (sum of the discarded Hankel singular values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errors import SynthesisError
from .plant import GeneralizedPlant


@dataclass(frozen=True)
class Reduction:
    plant: GeneralizedPlant
    hankel_singular_values: np.ndarray     # of the stable part, largest first
    kept_unstable: int
    error_bound: float                     # on the H-infinity norm of the whole plant's error

    def __str__(self) -> str:
        n_full = len(self.hankel_singular_values) + self.kept_unstable
        return (f"balanced truncation {n_full} -> {self.plant.sizes[0]} states "
                f"({self.kept_unstable} unstable kept), error bound {self.error_bound:.3g}")


def _split_stable(a: np.ndarray, margin: float):
    """Similarity T with T^-1 A T = diag(A_stable, A_rest) (ordered Schur + Sylvester)."""
    n = a.shape[0]
    t, q, k = sla.schur(a, output="real", sort=lambda re, im: re < -margin)
    a11, a12, a22 = t[:k, :k], t[:k, k:], t[k:, k:]
    x = sla.solve_sylvester(a11, -a22, -a12) if 0 < k < n else np.zeros((k, n - k))
    # [I X; 0 I] block-diagonalizes the Schur form
    tt = np.block([[np.eye(k), x], [np.zeros((n - k, k)), np.eye(n - k)]])
    return q @ tt, np.linalg.solve(tt, q.T), k


def _psd_factor(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    return v * np.sqrt(np.clip(w, 0, None))


def balanced_truncation(plant: GeneralizedPlant, order: int | None = None, *,
                        tolerance: float | None = None) -> Reduction:
    """Reduce to ``order`` states, or to the least order whose error bound is below
    ``tolerance`` (absolute, on the H-infinity norm of P - P_r)."""
    n = plant.A.shape[0]
    scale = max(np.abs(np.linalg.eigvals(plant.A)).max(), 1.0)
    t, ti, k = _split_stable(plant.A, 1e-9 * scale)
    p = plant.similar(t, ti)
    b = np.hstack([p.B1, p.B2])
    c = np.vstack([p.C1, p.C2])
    a_s = p.A[:k, :k]
    wc = sla.solve_continuous_lyapunov(a_s, -b[:k] @ b[:k].T)
    wo = sla.solve_continuous_lyapunov(a_s.T, -c[:, :k].T @ c[:, :k])
    lc, lo = _psd_factor(wc), _psd_factor(wo)
    u, hsv, vt = np.linalg.svd(lo.T @ lc)
    tails = 2 * np.concatenate([np.cumsum(hsv[::-1])[::-1], [0.0]])    # tails[r]: drop r..
    nonzero = int(np.sum(hsv > hsv[0] * 1e-14)) if len(hsv) else 0
    if order is not None:
        r = int(np.clip(order - (n - k), 0, nonzero))
    elif tolerance is not None:
        r = next(i for i in range(nonzero + 1) if tails[i] <= tolerance)
    else:
        raise SynthesisError("give an order or a tolerance")
    sr = np.sqrt(hsv[:r])
    tr = lc @ vt[:r].T / sr                 # stable coordinates -> kept balanced states
    tri = (u[:, :r] / sr).T @ lo.T
    full_t = sla.block_diag(tr, np.eye(n - k))
    full_ti = sla.block_diag(tri, np.eye(n - k))
    a = full_ti @ p.A @ full_t
    a[:r, r:] = 0.0                         # rounding left by the Sylvester solution
    a[r:, :r] = 0.0
    reduced = p._replace(A=a, B1=full_ti @ p.B1, B2=full_ti @ p.B2, C1=p.C1 @ full_t,
                         C2=p.C2 @ full_t, name=f"{plant.name}_reduced")
    return Reduction(reduced, hsv, n - k, float(tails[r]))
