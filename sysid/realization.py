"""B, C and D for given poles: weighted least squares on H_k = C (x_k I - A)^-1 B + D.

Two ways (x is j w, or z for a discrete model; each point weighted by ``w``, 1 / its
noise):

- :func:`alternate`: for A and C the model is linear in (B, D), for A and B in
  (C, D); each is solved exactly, input column by input column (output row by output
  row). From the subspace step's C (the observability matrix's first block row)
  alternating the two lets the weighted data set C too; neither step can raise the
  weighted misfit. One state a pole: each mode one shape and one participation.
- :func:`residue_realization`: for the poles alone, the model is linear in its
  residues, H_k = sum_l R_l / (x_k - lambda_l) + D, solved exactly channel by channel
  (:func:`solve_partial_fractions`), and each residue realized at the rank the data
  ask for (Gilbert's realization, as vector fitting realizes its models: each further
  singular pair is kept when its weighted energy exceeds the parameters it adds, so a
  pole of rank r takes r copies of itself in A), then polished by :func:`alternate`.
  A physical mode's residue is rank one; when the poles are a little off, or one pole
  stands for a cluster of damped modes a few percent apart, the neighbours' residues
  take up the difference and are not.

On a quad of another design (tests/suspension_family.py, draw 6, 6 drives to 24
motions, 800 evenly spaced lines, 1 % noise) the subspace step's 60 poles fit the
data at the noise with free residues (chi2 per signal point 0.88), while one state a
pole stayed at 48 (21 after 100 alternating sweeps). Realized at their ranks (350
states: most residues need 5 or 6 of the 6 inputs' ranks, because neighbouring
residues cancel each other's excess) the same poles reach 0.9.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

AKAIKE = 1.0      # a residue's singular pair is kept when its weighted energy exceeds this many
                  # times the real parameters it adds (1: Akaike's criterion, the energy being
                  # sum |misfit / noise|^2 over complex points, half a chi2 of real ones)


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
    rows = phi.reshape(-1, n + p)
    for i in range(m):
        wk = w[:, :, i].reshape(-1)
        # the real system built in place and solved in place: a model realized at its
        # residues' ranks has 300-400 columns over 38,400 rows, and copies of it had
        # taken the identification of a 24 x 6 suspension to 0.66 GB
        lhs = np.empty((2 * len(rows), n + p))
        np.multiply(rows.real, wk[:, None], out=lhs[:len(rows)])
        np.multiply(rows.imag, wk[:, None], out=lhs[len(rows):])
        rhs = h[:, :, i].reshape(-1) * wk
        sol = scipy.linalg.lstsq(lhs, np.concatenate([rhs.real, rhs.imag]), overwrite_a=True, overwrite_b=True,
                                 check_finite=False, lapack_driver="gelsd")[0]
        x[:, i], d[:, i] = sol[:n], sol[n:]
    return x, d


def partial_fraction_basis(x: np.ndarray, pairs: np.ndarray, reals: np.ndarray) -> np.ndarray:
    """Real basis of the partial fractions in x (s, or z for sampled data): per complex
    pair two columns (1/(x-l) + 1/(x-l*), j(1/(x-l) - 1/(x-l*))), whose coefficients
    x1, x2 make the residue of 1/(x - l) equal to x1 + j x2; per real pole one; then
    the constant."""
    cols = []
    for lam in pairs:
        a, b = 1 / (x - lam), 1 / (x - np.conj(lam))
        cols += [a + b, 1j * (a - b)]
    cols += [1 / (x - r) for r in reals]
    cols.append(np.ones_like(x))
    return np.stack(cols, axis=1)


def solve_partial_fractions(phi: np.ndarray, h: np.ndarray, w: np.ndarray, with_q: bool = False):
    """Per channel, all at once: real coefficients minimizing |w (phi c - h)|, and the
    weighted residual (a batched QR: one Python loop less per function evaluation);
    with ``with_q`` also the per-channel orthonormal bases of the weighted columns.
    ``h``, ``w``: [f, output, input]; the coefficients come back [k, output, input]."""
    nf, p, m = h.shape
    a = phi[None, :, :] * w.reshape(nf, p * m).T[:, :, None]                      # (pm, nf, k)
    y = (h * w).reshape(nf, p * m).T                                              # (pm, nf)
    a_real = np.concatenate([a.real, a.imag], axis=1)
    y_real = np.concatenate([y.real, y.imag], axis=1)
    q, r = np.linalg.qr(a_real)
    coef = np.linalg.solve(r, np.einsum("cnk,cn->ck", q, y_real)[..., None])[..., 0]   # (pm, k)
    res = np.einsum("cnk,ck->cn", a, coef) - y
    out = coef.T.reshape(-1, p, m), res.T.reshape(nf, p, m)
    return out + (q, coef) if with_q else out


def residue_realization(poles: np.ndarray, x: np.ndarray, h: np.ndarray, w: np.ndarray, signal: np.ndarray,
                        sweeps: int = 1):
    """A real (A, B, C, D) with the given ``poles`` (every eigenvalue: pairs as both
    members, as numpy's eig of a real matrix gives them) fitted to ``h[f, o, i]`` at
    ``x`` with weights ``w``: free residues on the ``signal`` channels (p x m, the
    others zero), each realized at its rank (see the module's docstring), then B and D
    refitted for its C and ``sweeps`` alternating refits (:func:`alternate`). A is
    block diagonal, a 2 x 2 block [[s, -w], [w, s]] per copy of a pair s + j w, a 1 x 1
    block per copy of a real pole."""
    pairs, reals = poles[poles.imag > 0], poles[poles.imag == 0].real
    nf, p, m = h.shape
    coef = np.zeros((2 * len(pairs) + len(reals) + 1, p, m))
    phi = partial_fraction_basis(x, pairs, reals)
    coef[:, signal] = solve_partial_fractions(phi, h[:, signal][:, :, None], w[:, signal][:, :, None])[0][:, :, 0]
    weight2 = np.where(signal[None], w, 0.0) ** 2
    # complex parameters of one more rank-one term: a shape and a participation, less a scale
    added = int(signal.any(axis=1).sum() + signal.any(axis=0).sum() - 1)
    blocks, b_rows, c_cols = [], [], []
    for k, lam in enumerate(pairs):
        omega = np.einsum("foi,f->oi", weight2, np.abs(1 / (x - lam)) ** 2)
        for c, b in _rank_terms(coef[2 * k] + 1j * coef[2 * k + 1], omega, 2 * added):
            blocks.append(np.array([[lam.real, -lam.imag], [lam.imag, lam.real]]))
            b_rows += [b.real, b.imag]
            c_cols += [2 * c.real, -2 * c.imag]
    for j, r in enumerate(reals):
        omega = np.einsum("foi,f->oi", weight2, np.abs(1 / (x - r)) ** 2)
        for c, b in _rank_terms(coef[2 * len(pairs) + j].astype(complex), omega, added):
            blocks.append(np.array([[r]]))
            b_rows.append(b.real)
            c_cols.append(c.real)
    a = scipy.linalg.block_diag(*blocks) if blocks else np.zeros((0, 0))
    c = np.array(c_cols).T if c_cols else np.zeros((p, 0))
    return (a,) + alternate(a, c, x, h, w, sweeps)


def _rank_terms(residue: np.ndarray, omega: np.ndarray, parameters: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rank-one factors (c, b) of a residue, sum c b^T, that the data ask for: its
    dominant singular pair, and each further one whose weighted energy
    sum omega |sigma u v^T|^2 (omega: each channel's weight summed over frequency
    against the pole's resolvent) exceeds :data:`AKAIKE` times the real ``parameters``
    a rank-one term adds."""
    u, sv, vh = np.linalg.svd(residue, full_matrices=False)
    out = []
    for j in range(len(sv)):
        if j and sv[j] ** 2 * float(np.sum(omega * np.abs(np.outer(u[:, j], vh[j])) ** 2)) <= AKAIKE * parameters:
            break
        out.append((u[:, j] * np.sqrt(sv[j]), np.sqrt(sv[j]) * vh[j]))
    return out
