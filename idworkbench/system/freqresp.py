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
channel relative to the channel's largest value. A band that misses the tolerance is
solved on the complex Schur form of A: triangular solves for all its frequencies at
once (blocked back substitution, BLAS-3 between blocks) and one step of iterative
refinement, checked the same way, and solved by LU only if it misses again. That is
the answer for strongly non-normal A, e.g. the double stage's identical filters in
Jordan chains: no eigenvector basis, and the shifted inverse loses 10 % there. With
few inputs or outputs (a transfer function, a loop gain, a noise budget's target) of
a model of SCHUR_FIRST states or more, the Schur path comes first: n^2 per frequency
and column instead of an LU's n^3 / 3.

The reference is a refined LU solve: unrefined, LU is itself 5e-5 off per channel on
bsc_reference's closed loop (against solves refined in extended precision), and
3e-10 at its test mass's pendulum mode (against a 40-digit solve).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

CHUNK = 256       # frequencies per batch: bounds memory at 2 CHUNK * p * m numbers
PROBES = 4        # evenly spread probe frequencies per band, beside as many at the poles
FEW = 8           # at most this many inputs or outputs ...
SCHUR_FIRST = 100  # ... and this many states or more: triangular solves on the Schur form first
BLOCK = 32        # rows of the blocked back substitution
HELD = 2 ** 23    # complex numbers of the solutions held at once (128 MB)
EXTENDED_WORK = 4e5   # n^2 r up to which a direct solve refines in extended precision
MAX_CONDITION = 1e8   # a band whose eigenvector basis is worse goes to the Schur form: a Jordan
                      # chain's modal sum can pass the probes and miss by 1e-3 between them


@dataclass(frozen=True)
class ResponseReport:
    """How a response was computed: the paths used, joined by '+' ('modal', 'schur',
    'direct', 'modal+schur', ...) or 'static'; the worst per-channel error the probes
    found in what was kept (relative to each channel's largest value); the worst
    condition number of a band's eigenvector basis; the number of bands, of those
    solved directly, and of those solved on the Schur form."""

    method: str
    checked_error: float
    basis_condition: float
    bands: int = 0
    direct_bands: int = 0
    schur_bands: int = 0


def frequency_response(a, b, c, d, freqs_hz, *, tolerance: float = 1e-10,
                       method: str = "auto", report: bool = False):
    """Complex response H[f, output, input] at ``freqs_hz`` (Hz).

    ``method``:

    - 'auto': with few inputs or outputs (at most FEW) of a large model (SCHUR_FIRST
      states or more), triangular solves on the Schur form, checked per channel at
      probe frequencies against LU solves refined in extended precision; otherwise
      banded modal sums (a small model's eigendecomposition costs less than the Schur
      path's checks), each band checked per channel against LU solves refined in
      double at its probes, the bands that miss ``tolerance``
      solved on the Schur form (checked the same way), and what still misses solved
      directly;
    - 'modal', 'schur': that path alone, unchecked;
    - 'direct': an LU solve per frequency with one step of iterative refinement (the
      reference: a plain LU solve is 5e-5 off per channel on bsc_reference's closed
      loop, refined it is 3e-12, against solves refined in extended precision).

    With ``report=True`` returns (H, ResponseReport)."""
    a, b, c, d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (a, b, c, d))
    freqs_hz = np.asarray(freqs_hz, dtype=float).ravel()
    s = 2j * np.pi * freqs_hz
    if method not in ("auto", "modal", "schur", "direct"):
        raise ValueError(f"unknown method {method!r}: 'auto', 'modal', 'schur' or 'direct'")
    if a.shape[0] == 0:
        h = np.broadcast_to(d, (len(s),) + d.shape).astype(complex)
        return (h, ResponseReport("static", 0.0, 1.0)) if report else h
    if method == "direct":
        h = _direct(a, b, c, d, s)
        return (h, ResponseReport("direct", 0.0, np.nan)) if report else h
    few = min(b.shape[1], c.shape[0]) <= FEW and a.shape[0] >= SCHUR_FIRST
    if method == "schur" or (method == "auto" and few):
        form = _SchurForm(a, b, c, d)
        h = form.response(s)
        if method == "schur":
            return (h, ResponseReport("schur", np.nan, 1.0)) if report else h
        error = _check(a, b, c, d, s, form.poles, h, np.max(np.abs(h), axis=0),
                       len(_bands(freqs_hz)) * PROBES, extended=True)
        if error > tolerance:
            h = _direct(a, b, c, d, s)
            return (h, ResponseReport("direct", 0.0, np.nan, 1, 1)) if report else h
        return (h, ResponseReport("schur", error, 1.0, 1, 0, 1)) if report else h
    # Balancing (a diagonal similarity) first: suspension models mix stiff wires (1e10)
    # and slow filters (1e-2) in one A; orthogonal transformations are only norm-wise
    # accurate and would smear eps |A| over the small entries.
    a_bal, b_bal, c_bal = _balanced(a, b, c)
    h = np.empty((len(s), c.shape[0], b.shape[1]), dtype=complex)
    bands, solved, missed, condition = _bands(freqs_hz), [], [], 1.0
    for sigma, index in bands:
        try:
            band = _Band(a_bal, b_bal, c_bal, d, sigma)
        except np.linalg.LinAlgError:                 # no eigenvector basis at all
            missed.append(index)
            continue
        h[index] = band.response(s[index])
        solved.append((index, band.poles))
        condition = max(condition, band.condition)
    if method == "modal":       # bands without an eigenvector basis at all: the Schur form
        if missed:
            form = _SchurForm(a, b, c, d)
            for index in missed:
                h[index] = form.response(s[index])
        return (h, ResponseReport("modal", np.nan, condition, len(bands), 0, len(missed))) if report else h
    worst, channel_scale = 0.0, np.max(np.abs(h), axis=0)
    for index, poles in solved:
        error = _check(a, b, c, d, s[index], poles, h[index], channel_scale, PROBES, extended=False)
        if error > tolerance:
            missed.append(index)
        else:
            worst = max(worst, error)
    n_schur = n_direct = 0
    if missed:
        form = _SchurForm(a, b, c, d)
        for index in missed:
            h[index] = form.response(s[index])
        channel_scale = np.max(np.abs(h), axis=0)
        for index in missed:
            error = _check(a, b, c, d, s[index], form.poles, h[index], channel_scale, PROBES, extended=False)
            if error > tolerance:
                h[index] = _direct(a, b, c, d, s[index])
                n_direct += 1
            else:
                n_schur += 1
                worst = max(worst, error)
    parts = [name for name, count in (("modal", len(bands) - len(missed)), ("schur", n_schur),
                                      ("direct", n_direct)) if count]
    info = ResponseReport("+".join(parts), worst, condition, len(bands), n_direct, n_schur)
    return (h, info) if report else h


def _balanced(a, b, c):
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    return a / scale[:, None] * scale[None, :], b / scale[:, None], c * scale[None, :]


def _direct(a, b, c, d, s, extended: bool | None = None):
    """LU solves, one per frequency, on the side with fewer columns, refined: with the
    residual in extended precision (numpy's longdouble, 64-bit mantissa on x86; up to
    three steps, until the correction is at rounding level) where that is cheap
    (n^2 r <= EXTENDED_WORK) or asked for, else one step in double. Double refinement
    is enough for the suspensions (3e-12 per channel on bsc_reference's closed loop,
    where an unrefined LU is 5e-5 off); a lightly damped system in a random Gaussian
    basis (60 states) needs the extended residual (2e-11, where double refinement
    stays at 1e-7)."""
    if b.shape[1] > c.shape[0]:
        return np.transpose(_direct(a.T, c.T, b.T, d.T, s, extended), (0, 2, 1))
    # One BLAS thread: the products here are small, and each one would wait for the
    # pool's threads to wake (measured: 4 ms per 60 x 60 product, 30 us in one thread).
    with threadpool_limits(limits=1, user_api="blas"):
        return _solves(*_balanced(a, b, c), d, s, extended)


def _solves(a, b, c, d, s, extended: bool | None):
    n = a.shape[0]
    if extended is None:
        extended = n * n * b.shape[1] <= EXTENDED_WORK
    eye = np.eye(n)
    a_long, b_long = (a.astype(np.longdouble), b.astype(np.clongdouble)) if extended else (a, b)
    out = np.empty((len(s), c.shape[0], b.shape[1]), dtype=complex)
    for k, sk in enumerate(s):
        m = sk * eye - a
        lu = scipy.linalg.lu_factor(m, check_finite=False)
        x = scipy.linalg.lu_solve(lu, b, check_finite=False)
        if extended:        # refined until the correction is at rounding level (at most 3 steps)
            xl = x.astype(np.clongdouble)
            for _ in range(3):
                residual = (b_long - (np.clongdouble(sk) * xl - a_long @ xl)).astype(complex)
                step = scipy.linalg.lu_solve(lu, residual, check_finite=False)
                xl = xl + step
                if np.max(np.abs(step)) <= 1e-17 * np.max(np.abs(xl)):
                    break
            out[k] = (c.astype(np.longdouble) @ xl).astype(complex) + d    # C x cancels too
        else:
            x = x + scipy.linalg.lu_solve(lu, b - m @ x, check_finite=False)
            out[k] = c @ x + d
    return out


class _SchurForm:
    """H = C (s I - A)^-1 B + D from A = Z T Z^H (complex Schur, backward stable, of the
    balanced A): one blocked back substitution of the triangular (s I - T) for every
    frequency at once, on the side with fewer columns (the transpose's, reversed, is
    upper triangular too), n^2 r / 2 per frequency where an LU solve costs n^3 / 3,
    then one step of iterative refinement on the original system's residual. On the
    plant of bsc_reference's global loop (286 states, 3 drives to one readout) this is
    7e-15 per channel against solves refined in extended precision, where the
    unrefined Schur solve is 9e-10 off and a plain LU 6e-13."""

    def __init__(self, a, b, c, d):
        a_bal, b_bal, c_bal = _balanced(a, b, c)
        t, z = scipy.linalg.schur(a_bal, output="complex", check_finite=False)
        self.poles, self.d, self.shape = np.diag(t), d, (c.shape[0], b.shape[1])
        self.right = b.shape[1] <= c.shape[0]
        if self.right:       # X = (s I - A)^-1 B, H = C X
            self.tri, self.basis, self.system, self.given, self.outer = t, z, a_bal, b_bal, c_bal
        else:                # W = (s I - A)^-T C^T, H^T = B^T W
            self.tri, self.basis, self.system, self.given, self.outer = \
                t.T[::-1, ::-1], z.conj()[:, ::-1], a_bal.T, c_bal.T, b_bal.T
        self.given_schur = self.basis.conj().T @ self.given      # the same at every frequency

    def response(self, s: np.ndarray) -> np.ndarray:
        n, r = self.given.shape
        p, m = self.shape
        h = np.empty((len(s), p, m), dtype=complex)
        step = max(1, HELD // (n * r))
        for start in range(0, len(s), step):
            part = s[start:start + step]

            def solve(rhs):      # (n, F, r) in Schur coordinates -> (n, F r) in the model's
                return self.basis @ _upper_solves(self.tri, rhs, part).reshape(n, -1)

            x = solve(np.repeat(self.given_schur[:, None, :], len(part), axis=1))
            shaped = (n, len(part), r)
            residual = self.given[:, None, :] - (part[None, :, None] * x.reshape(shaped)
                                                 - (self.system @ x).reshape(shaped))
            x += solve((self.basis.conj().T @ residual.reshape(n, -1)).reshape(shaped))
            y = (self.outer @ x).reshape(self.outer.shape[0], len(part), r)
            h[start:start + step] = np.transpose(y, (1, 0, 2) if self.right else (1, 2, 0)) + self.d
        return h


def _upper_solves(t, rhs, s):
    """X[:, f] = (s_f I - T)^-1 rhs[:, f] for upper triangular T, every frequency f at
    once (rhs: n x F x r, complex, overwritten: it is the caller's scratch): back
    substitution by blocks of rows, the rows above each block updated by one GEMM."""
    n = rhs.shape[0]
    x = rhs
    flat = x.reshape(n, -1)
    for end in range(n, 0, -BLOCK):
        begin = max(0, end - BLOCK)
        for k in range(end - 1, begin - 1, -1):
            if k + 1 < end:      # (s I - T)_kj = -T_kj above the diagonal
                x[k] += np.tensordot(t[k, k + 1:end], x[k + 1:end], axes=(0, 0))
            x[k] /= (s - t[k, k])[:, None]
        if begin:
            flat[:begin] += t[:begin, begin:end] @ flat[begin:end]
    return x


def _probes(s: np.ndarray, poles: np.ndarray, count: int) -> np.ndarray:
    """Indices of probe frequencies: ``count`` spread evenly in log frequency, and as
    many nearest the least damped poles inside the range."""
    probes = set(np.linspace(0, len(s) - 1, min(len(s), count)).astype(int))
    inside = poles[(np.abs(poles) >= np.abs(s).min() / 2) & (np.abs(poles) <= np.abs(s).max() * 2)]
    if len(inside):
        near = np.argmin(np.abs(s[:, None] - 1j * np.abs(inside)[None, :]), axis=0)
        damping = np.abs(inside.real) / np.maximum(np.abs(inside), 1e-300)
        probes.update(near[np.argsort(damping)[:count]].tolist())
    return np.array(sorted(probes))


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
        if not np.isfinite(self.condition) or self.condition > MAX_CONDITION:
            raise np.linalg.LinAlgError("no usable eigenvector basis")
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


def _check(a, b, c, d, s, poles: np.ndarray, h, channel_scale: np.ndarray, count: int,
           extended: bool | None = None) -> float:
    """Largest per-channel error of h against refined direct solves at probe
    frequencies (``count`` evenly spread, as many nearest the least damped poles),
    relative to each channel's largest value (channels below 1e-12 of the largest
    are not judged)."""
    if len(s) == 0:
        return 0.0
    idx = _probes(s, poles, count)
    ref = _direct(a, b, c, d, s[idx], extended)
    kept = channel_scale > 1e-12 * channel_scale.max()
    if not np.any(kept):
        return float(np.max(np.abs(h[idx] - ref)))
    return float(np.max(np.max(np.abs(h[idx] - ref), axis=0)[kept] / channel_scale[kept]))
