"""Frequency response of MIMO state-space models at many frequencies, fast and checked.

H(s) = C (s I - A)^-1 B + D. A direct solve costs n^3 per frequency. Here A is
diagonalized once, A = V diag(lambda) V^-1, so that

    H(s) = (C V) diag(1 / (s - lambda)) (V^-1 B) + D,

which costs n p m per frequency: linear in the number of states for each of the p x m
entries the answer has. The eigenvector basis can be ill-conditioned (nearly
defective A, e.g. repeated poles of a filter bank); then the modal sum loses digits,
about eps * cond(V). The result is therefore checked against direct solves at probe
frequencies, including those nearest the poles where the loss is worst, and if it
misses the tolerance the computation falls back to the complex Schur form
A = Z T Z^H, with one triangular solve (n^2 m) per frequency, which is backward stable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

CHUNK = 256          # frequencies per batch: bounds memory at CHUNK * p * n complex numbers


@dataclass(frozen=True)
class ResponseReport:
    """How a response was computed: 'modal' or 'schur', and the checked error."""

    method: str
    checked_error: float       # max over probes of |H - H_direct| / |H_direct| (Frobenius)
    eigenvector_condition: float


def frequency_response(a, b, c, d, freqs_hz, *, tolerance: float = 1e-10,
                       method: str = "auto", report: bool = False):
    """Complex response H[f, output, input] at ``freqs_hz`` (Hz).

    ``method``: 'auto' (modal, checked, Schur if the check fails), 'modal', 'schur',
    or 'direct' (a solve per frequency; the reference). With ``report=True`` returns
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
    if method in ("auto", "modal"):
        lam, v = scipy.linalg.eig(a)
        cond = float(np.linalg.cond(v))
        if np.isfinite(cond):
            h = _modal(lam, v, b, c, d, s)
            error = _check(a, b, c, d, s, lam, h) if method == "auto" else np.nan
            if method == "modal" or error <= tolerance:
                return (h, ResponseReport("modal", error, cond)) if report else h
    h = _schur(a, b, c, d, s)
    error = _check(a, b, c, d, s, None, h)
    return (h, ResponseReport("schur", error, np.nan)) if report else h


def _direct(a, b, c, d, s):
    eye = np.eye(a.shape[0])
    return np.stack([c @ np.linalg.solve(si * eye - a, b) + d for si in s])


def _modal(lam, v, b, c, d, s):
    right = np.linalg.solve(v, b)              # V^-1 B, n x m
    left = c @ v                               # C V, p x n
    out = np.empty((len(s), c.shape[0], b.shape[1]), dtype=complex)
    for start in range(0, len(s), CHUNK):
        chunk = s[start:start + CHUNK]
        weights = 1.0 / (chunk[:, None] - lam[None, :])          # F x n
        out[start:start + CHUNK] = (left[None, :, :] * weights[:, None, :]) @ right + d
    return out


def _schur(a, b, c, d, s):
    t, z = scipy.linalg.schur(a, output="complex")
    bz = z.conj().T @ b
    cz = c @ z
    eye = np.eye(a.shape[0])
    out = np.empty((len(s), c.shape[0], b.shape[1]), dtype=complex)
    for i, si in enumerate(s):
        out[i] = cz @ scipy.linalg.solve_triangular(si * eye - t, bz) + d
    return out


def _check(a, b, c, d, s, lam, h) -> float:
    """Largest relative error of h against direct solves at probe frequencies."""
    if len(s) == 0:
        return 0.0
    probes = set(np.linspace(0, len(s) - 1, min(len(s), 6)).astype(int))
    if lam is not None:
        # the frequencies nearest to the least-damped poles: where the modal sum is worst
        near = np.argmin(np.abs(s[:, None] - 1j * np.abs(lam.imag)[None, :]), axis=0)
        damping = np.abs(lam.real) / np.maximum(np.abs(lam), 1e-300)
        probes.update(near[np.argsort(damping)[:6]].tolist())
    idx = np.array(sorted(probes))
    ref = _direct(a, b, c, d, s[idx])
    num = np.linalg.norm(h[idx] - ref, axis=(1, 2))
    den = np.maximum(np.linalg.norm(ref, axis=(1, 2)), 1e-300)
    return float(np.max(num / den))
