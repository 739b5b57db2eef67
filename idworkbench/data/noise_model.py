"""Measured noise ASDs: read from a file (:func:`read_asd`: a DTT spectrum, or text
columns), and fitted to a filter in the model files' convention (:func:`fit_asd`): the
noise model a blend or a sensor correction is designed against
(:mod:`idworkbench.system.blends`); a budget reads its measured spectra the same way.

The filter is gain * prod(1 + s / z_i) / prod(1 + s / p_j), with real corners z_i, p_j
in Hz and no more zeros than poles: stable, minimum phase and proper, as a noise model
must be. Its magnitude is fitted to the ASD in log-log (every decade weighs alike,
whatever the spacing of the measured lines), for each count of poles and zeros up to
``max_order``; the fewest corners that meet the tolerance win, else the closest fit
(adding corners stops when two more no longer cut the error by a fifth: the scatter, or
what real corners cannot follow, is left). Resonances are not fitted: on the end
station's floor spectrum (1-19 Hz, peaks at 8 and 19 Hz) the fit stays 0.17 decades
(50 %) rms from the lines, and says so; a smooth sensor noise is followed to a few %.
Outside the measured band the filter is its asymptotes: a design over all frequencies
takes them for the noise there.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize

from ..errors import ModelError
from ..limits import check_file
from ..model.filters import Filter

POINTS = 200            # log-spaced bins the ASD is averaged in
TOLERANCE = 0.02        # decades: the rms of log10(fit / ASD) that is good enough (5 %)
MAX_ORDER = 6           # poles at most
REACH = 100.0           # corners may sit this far outside the measured band
STARTS = 2              # fits of each order from corners drawn at random, besides the spread,
EVALUATIONS = 150       # ... each of at most this many evaluations (a fit that has not settled by then
                        # is in a valley that leads nowhere: 900 had cost 5 of a fit's 6.6 s)


@dataclass(frozen=True)
class NoiseFit:
    """The fitted filter, the points it was fitted to, and how close it came."""

    filter: Filter
    freq_hz: np.ndarray       # Hz, the bins' mean frequencies (geometric)
    asd: np.ndarray           # the measured ASD there (units / rtHz, the geometric mean of each bin)
    rms_error: float          # decades, rms of log10(fit / ASD)
    worst_error: float        # decades, the largest |log10(fit / ASD)|

    def __str__(self) -> str:
        f = self.filter
        return (f"noise fit: gain {f.gain:.4g}, zeros {[round(z, 6) for z in f.zeros_hz]} Hz, poles "
                f"{[round(p, 6) for p in f.poles_hz]} Hz; within {100 * (10 ** self.rms_error - 1):.2g} % rms, "
                f"{100 * (10 ** self.worst_error - 1):.2g} % worst, over {self.freq_hz[0]:.3g}-{self.freq_hz[-1]:.3g} Hz")

    def to_dict(self) -> dict:
        return {"gain": self.filter.gain, "zeros_hz": list(self.filter.zeros_hz),
                "poles_hz": list(self.filter.poles_hz), "rms_error_decades": self.rms_error,
                "worst_error_decades": self.worst_error}


def read_asd(table: dict, key: str, source: str, folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz, ascending) and ASD of ``table["file"]`` (relative to ``folder``):
    a DTT spectrum (``.xml``, its ``channel`` if it holds several) or two text columns,
    frequency (Hz) and ASD; times ``scale``, divided by (2 pi f)^``integrate`` (a velocity
    spectrum, integrate = 1, gives displacement). Errors name ``source`` and ``key``."""
    path = folder / table["file"]
    if path.suffix.lower() == ".xml":
        from .dtt import read_dtt_spectrum
        measured = read_dtt_spectrum(path, table.get("channel"))
        data = np.column_stack([measured.frequency_hz, measured.asd])
    else:
        try:
            data = np.loadtxt(check_file(path, "ASD file"), ndmin=2)
        except (OSError, ValueError, UnicodeDecodeError) as err:
            # where, never what: the error must not quote a file a spec may point anywhere
            where = re.search(r"at row (\d+)", str(err))
            raise ModelError(f"cannot read the ASD file {path}"
                             + (f": line {int(where.group(1)) + 1} is not two numbers" if where else
                                ": not a text file of numbers"), file=source, key=f"{key}.file",
                             expected="two columns: frequency (Hz), ASD") from None
    if data.shape[1] < 2 or np.any(data[:, :2] <= 0):
        raise ModelError(f"{path}: expected two positive columns", file=source, key=f"{key}.file",
                         expected="frequency (Hz), ASD")
    try:
        scale, integrate = float(table.get("scale", 1.0)), int(table.get("integrate", 0))
    except (TypeError, ValueError) as err:
        raise ModelError(f"bad scale or integrate: {err}", file=source, key=key,
                         expected="scale = number, integrate = 0, 1 or 2") from None
    order = np.argsort(data[:, 0])
    f = data[order, 0]
    return f, scale * data[order, 1] / (2 * np.pi * f) ** integrate


def fit_asd(freq_hz, asd, *, max_order: int = MAX_ORDER, tolerance: float = TOLERANCE,
            what: str = "noise") -> NoiseFit:
    """The filter (module docstring) whose magnitude follows ``asd`` (units / rtHz) at
    ``freq_hz`` (Hz, positive, two decades or less are fine)."""
    try:
        f, a = np.asarray(freq_hz, dtype=float).ravel(), np.asarray(asd, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ModelError(f"frequencies {str(freq_hz)[:30]} and ASD {str(asd)[:30]} are not arrays of numbers",
                         key=what, expected="two arrays of numbers of one length (Hz, units/rtHz)") from None
    if f.shape != a.shape or f.size < 3:
        raise ModelError(f"{f.size} frequencies and {a.size} ASD values", key=what,
                         expected="as many ASD values as frequencies, three or more")
    good = np.isfinite(f) & np.isfinite(a) & (f > 0) & (a > 0)
    if not np.all(good):
        raise ModelError(f"{int(np.sum(~good))} of {f.size} points are not positive and finite", key=what,
                         expected="positive frequencies and ASD values")
    grid, target = _binned(np.log10(f), np.log10(a))
    best, fewer = None, np.inf         # the best fit so far, and its rms two corners fewer
    for total in range(0, 2 * max_order + 1):          # corners, fewest first
        for poles in range((total + 1) // 2, min(total, max_order) + 1):
            fit = _fit(grid, target, total - poles, poles)
            if best is None or fit[0] < best[0] - 1e-12:
                best = fit
        # enough: within the tolerance, or two more corners no longer help (the scatter left)
        if best[0] <= tolerance or (total % 2 == 0 and best[0] > 0.8 * fewer):
            break
        if total % 2 == 0:
            fewer = best[0]
    rms, x, zeros = best
    return NoiseFit(_filter(x, zeros), grid, 10 ** target, float(rms),
                    float(np.max(np.abs(_log_magnitude(x, zeros, grid) - target))))


def _binned(log_f: np.ndarray, log_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean log ASD in each of POINTS log-spaced bins that holds measured lines
    (Hz, log10 ASD): each decade weighs alike, and a dense measurement's scatter averages
    down."""
    edges = np.linspace(log_f.min(), log_f.max(), POINTS + 1)
    which = np.clip(np.searchsorted(edges, log_f, side="right") - 1, 0, POINTS - 1)
    held = np.unique(which)
    mean = lambda v: np.array([v[which == k].mean() for k in held])
    return 10 ** mean(log_f), mean(log_a)


def _log_magnitude(x: np.ndarray, zeros: int, f: np.ndarray) -> np.ndarray:
    """log10 |N(j 2 pi f)| for x = [log10 gain, log10 zeros (Hz)..., log10 poles (Hz)...]."""
    corner = lambda c: 0.5 * np.log10(1 + (f[:, None] / 10.0 ** c[None, :]) ** 2)
    return x[0] + corner(x[1:1 + zeros]).sum(axis=1) - corner(x[1 + zeros:]).sum(axis=1)


def _fit(f: np.ndarray, target: np.ndarray, zeros: int, poles: int) -> tuple[float, np.ndarray, int]:
    """The least-squares fit with that many zeros and poles, from corners spread over
    the band (zeros and poles alternating where the slope rises and falls): (rms, x, zeros)."""
    lo, hi = np.log10(f[0] / REACH), np.log10(f[-1] * REACH)
    n = zeros + poles
    spread = np.linspace(np.log10(f[0]), np.log10(f[-1]), n + 2)[1:-1] if n else np.empty(0)
    # where the measured slope falls most, the poles; where it rises, the zeros
    slope = np.gradient(target, np.log10(f))
    bend = np.interp(spread, np.log10(f), np.gradient(slope, np.log10(f)))
    rank = np.argsort(bend)
    x0 = np.concatenate([[np.median(target)], np.sort(spread[rank[n - zeros:]]), np.sort(spread[rank[:poles]])])
    bounds = (np.r_[-np.inf, np.full(n, lo)], np.r_[np.inf, np.full(n, hi)])
    # and from STARTS corners drawn over the reach (the same draws every call): from the
    # spread alone, 1e-8 sqrt(1 + f^-4) over 0.01-100 Hz had ended 190 % rms off, its
    # poles at the band's ends, where two near 0.01 Hz and a zero pair at 1 Hz fit it
    draws = np.random.default_rng(0).uniform(lo, hi, (STARTS, n))
    starts = [x0] + [np.concatenate([[np.median(target)], np.sort(d[:zeros]), np.sort(d[zeros:])]) for d in draws]
    best = None
    for start in starts:
        result = scipy.optimize.least_squares(lambda x: _log_magnitude(x, zeros, f) - target, start,
                                              bounds=bounds, x_scale=1.0, max_nfev=EVALUATIONS)
        rms = float(np.sqrt(np.mean(result.fun ** 2)))
        if best is None or rms < best[0]:
            best = (rms, result.x, zeros)
    return best


def _filter(x: np.ndarray, zeros: int) -> Filter:
    return Filter(float(10 ** x[0]), tuple(sorted(float(10 ** c) for c in x[1:1 + zeros])),
                  tuple(sorted(float(10 ** c) for c in x[1 + zeros:])))
