"""Frequency response of MIMO state-space models at many frequencies, fast and checked.

H(s) = C (s I - A)^-1 B + D. A direct LU solve costs n^3 per frequency; a modal sum
costs n p m, linear in the states for each of the p x m entries the answer has. The
plain modal sum of a suspension is not accurate, though: its A holds stiff wires
(eigenvalues near 1e4 rad/s) beside pendulum modes at 3 rad/s, and an eigenvector
solver is accurate to eps |A|, which is 1e-6 relative at the pendulum modes of a
quad with damping loops on every stage (measured, per channel).

So the response is computed band by band, one band per decade. In a band centred on
sigma (rad/s, real), the eigenvectors are those of G = (sigma I - A)^-1, whose
largest eigenvalues are the modes near the band: they are resolved to eps |G|,
relative to themselves. With mu the eigenvalues of G (lambda = sigma - 1/mu),

    H(s) = H(sigma) - (s - sigma) (C V) diag(mu^2 / (1 + (s - sigma) mu)) (V^-1 B),

anchored on the exact H(sigma), so that the far modes, whose eigenvectors G resolves
poorly, enter only through terms that vanish as s -> sigma. On the damped quad's
closed loop this is 1.5e-10 per channel where one eigenvector basis of A gave 2.3e-9,
and 1e-8 where it gave 2e-6 on the quad with damping on all four stages.

Each band is then checked against direct solves at probe frequencies (evenly spread,
and nearest the band's least damped poles, where errors are worst), channel by
channel relative to the channel's largest value; a band that misses the tolerance is
computed by direct solves. That is the answer for strongly non-normal A, e.g. the
double stage's identical filters in Jordan chains: no eigenvector basis, and the
shifted inverse loses 10 % there. (Two things tried and measured that did not pay:
Schur blocks for the poorly conditioned clusters, which did not reduce the error on
either model, and a complex-Schur path with one triangular solve per frequency,
20.9 s against 2.8 s of LU solves on the double stage.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

CHUNK = 256       # frequencies per batch: bounds memory at 2 CHUNK * p * m numbers
PROBES = 4        # evenly spread probe frequencies per band, beside as many at the poles


@dataclass(frozen=True)
class ResponseReport:
    """How a response was computed: 'modal', 'direct', 'modal+direct' (some bands by
    direct solves) or 'static'; the worst per-channel error the probes found in the
    bands kept modal (relative to each channel's largest value); the worst condition
    number of a band's eigenvector basis; the number of bands and of those solved
    directly."""

    method: str
    checked_error: float
    basis_condition: float
    bands: int = 0
    direct_bands: int = 0


def frequency_response(a, b, c, d, freqs_hz, *, tolerance: float = 1e-10,
                       method: str = "auto", report: bool = False):
    """Complex response H[f, output, input] at ``freqs_hz`` (Hz).

    ``method``: 'auto' (banded modal sums, each band checked per channel against
    direct solves at probe frequencies and solved directly if it misses
    ``tolerance``), 'modal' (unchecked), or 'direct' (an LU solve per frequency; the
    reference). With ``report=True`` returns (H, ResponseReport)."""
    a, b, c, d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (a, b, c, d))
    freqs_hz = np.asarray(freqs_hz, dtype=float).ravel()
    s = 2j * np.pi * freqs_hz
    if method not in ("auto", "modal", "direct"):
        raise ValueError(f"unknown method {method!r}: 'auto', 'modal' or 'direct'")
    if a.shape[0] == 0:
        h = np.broadcast_to(d, (len(s),) + d.shape).astype(complex)
        return (h, ResponseReport("static", 0.0, 1.0)) if report else h
    if method == "direct":
        h = _direct(a, b, c, d, s)
        return (h, ResponseReport("direct", 0.0, np.nan)) if report else h
    # Balancing (a diagonal similarity) first: suspension models mix stiff wires (1e10)
    # and slow filters (1e-2) in one A; orthogonal transformations are only norm-wise
    # accurate and would smear eps |A| over the small entries.
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    a_bal, b_bal, c_bal = a / scale[:, None] * scale[None, :], b / scale[:, None], c * scale[None, :]
    h = np.empty((len(s), c.shape[0], b.shape[1]), dtype=complex)
    bands, solved, condition = _bands(freqs_hz), [], 1.0
    for sigma, index in bands:
        try:
            band = _Band(a_bal, b_bal, c_bal, d, sigma)
        except np.linalg.LinAlgError:                 # no eigenvector basis at all
            h[index] = _direct(a, b, c, d, s[index])
            continue
        h[index] = band.response(s[index])
        solved.append((index, band.poles))
        condition = max(condition, band.condition)
    n_direct, worst = len(bands) - len(solved), 0.0
    if method == "auto":
        channel_scale = np.max(np.abs(h), axis=0)
        for index, poles in solved:
            error = _check(a, b, c, d, s[index], poles, h[index], channel_scale)
            if error > tolerance:
                h[index] = _direct(a, b, c, d, s[index])
                n_direct += 1
            else:
                worst = max(worst, error)
    name = "modal" if n_direct == 0 else ("direct" if n_direct == len(bands) else "modal+direct")
    info = ResponseReport(name, worst if method == "auto" else np.nan, condition, len(bands), n_direct)
    return (h, info) if report else h


def _direct(a, b, c, d, s):
    eye = np.eye(a.shape[0])
    return np.stack([c @ np.linalg.solve(si * eye - a, b) + d for si in s]).reshape(len(s), c.shape[0], b.shape[1])


def _bands(freqs_hz: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """One band per decade of the requested range: (centre sigma in rad/s, indices)."""
    mag = np.abs(freqs_hz)
    positive = mag[mag > 0]
    if len(positive) == 0:
        return [(1.0, np.arange(len(mag)))]
    logs = np.log10(np.maximum(mag, positive.min()))
    lo, hi = logs.min(), logs.max()
    count = max(1, int(np.ceil(hi - lo - 1e-9)))
    edges = np.linspace(lo, hi, count + 1)
    which = np.clip(np.searchsorted(edges, logs, side="right") - 1, 0, count - 1)
    return [(2 * np.pi * 10 ** ((edges[k] + edges[k + 1]) / 2), np.flatnonzero(which == k))
            for k in range(count) if np.any(which == k)]


class _Band:
    """The modal form of (sigma I - A)^-1 for one band, in real arithmetic: the real
    modes, and each conjugate pair by the real and imaginary parts of one of its
    eigenvectors."""

    def __init__(self, a, b, c, d, sigma: float):
        n = a.shape[0]
        lu = scipy.linalg.lu_factor(sigma * np.eye(n) - a, check_finite=False)
        g = scipy.linalg.lu_solve(lu, np.eye(n), check_finite=False)
        self.sigma = sigma
        self.anchor = c @ scipy.linalg.lu_solve(lu, b, check_finite=False) + d
        mu, vectors = scipy.linalg.eig(g, check_finite=False)
        self.poles = sigma - 1.0 / mu
        real, pair = np.flatnonzero(mu.imag == 0), np.flatnonzero(mu.imag > 0)
        self.mu_real, self.mu_pair = mu[real].real, mu[pair]
        basis = np.hstack([vectors[:, real].real, vectors[:, pair].real, vectors[:, pair].imag])
        self.condition = float(np.linalg.cond(basis))
        if not np.isfinite(self.condition) or self.condition > 1 / np.finfo(float).eps:
            raise np.linalg.LinAlgError("no eigenvector basis")
        right, left = np.linalg.solve(basis, b), c @ basis
        nr, npair = len(real), len(pair)
        cr, cx, cy = left[:, :nr], left[:, nr:nr + npair], left[:, nr + npair:]
        ur, ux, uy = right[:nr], right[nr:nr + npair], right[nr + npair:]
        # a pair's eigenvector x + i y has the dual row (ux - i uy) / 2, so its complex
        # residue is (cx + i cy)(ux - i uy) / 2; its real and imaginary parts are rows
        p, m = c.shape[0], b.shape[1]
        outer = lambda col, row: np.einsum("pk,km->kpm", col, row)          # noqa: E731
        self.residues = np.concatenate([outer(cr, ur), 0.5 * (outer(cx, ux) + outer(cy, uy)),
                                        0.5 * (outer(cy, ux) - outer(cx, uy))]).reshape(-1, p * m)
        self.shape = (p, m)

    def response(self, s: np.ndarray) -> np.ndarray:
        """H at ``s`` (rad/s, complex): H(sigma) - (s - sigma) sum mu^2 / (1 + (s - sigma) mu) r."""
        p, m = self.shape
        out = np.empty((len(s), p, m), dtype=complex)
        for start in range(0, len(s), CHUNK):
            ds = s[start:start + CHUNK, None] - self.sigma
            w, wc = (x ** 2 / (1 + ds * x) for x in (self.mu_pair, np.conj(self.mu_pair)))
            weights = -ds * np.hstack([self.mu_real ** 2 / (1 + ds * self.mu_real), w + wc, 1j * (w - wc)])
            # complex weights times real residues: one real GEMM on the stacked parts
            both = np.concatenate([weights.real, weights.imag]) @ self.residues
            out[start:start + CHUNK] = (both[:len(ds)] + 1j * both[len(ds):]).reshape(len(ds), p, m) + self.anchor
        return out


def _check(a, b, c, d, s, poles: np.ndarray, h, channel_scale: np.ndarray) -> float:
    """Largest per-channel error of h against direct solves at probe frequencies: evenly
    spread ones and those nearest the least damped poles in the band, relative to each
    channel's largest value (channels below 1e-12 of the largest are not judged)."""
    if len(s) == 0:
        return 0.0
    probes = set(np.linspace(0, len(s) - 1, min(len(s), PROBES)).astype(int))
    inside = poles[(np.abs(poles) >= np.abs(s).min() / 2) & (np.abs(poles) <= np.abs(s).max() * 2)]
    if len(inside):
        near = np.argmin(np.abs(s[:, None] - 1j * np.abs(inside)[None, :]), axis=0)
        damping = np.abs(inside.real) / np.maximum(np.abs(inside), 1e-300)
        probes.update(near[np.argsort(damping)[:PROBES]].tolist())
    idx = np.array(sorted(probes))
    ref = _direct(a, b, c, d, s[idx])
    kept = channel_scale > 1e-12 * channel_scale.max()
    if not np.any(kept):
        return float(np.max(np.abs(h[idx] - ref)))
    return float(np.max(np.max(np.abs(h[idx] - ref), axis=0)[kept] / channel_scale[kept]))
