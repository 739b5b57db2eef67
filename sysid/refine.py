"""Refinement of an identified model by nonlinear least squares on the weighted FRF
error, and the modal parameters' uncertainties from it.

Variable projection (Golub & Pereyra): the poles are the only nonlinear parameters;
for given poles the residues and the direct term are linear and solved exactly, channel
by channel, in the scaled units identification uses, each point weighted by 1 / its
noise (:mod:`sysid.scaling`: |H| sigma, floored at the dynamic range). The Jacobian at the optimum
gives the covariance of the poles, hence of each mode's frequency and damping ratio
(scaled by the residual's own chi2 per degree of freedom, so a wrong noise level does
not make the uncertainties wrong). A continuous model's poles are kept in the left
half-plane (bounds on their real parts; a start's unstable poles are reflected). The
refined state-space model has one state a pole where one shape a pole fits best:
each mode's shape at the outputs starts from the start model's or from its refined
residue's dominant rank-one factor (a physical mode's residue is its shape times its
participation), then B and D, C and D are refitted in turn; or each residue at its
rank (:func:`sysid.realization.residue_realization`), whichever realizes best. The refined
model is kept only where it lowers both the weighted error and the median
per-channel error (:mod:`sysid.quality`).

A model of sampled data (``sample_rate``) is refined in z = exp(j w T), on the poles
of its discrete model, as it was identified. The refined model is returned only when
its weighted error is lower than the start's; otherwise the start is kept, and the
result says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import block_diag
from scipy.optimize import least_squares

from .quality import channel_errors
from .realization import alternate, partial_fraction_basis, residue_realization, solve_partial_fractions
from .scaling import ChannelScaling, channel_scaling
from .subspace import Identified, Mode, distinct_poles, modal_parameters, zoh_continuous

REALIZATION_SWEEPS = 3    # alternating C and B refits from the start's mode shapes
FTOL = 1e-6               # the fit ends when the weighted error falls by less than this fraction
STABLE_EDGE = 1e-9        # a continuous pole's damping ratio is kept at least this (stable)


@dataclass(frozen=True)
class Refinement:
    model: Identified
    modes: list[Mode]                 # with frequency_sigma_hz and damping_sigma
    chi2_before: float                # weighted, per point
    chi2_after: float                 # of the model returned
    iterations: int
    improved: bool = True             # False: the fit did not lower the error, the start is kept
    note: str = ""


def _jacobian(x: np.ndarray, pairs: np.ndarray, reals: np.ndarray, q: np.ndarray, coef: np.ndarray,
              w: np.ndarray) -> np.ndarray:
    """Kaufman's variable-projection Jacobian: d r / d theta = P_perp (d Phi / d theta) c,
    one projection for all parameters (a finite-difference Jacobian costs one full
    solve per parameter). theta = (Re pairs, Im pairs, real poles); the rows are
    ordered as the residual's: real parts of (f, output, input), then imaginary."""
    npair = len(pairs)
    pm = coef.shape[0]
    nf = len(x)
    a, b = 1 / (x[:, None] - pairs[None]), 1 / (x[:, None] - np.conj(pairs)[None])
    plus, minus = (a ** 2 + b ** 2)[None], (a ** 2 - b ** 2)[None]               # d a / d lam = a^2
    c1, c2 = coef[:, 0:2 * npair:2][:, None, :], coef[:, 1:2 * npair:2][:, None, :]
    d_re = plus * c1 + 1j * minus * c2                   # d (Phi c) / d Re(lam)
    d_im = 1j * minus * c1 - plus * c2                   # d (Phi c) / d Im(lam)
    d_real = (1 / (x[:, None] - reals[None])) ** 2 * coef[:, None, 2 * npair:2 * npair + len(reals)]
    d = np.concatenate([d_re, d_im, d_real], axis=2) * w.reshape(nf, pm).T[:, :, None]       # (pm, nf, P)
    stacked = np.concatenate([d.real, d.imag], axis=1)                                       # (pm, 2nf, P)
    projected = stacked - q @ (np.swapaxes(q, 1, 2) @ stacked)
    return np.concatenate([projected[:, :nf].transpose(1, 0, 2).reshape(nf * pm, -1),
                           projected[:, nf:].transpose(1, 0, 2).reshape(nf * pm, -1)])


def refine(model: Identified, freqs_hz: np.ndarray, response: np.ndarray,
           uncertainty: np.ndarray | None = None, *, max_iterations: int = 50) -> Refinement:
    """Refine ``model`` (from :func:`sysid.subspace.identify`) on the data it came from."""
    # in scaled units (sysid.scaling), as the model was identified
    scaling = channel_scaling(response)
    h = scaling.scale(response)
    w_rad = 2 * np.pi * np.asarray(freqs_hz, float)
    sampled = model.discrete is not None
    x = np.exp(1j * w_rad / model.sample_rate) if sampled else 1j * w_rad
    noise = scaling.noise(h, uncertainty)
    w = np.ones(h.shape) if noise is None else 1.0 / np.maximum(noise, 1e-300)
    lam, v = np.linalg.eig(model.discrete[0] if sampled else model.A)
    first = distinct_poles(lam)              # a pole realized at a residue of rank r is one pole
    lam, v = lam[first], v[:, first]
    is_pair = lam.imag > 1e-9 * np.abs(lam)
    is_real = np.abs(lam.imag) <= 1e-9 * np.abs(lam)
    pairs, reals = lam[is_pair], lam[is_real].real
    npair = len(pairs)
    # the start's mode shapes (scaled units) start the realization of the refined poles
    shapes = ((model.discrete[2] if sampled else model.C) @ v) / scaling.output[:, None]
    start_shapes = (shapes[:, is_pair], shapes[:, is_real])

    def unpack(theta):
        return theta[:npair] + 1j * theta[npair:2 * npair], theta[2 * npair:]

    # the poles are fitted on the channels that carry a signal: a negligible channel is
    # zero in scaled units, its free residues fit it exactly and add nothing but cost
    # (on the whole quad 104 of 144 channels; 3.6 times fewer rows)
    signal = ~scaling.negligible
    hs, ws = h[:, signal][:, :, None], w[:, signal][:, :, None]

    def residual(theta):
        pr, rr = unpack(theta)
        _, res = solve_partial_fractions(partial_fraction_basis(x, pr, rr), hs, ws)
        return np.concatenate([res.real.ravel(), res.imag.ravel()])

    def jacobian(theta):
        pr, rr = unpack(theta)
        _, _, q, coef = solve_partial_fractions(partial_fraction_basis(x, pr, rr), hs, ws, with_q=True)
        return _jacobian(x, pr, rr, q, coef, ws)

    # a continuous model's poles stay in the left half-plane: their real parts bounded
    # below zero (unbounded, the platform's spare poles at 6.24 and 13.9 Hz had gone to
    # damping -0.024 and -0.055, and one of them was taken for the 14.0 Hz mode); a
    # sampled model's poles in z are not bounded
    edge = np.where(sampled, -np.inf, STABLE_EDGE * np.abs(np.concatenate([pairs, reals])))
    theta0 = np.concatenate([np.minimum(pairs.real, -2 * edge[:npair]), pairs.imag,
                             np.minimum(reals, -2 * edge[npair:])])
    upper = np.concatenate([-edge[:npair], np.full(npair, np.inf), -edge[npair:]])
    fit = least_squares(residual, theta0, jac=jacobian, method="lm" if sampled else "trf", max_nfev=max_iterations,
                        x_scale=np.abs(theta0) + 1e-12, ftol=FTOL, bounds=(-np.inf, upper))
    dof = max(len(fit.fun) - len(theta0) - int(signal.sum()) * (2 * npair + len(reals) + 1), 1)
    cov = np.linalg.pinv(fit.jac.T @ fit.jac) * float(fit.fun @ fit.fun) / dof
    pr, rr = unpack(fit.x)
    coef = np.zeros((2 * npair + len(rr) + 1,) + h.shape[1:])
    coef[:, signal] = solve_partial_fractions(partial_fraction_basis(x, pr, rr), hs, ws)[0][:, :, 0]
    n_points = h.size
    chi2 = lambda m: float(np.sum(np.abs((scaling.scale(m.response(freqs_hz)) - h) * w) ** 2)) / n_points
    # two starts for the shapes: the start model's, and each refined residue's dominant
    # rank-one factor (near-degenerate pairs, as the platform's, need the latter); and
    # every residue at its rank, where one shape a pole cannot carry the data
    rate = model.sample_rate if sampled else None
    refined = min((_realize(pr, rr, shapes, x, h, w, scaling, rate)
                   for shapes in (start_shapes, _residue_shapes(coef, npair, len(rr)))), key=chi2)
    ranked = _realize_ranked(np.concatenate([pr, np.conj(pr), rr]), x, h, w, scaling, rate)
    # Akaike's criterion, as identification applies it: the extra states must lower the
    # misfit by more than the parameters they add, a B row and a C column each
    if (chi2(refined) - chi2(ranked)) * n_points > (ranked.order - refined.order) * sum(h.shape[1:]):
        refined = ranked
    before, after = chi2(model), chi2(refined)
    errors = [channel_errors(m.response(freqs_hz), response, uncertainty).median_error for m in (model, refined)]
    if not (after < before and errors[1] <= errors[0]):
        return Refinement(model, modal_parameters(model), before, before, fit.nfev, False,
                          f"the refinement did not lower the weighted error ({before:.4g} -> {after:.4g}) "
                          f"and the median per-channel error ({errors[0]:.3g} -> {errors[1]:.3g}): "
                          "the identified model is kept, without uncertainties")
    return Refinement(refined, _modes_with_uncertainty(refined, pr, cov, npair, model.sample_rate if sampled else None),
                      before, after, fit.nfev)


def _residue_shapes(coef: np.ndarray, npair: int, nreal: int):
    """Each pole's shape as the dominant left factor of its residue matrix (see
    :func:`sysid.realization.partial_fraction_basis` for how the coefficients hold the residues)."""
    def left(residue):
        u, sv, _ = np.linalg.svd(residue)
        return u[:, 0] * np.sqrt(sv[0])
    pairs = [left(coef[2 * k] + 1j * coef[2 * k + 1]) for k in range(npair)]
    reals = [left(coef[2 * npair + j]) for j in range(nreal)]
    p = coef.shape[1]
    return (np.array(pairs).T if pairs else np.zeros((p, 0), complex),
            np.array(reals).T if reals else np.zeros((p, 0), complex))


def _realize(pairs, reals, shapes, x, h, w, scaling: ChannelScaling, sample_rate: float | None) -> Identified:
    """A real state-space model of the same order: per pair a 2 x 2 modal block whose
    C columns are the start's mode shape (``shapes``: per pair and per real pole),
    then B and D, C and D refitted by weighted least squares (in z for sampled data,
    and the continuous model from it as identification does); fitted to the scaled
    data ``h``, returned in the data's units."""
    blocks, cols = [], []
    for lam, phi in zip(pairs, shapes[0].T):
        # eigenvector [1, j] of the block for lam: C [1, j] = phi, the mode's shape
        blocks.append(np.array([[lam.real, lam.imag], [-lam.imag, lam.real]]))
        cols.append(np.column_stack([phi.real, phi.imag]))
    for r, phi in zip(reals, shapes[1].T):
        blocks.append(np.array([[r]]))
        cols.append(np.real(phi)[:, None])
    a = block_diag(*blocks)
    return _identified(a, *alternate(a, np.hstack(cols), x, h, w, REALIZATION_SWEEPS), scaling, sample_rate)


def _realize_ranked(poles, x, h, w, scaling: ChannelScaling, sample_rate: float | None) -> Identified:
    """The refined poles, each at its residue's rank (:func:`sysid.realization.residue_realization`),
    fitted to the scaled data ``h`` and returned in the data's units."""
    return _identified(*residue_realization(poles, x, h, w, ~scaling.negligible), scaling, sample_rate)


def _identified(a, b, c, d, scaling: ChannelScaling, sample_rate: float | None) -> Identified:
    """A model fitted in scaled units, in the data's units (the continuous one from a
    discrete realization of sampled data, as identification gives it)."""
    b, c, d = scaling.unscale(b, c, d)
    if sample_rate is None:
        return Identified(a, b, c, d, np.zeros(0), 0.0)
    return Identified(*zoh_continuous(a, b, c, d, sample_rate), np.zeros(0), 0.0, sample_rate, (a, b, c, d))


def _modes_with_uncertainty(model: Identified, pairs, cov, npair, sample_rate: float | None) -> list[Mode]:
    out = []
    sig = {}
    continuous = pairs if sample_rate is None else np.log(pairs) * sample_rate
    for k, lam in enumerate(continuous):
        c2 = cov[np.ix_([k, npair + k], [k, npair + k])]
        if sample_rate is not None:
            # lam = fs log(mu): d lam = (fs / mu) d mu, a complex factor as a 2 x 2 real map
            g = sample_rate / pairs[k]
            jac = np.array([[g.real, -g.imag], [g.imag, g.real]])
            c2 = jac @ c2 @ jac.T
        xr, yi = lam.real, lam.imag
        r = abs(lam)
        # f = |lam| / 2 pi, zeta = -x / |lam|: gradients in (x, y)
        gf = np.array([xr, yi]) / (2 * np.pi * r)
        gz = np.array([-1 / r + xr ** 2 / r ** 3, xr * yi / r ** 3])
        sig[k] = (float(np.sqrt(max(gf @ c2 @ gf, 0))), float(np.sqrt(max(gz @ c2 @ gz, 0))))
    for mode in modal_parameters(model):
        k = int(np.argmin([abs(abs(l) / (2 * np.pi) - mode.frequency_hz) for l in continuous])) if npair else None
        if k is not None and abs(abs(continuous[k]) / (2 * np.pi) / mode.frequency_hz - 1) < 1e-6:
            mode = replace(mode, frequency_sigma_hz=sig[k][0], damping_sigma=sig[k][1])
        out.append(mode)
    return out
