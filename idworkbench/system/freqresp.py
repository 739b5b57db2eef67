"""Frequency response of MIMO state-space models at many frequencies, fast and checked.

H(s) = C (s I - A)^-1 B + D. A direct solve costs n^3 per frequency. Here A is
diagonalized once, A = V diag(lambda) V^-1, so that

    H(s) = H(s0) + (C V) diag((s0 - s) / ((s - lambda)(s0 - lambda))) (V^-1 B),

anchored on an exact solve H(s0) at the nearest of one anchor per decade, which costs
n p m per frequency: linear in the number of states for each of the p x m entries
the answer has. The eigenvector basis can be ill-conditioned (nearly
defective A, e.g. repeated poles of a filter bank); then the modal sum loses digits,
about eps * cond(V). The result is therefore checked against direct solves at probe
frequencies, including those nearest the poles where the loss is worst, and if it
misses the tolerance the computation falls back to a direct solve per frequency,
which is exact. (A complex-Schur path with one triangular solve per frequency was
backward stable too, but its Python-level loop made it slower than the LU solves it
was to save: 20.9 s against 2.8 s on the double stage's 168 states at 2000
frequencies.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

CHUNK = 512          # frequencies per batch: bounds memory at CHUNK * p * m complex numbers


@dataclass(frozen=True)
class ResponseReport:
    """How a response was computed: 'modal' or 'direct', and the checked error."""

    method: str
    checked_error: float       # max over probes of |H - H_direct| / |H_direct| (Frobenius)
    eigenvector_condition: float


def frequency_response(a, b, c, d, freqs_hz, *, tolerance: float = 1e-10,
                       method: str = "auto", report: bool = False):
    """Complex response H[f, output, input] at ``freqs_hz`` (Hz).

    ``method``: 'auto' (modal, checked, direct solves if the check fails), 'modal', or
    'direct' (a solve per frequency; the reference). With ``report=True`` returns
    (H, ResponseReport)."""
    a, b, c, d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (a, b, c, d))
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float).ravel()
    n = a.shape[0]
    if n == 0:
        h = np.broadcast_to(d, (len(s),) + d.shape).astype(complex)
        return (h, ResponseReport("static", 0.0, 1.0)) if report else h
    if method == "direct":
        h = _direct(a, b, c, d, s)
        return (h, ResponseReport("direct", 0.0, np.nan)) if report else h
    # Balancing (a diagonal similarity) first: suspension models mix stiff wires (1e10)
    # and slow filters (1e-2) in one A; orthogonal transformations are only norm-wise
    # accurate and would smear eps |A| over the small entries (seen: 2 % errors).
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    a_bal, b_bal, c_bal = a / scale[:, None] * scale[None, :], b / scale[:, None], c * scale[None, :]
    if method not in ("auto", "modal"):
        raise ValueError(f"unknown method {method!r}: 'auto', 'modal' or 'direct'")
    lam, v = scipy.linalg.eig(a_bal)
    cond = float(np.linalg.cond(v))
    if np.isfinite(cond):
        h = _modal(lam, v, a_bal, b_bal, c_bal, d, s)
        error = _check(a, b, c, d, s, lam, h) if method == "auto" else np.nan
        if method == "modal" or error <= tolerance:
            return (h, ResponseReport("modal", error, cond)) if report else h
    h = _direct(a, b, c, d, s)           # slower, but right: one LU solve per frequency
    return (h, ResponseReport("direct", 0.0, cond)) if report else h


def _direct(a, b, c, d, s):
    eye = np.eye(a.shape[0])
    return np.stack([c @ np.linalg.solve(si * eye - a, b) + d for si in s])


def _anchors(s: np.ndarray, poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One anchor frequency per decade of the requested range (none on a pole), and
    for each requested frequency the index of its nearest anchor in log frequency."""
    mag = np.abs(s)
    logs = np.log10(mag[mag > 0]) if np.any(mag > 0) else np.zeros(1)
    lo, hi = logs.min(), logs.max()
    anchors = 1j * 10 ** np.linspace(lo, hi, max(2, int(np.ceil(hi - lo)) + 1))
    anchors = anchors[~np.any(np.isclose(anchors[:, None], poles[None, :], rtol=1e-12, atol=0), axis=1)]
    nearest = np.argmin(np.abs(np.log10(np.maximum(mag, 1e-300))[:, None]
                               - np.log10(np.abs(anchors))[None, :]), axis=1)
    return anchors, nearest


def _modal(lam, v, a, b, c, d, s):
    """Modal sum anchored on exact solves: H(s) = H(s0) + C V diag((s0 - s) /
    ((s - lambda)(s0 - lambda))) V^-1 B, with H(s0) from an LU solve at the anchor
    nearest to s. The plain sum would add large static parts of fast modes that
    cancel at low frequency (seen: 2e-8 errors at 0.01 Hz); anchored, each term
    vanishes as s -> s0."""
    right = np.linalg.solve(v, b)              # V^-1 B, n x m
    left = c @ v                               # C V, p x n
    p, m = c.shape[0], b.shape[1]
    # residues r_k = outer(left[:, k], right[k, :]) as rows: H = W @ R is one big GEMM
    residues = (left.T[:, :, None] * right[:, None, :]).reshape(len(lam), p * m)
    anchors, nearest = _anchors(s, lam)
    exact = _direct(a, b, c, d, anchors).reshape(len(anchors), p * m)
    out = np.empty((len(s), p * m), dtype=complex)
    for start in range(0, len(s), CHUNK):
        chunk, near = s[start:start + CHUNK, None], nearest[start:start + CHUNK]
        s0 = anchors[near][:, None]
        weights = (s0 - chunk) / ((chunk - lam) * (s0 - lam))                 # F x n
        out[start:start + CHUNK] = weights @ residues + exact[near]
    return out.reshape(len(s), p, m)


def _check(a, b, c, d, s, lam: np.ndarray, h) -> float:
    """Largest relative error of h against direct solves at probe frequencies."""
    if len(s) == 0:
        return 0.0
    probes = set(np.linspace(0, len(s) - 1, min(len(s), 12)).astype(int))
    # the frequencies nearest to the poles, least damped first: where errors are worst
    near = np.argmin(np.abs(s[:, None] - 1j * np.abs(lam)[None, :]), axis=0)
    damping = np.abs(lam.real) / np.maximum(np.abs(lam), 1e-300)
    probes.update(near[np.argsort(damping)[:12]].tolist())
    idx = np.array(sorted(probes))
    ref = _direct(a, b, c, d, s[idx])
    num = np.linalg.norm(h[idx] - ref, axis=(1, 2))
    den = np.maximum(np.linalg.norm(ref, axis=(1, 2)), 1e-300)
    return float(np.max(num / den))
