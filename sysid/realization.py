"""B, C and D for given poles: weighted least squares on H_k = C (x_k I - A)^-1 B + D.

For given A and C the model is linear in (B, D), for given A and B in (C, D); each is
solved exactly, input column by input column (output row by output row), each point
weighted by ``w`` (1 / its noise; x is j w, or z for a discrete model). The subspace
step's C is the observability matrix's first block row, an unweighted estimate;
alternating the two fits lets the weighted data set C too. On quad2005_damped
(order 60, 6 drives to 24 stage motions at 800 lines, 1 % noise) one sweep takes the
weighted chi2 per point of the signal channels from 213 to 71 and the median
per-channel error from 3.6 % to 1.9 % (the noise alone: 1.65 %); later sweeps gain
little each (51 after 30).
"""

from __future__ import annotations

import numpy as np


def alternate(a: np.ndarray, c: np.ndarray, x: np.ndarray, h: np.ndarray, w: np.ndarray, sweeps: int):
    """B, C, D from a start C: B and D fitted for it, then ``sweeps`` times C and D for
    that B, B and D for that C. In A's eigenbasis, H_k = (C V) diag(r_k) V^-1 B + D;
    the transposed model H^T = B^T V^-T diag(r_k) V^T C^T + D^T has the same form in C^T."""
    lam, v = np.linalg.eig(a)
    vinv = np.linalg.inv(v)
    resolvent = 1 / (x[:, None] - lam[None, :])
    ht, wt = h.transpose(0, 2, 1), w.transpose(0, 2, 1)
    b, d = _fit_linear(c @ v, resolvent, vinv, h, w)
    for _ in range(sweeps):
        ct, _ = _fit_linear((vinv @ b).T, resolvent, v.T, ht, wt)
        c = ct.T
        b, d = _fit_linear(c @ v, resolvent, vinv, h, w)
    return b, c, d


def _fit_linear(left: np.ndarray, resolvent: np.ndarray, right: np.ndarray, h: np.ndarray, w: np.ndarray):
    """Real X and D minimizing the weighted misfit of H_k = left diag(resolvent_k)
    right X + D, input column by input column (X, D real)."""
    nf, p, m = h.shape
    n = right.shape[1]
    phi = np.concatenate([(left[None] * resolvent[:, None, :]) @ right, np.broadcast_to(np.eye(p), (nf, p, p))],
                         axis=2)
    x, d = np.empty((n, m)), np.empty((p, m))
    for i in range(m):
        wk = w[:, :, i].reshape(-1)
        lhs = phi.reshape(-1, n + p) * wk[:, None]
        rhs = h[:, :, i].reshape(-1) * wk
        sol = np.linalg.lstsq(np.vstack([lhs.real, lhs.imag]), np.concatenate([rhs.real, rhs.imag]), rcond=None)[0]
        x[:, i], d[:, i] = sol[:n], sol[n:]
    return x, d
