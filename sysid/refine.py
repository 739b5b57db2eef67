"""Refinement of an identified model by nonlinear least squares on the weighted FRF
error, and the modal parameters' uncertainties from it.

Variable projection (Golub & Pereyra): the poles are the only nonlinear parameters;
for given poles the residues and the direct term are linear and solved exactly, channel
by channel with each point weighted by 1 / (|H| sigma). The Jacobian at the optimum
gives the covariance of the poles, hence of each mode's frequency and damping ratio
(scaled by the residual's own chi2 per degree of freedom, so a wrong noise level does
not make the uncertainties wrong). The refined state-space model keeps the order:
each mode's residue matrix enters through its dominant rank-one part (a physical
mode's residue is its shape times its participation), then B and D are refitted.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from .subspace import Identified, Mode, modal_parameters


@dataclass(frozen=True)
class Refinement:
    model: Identified
    modes: list[Mode]                 # with frequency_sigma_hz and damping_sigma
    chi2_before: float                # weighted, per point
    chi2_after: float
    iterations: int


def _basis(s: np.ndarray, pairs: np.ndarray, reals: np.ndarray) -> np.ndarray:
    """Real basis of the partial fractions: per complex pair two columns
    (1/(s-l) + 1/(s-l*), j(1/(s-l) - 1/(s-l*))), per real pole one, then the constant."""
    cols = []
    for lam in pairs:
        a, b = 1 / (s - lam), 1 / (s - np.conj(lam))
        cols += [a + b, 1j * (a - b)]
    cols += [1 / (s - r) for r in reals]
    cols.append(np.ones_like(s))
    return np.stack(cols, axis=1)


def _solve_linear(phi, h, w):
    """Per channel: coefficients minimizing |w (phi x - h)|, and the weighted residual."""
    nf, p, m = h.shape
    coef = np.empty((phi.shape[1], p, m))
    res = np.empty((nf, p, m), complex)
    for o in range(p):
        for i in range(m):
            a = phi * w[:, o, i, None]
            y = h[:, o, i] * w[:, o, i]
            x = np.linalg.lstsq(np.vstack([a.real, a.imag]), np.concatenate([y.real, y.imag]), rcond=None)[0]
            coef[:, o, i] = x
            res[:, o, i] = a @ x - y
    return coef, res


def refine(model: Identified, freqs_hz: np.ndarray, response: np.ndarray,
           uncertainty: np.ndarray | None = None, *, max_iterations: int = 50) -> Refinement:
    """Refine ``model`` (from :func:`sysid.subspace.identify`) on the data it came from."""
    h = np.asarray(response, complex)
    s = 2j * np.pi * np.asarray(freqs_hz, float)
    sigma = np.ones(h.shape) if uncertainty is None else uncertainty
    w = 1.0 / np.maximum(np.abs(h) * sigma, 1e-300)
    lam = model.poles()
    pairs = lam[lam.imag > 1e-9 * np.abs(lam)]
    reals = lam[np.abs(lam.imag) <= 1e-9 * np.abs(lam)].real
    npair = len(pairs)

    def unpack(theta):
        return theta[:npair] + 1j * theta[npair:2 * npair], theta[2 * npair:]

    def residual(theta):
        pr, rr = unpack(theta)
        _, res = _solve_linear(_basis(s, pr, rr), h, w)
        return np.concatenate([res.real.ravel(), res.imag.ravel()])

    theta0 = np.concatenate([pairs.real, pairs.imag, reals])
    r0 = residual(theta0)
    fit = least_squares(residual, theta0, method="lm", max_nfev=max_iterations * (len(theta0) + 1),
                        x_scale=np.abs(theta0) + 1e-12)
    dof = max(len(fit.fun) - len(theta0) - h.shape[1] * h.shape[2] * (2 * npair + len(reals) + 1), 1)
    scale = float(fit.fun @ fit.fun) / dof
    cov = np.linalg.pinv(fit.jac.T @ fit.jac) * scale
    pr, rr = unpack(fit.x)
    coef, _ = _solve_linear(_basis(s, pr, rr), h, w)
    refined = _realize(pr, rr, coef, s, h, w)
    modes = _modes_with_uncertainty(refined, pr, cov, npair)
    n_points = h.size
    return Refinement(refined, modes, float(r0 @ r0) / n_points, float(fit.fun @ fit.fun) / n_points, fit.nfev)


def _realize(pairs, reals, coef, s, h, w) -> Identified:
    """A real state-space model of the same order: per pair a 2 x 2 modal block with
    the residue's dominant rank-one factors, then B and D refitted by least squares."""
    p, m = h.shape[1], h.shape[2]
    blocks, cols = [], []
    for k, lam in enumerate(pairs):
        residue = 0.5 * (coef[2 * k] - 1j * coef[2 * k + 1])          # R of 1/(s - lam)
        u, sv, vh = np.linalg.svd(residue)
        phi = u[:, 0] * np.sqrt(sv[0])
        blocks.append(np.array([[lam.real, lam.imag], [-lam.imag, lam.real]]))
        cols.append(np.column_stack([phi.real, phi.imag]))
    for j, r in enumerate(reals):
        residue = coef[2 * len(pairs) + j]
        u, sv, vh = np.linalg.svd(residue)
        blocks.append(np.array([[r]]))
        cols.append((u[:, 0] * np.sqrt(sv[0]))[:, None])
    from scipy.linalg import block_diag
    a = block_diag(*blocks)
    c = np.hstack(cols)
    n = a.shape[0]
    # B and D: linear in H = C (sI - A)^-1 B + D, each row weighted
    lam_a, v = np.linalg.eig(a)
    cv, vinv = c @ v, np.linalg.inv(v)
    phi = np.concatenate([((cv[None] / (s[:, None, None] - lam_a[None, None, :])) @ vinv),
                          np.broadcast_to(np.eye(p), (len(s), p, p))], axis=2)
    b, d = np.empty((n, m)), np.empty((p, m))
    for i in range(m):
        wk = w[:, :, i].reshape(-1)
        lhs = phi.reshape(-1, n + p) * wk[:, None]
        rhs = h[:, :, i].reshape(-1) * wk
        x = np.linalg.lstsq(np.vstack([lhs.real, lhs.imag]), np.concatenate([rhs.real, rhs.imag]), rcond=None)[0]
        b[:, i], d[:, i] = x[:n], x[n:]
    return Identified(a, b, c, d, np.zeros(0), 0.0)


def _modes_with_uncertainty(model: Identified, pairs, cov, npair) -> list[Mode]:
    out = []
    sig = {}
    for k, lam in enumerate(pairs):
        x, y = lam.real, lam.imag
        r = abs(lam)
        # f = |lam| / 2 pi, zeta = -x / |lam|: gradients in (x, y)
        gf = np.array([x, y]) / (2 * np.pi * r)
        gz = np.array([-1 / r + x ** 2 / r ** 3, x * y / r ** 3])
        c2 = cov[np.ix_([k, npair + k], [k, npair + k])]
        sig[k] = (float(np.sqrt(max(gf @ c2 @ gf, 0))), float(np.sqrt(max(gz @ c2 @ gz, 0))))
    for mode in modal_parameters(model):
        k = int(np.argmin([abs(abs(l) / (2 * np.pi) - mode.frequency_hz) for l in pairs])) if len(pairs) else None
        if k is not None and abs(abs(pairs[k]) / (2 * np.pi) / mode.frequency_hz - 1) < 1e-9:
            mode = replace(mode, frequency_sigma_hz=sig[k][0], damping_sigma=sig[k][1])
        out.append(mode)
    return out
