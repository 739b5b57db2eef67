"""Compare a model with measured transfer functions: where, and how much, it fails.

The statistics are those of the measurement: each point's complex residual
H_model - H_data divided by its absolute standard uncertainty |H_data| sigma, whose
squared magnitude averages 2 for a model that is right (sigma is the standard
deviation of ln|H| and of the phase alike). So

    chi2_per_point = mean |H_model - H_data|^2 / (2 |H_data|^2 sigma^2)

is near 1 when "the model is as good as the noise allows". The reported ``error`` is
the inverse-variance weighted RMS relative error |H_model / H_data - 1|; per channel
and per decade of frequency the log-magnitude and phase errors are given too.
Resonances are compared as poles of the model against peaks of the largest singular
value of the measured H(f) across channels (the complex mode indicator function).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.signal

from sysid.subspace import PHYSICAL_DAMPING

from ..data.channelmap import check_signals
from ..data.measurement import TransferData
from ..errors import require
from ..system.signals import System

MAX_SIGMA = 0.5      # points less certain than this carry no weight in the error figure
CONSISTENT = 1.5     # chi2 per point below which a model counts as explaining the data
MIN_POINTS = 10      # usable points below which there is nothing to judge
UNINFORMATIVE = 1.0  # a channel uncertain by more than this (relative) at every point says nothing:
                     # uncertainty 1e6 everywhere had made any model "consistent" (chi2 1.8e-13)


def json_value(value):
    """A JSON value: numpy scalars as numbers, NaN and infinity as null."""
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


@dataclass(frozen=True)
class ChannelFit:
    output: str
    input: str
    error: float              # weighted RMS relative error
    chi2_per_point: float     # NaN for a channel without a usable point
    log_magnitude_rms: float  # weighted RMS of ln(|H_model| / |H_data|)
    phase_rms_deg: float      # weighted RMS of the phase difference
    points: int = 0           # usable points
    free_gain: float | None = None   # the fitted overall gain, for a channel known up to one

    def to_dict(self) -> dict:
        return {k: json_value(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class BandFit:
    low_hz: float
    high_hz: float
    error: float
    chi2_per_point: float
    points: int


@dataclass(frozen=True)
class Resonance:
    """A resonance seen in the model, the data or both ('matched', 'shifted',
    'missing in model', 'not in data')."""

    status: str
    model_hz: float | None
    data_hz: float | None
    model_damping: float | None
    data_damping: float | None

    def __str__(self) -> str:
        f = lambda x: "-" if x is None else f"{x:.4g}"
        shift = (f" ({(self.model_hz / self.data_hz - 1):+.2%})"
                 if self.model_hz and self.data_hz else "")
        return (f"{self.status:>16}: model {f(self.model_hz)} Hz (zeta {f(self.model_damping)}), "
                f"data {f(self.data_hz)} Hz (zeta {f(self.data_damping)}){shift}")


@dataclass(frozen=True)
class Comparison:
    """Model against data: the figures, and the arrays to plot or fit."""

    data: TransferData
    model_response: np.ndarray    # (F, O, I), aligned with data
    residual: np.ndarray          # (F, O, I) complex, (H_model - H_data) / (|H_data| sigma)
    error: float
    chi2_per_point: float
    channels: list[ChannelFit]
    bands: list[BandFit]
    resonances: list[Resonance]
    points: int = 0                      # usable points (the chi2 is their mean)
    nothing_to_judge: str | None = None  # why the data cannot judge the model, if it cannot

    @property
    def consistent(self) -> bool:
        """The model explains the data to the noise (never without data to judge)."""
        return self.nothing_to_judge is None and self.chi2_per_point < CONSISTENT

    def worst_channels(self, n: int = 5) -> list[ChannelFit]:
        judged = [c for c in self.channels if c.points]
        return sorted(judged, key=lambda c: -c.chi2_per_point)[:n]

    def to_dict(self) -> dict:
        return {"error": json_value(self.error), "chi2_per_point": json_value(self.chi2_per_point),
                "points": self.points, "unusable_points": int(self.residual.size - self.points),
                "consistent": self.consistent, "nothing_to_judge": self.nothing_to_judge,
                "channels": [c.to_dict() for c in self.channels],
                "bands": [{k: json_value(v) for k, v in b.__dict__.items()} for b in self.bands],
                "resonances": [{k: json_value(v) for k, v in r.__dict__.items()} for r in self.resonances]}

    def __str__(self) -> str:
        skipped = self.residual.size - self.points
        if self.nothing_to_judge:
            return f"nothing to judge: {self.nothing_to_judge} ({self.points} usable of {self.residual.size} points)"
        lines = [f"model vs data: weighted relative error {self.error:.3g}, "
                 f"chi2 per point {self.chi2_per_point:.3g} over {self.points} points"
                 + (f" ({skipped} unmeasured left out)" if skipped else "")
                 + f" ({'consistent with the noise' if self.consistent else 'the model fails'})",
                 "worst channels (output <- input):"]
        for c in self.worst_channels():
            lines.append(f"  {c.output:>14} <- {c.input:<14} chi2/pt {c.chi2_per_point:10.3g}  "
                         f"error {c.error:8.3g}  |dlnH| {c.log_magnitude_rms:7.3g}  dphase {c.phase_rms_deg:6.2f} deg")
        lines.append("by frequency band:")
        for b in self.bands:
            lines.append(f"  {b.low_hz:8.3g} - {b.high_hz:<8.3g} Hz  chi2/pt {b.chi2_per_point:10.3g}  "
                         f"error {b.error:8.3g}")
        if self.resonances:
            lines.append("resonances:")
            lines.extend(f"  {r}" for r in self.resonances)
        return "\n".join(lines)

    def plots(self, folder: str | Path) -> list[Path]:
        from ..plots import comparison_plots
        return comparison_plots(self, Path(folder))


def model_response(system: System, data: TransferData, closed: bool = False) -> np.ndarray:
    """The model's response on the data's channels (model signal names: a channel map
    renames the data's) and frequencies."""
    check_signals(data, system.input_names(), system.output_names())
    return system.response(list(data.inputs), list(data.outputs), data.frequency_hz, closed=closed)


def residuals(model: np.ndarray, data: TransferData) -> np.ndarray:
    """(H_model - H_data) / (|H_data| sigma): unit variance per real part for a right
    model; zero at the points that are not usable."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (model - data.response) / (np.abs(data.response) * data.uncertainty)
    return np.where(data.usable & np.isfinite(r), r, 0.0)


def compare(system: System, data: TransferData, *, closed: bool = False,
            band_edges_hz: np.ndarray | None = None) -> Comparison:
    """The model against the data. Transfer functions the data knows only up to a gain
    (``metadata["free_gain"]``, from a channel map) are compared in shape: each
    gets the real gain that fits it best."""
    require("system", system, System, "a System (iw.build(model))")
    require("data", data, TransferData, "a TransferData (iw.load_measurement(path))")
    model = model_response(system, data, closed)
    return compare_arrays(model, data, system=system, band_edges_hz=band_edges_hz, closed=closed)


def _free_gains(model: np.ndarray, data: TransferData) -> dict[tuple[int, int], float]:
    """The weighted least-squares real gain g of each free transfer function:
    minimizes sum |g H_model - H_data|^2 / (|H_data| sigma)^2 over its usable points."""
    out = {}
    for name_out, name_in in data.metadata.get("free_gain", []):
        o, i = data.outputs.index(name_out), data.inputs.index(name_in)
        use = data.usable[:, o, i]
        w = 1 / (np.abs(data.response[use, o, i]) * data.uncertainty[use, o, i]) ** 2
        m, d = model[use, o, i], data.response[use, o, i]
        denominator = float(np.sum(w * np.abs(m) ** 2))
        out[(o, i)] = float(np.sum(w * (np.conj(m) * d).real) / denominator) if denominator > 0 else 1.0
    return out


def _nothing_to_judge(data: TransferData, model: np.ndarray) -> str | None:
    """Why the data cannot judge the model, or None when it can."""
    usable = data.usable
    if usable.sum() < MIN_POINTS:
        return f"{int(usable.sum())} usable points, fewer than {MIN_POINTS} (non-finite, zero or unmeasured data)"
    for o, name_out in enumerate(data.outputs):
        for i, name_in in enumerate(data.inputs):
            h = data.response[:, o, i]
            # a channel declared unmeasured (infinite uncertainty everywhere: a pair a
            # measurement left out) is simply not judged; one whose values are broken is
            if not usable[:, o, i].any() and not np.all(np.isinf(data.uncertainty[:, o, i])):
                why = ("all zero" if np.all(h[np.isfinite(h)] == 0) and np.isfinite(h).any()
                       else "no finite value" if not np.isfinite(h).any() else "no usable point")
                return f"channel {name_out} <- {name_in} has no usable point ({why})"
            sigma = data.uncertainty[:, o, i][usable[:, o, i]]
            if len(sigma) and np.min(sigma) > UNINFORMATIVE:
                return (f"channel {name_out} <- {name_in} is uncertain by more than {UNINFORMATIVE:.0%} at every "
                        f"point (at least {np.min(sigma):.3g}, relative): it holds no information (leave it out, "
                        "or mark it unmeasured)")
    return None


def compare_arrays(model: np.ndarray, data: TransferData, *, system: System | None = None,
                   band_edges_hz: np.ndarray | None = None, closed: bool = False) -> Comparison:
    gains = _free_gains(model, data)
    if gains:
        model = model.copy()
        for (o, i), g in gains.items():
            model[:, o, i] *= g
    usable = data.usable
    r = residuals(model, data)
    chi2 = np.abs(r) ** 2 / 2
    weight = np.where(usable & (data.uncertainty < MAX_SIGMA), (1 / np.maximum(data.uncertainty, 1e-6)) ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = model / data.response
    ratio = np.where(np.isfinite(ratio), ratio, 1.0)
    rel = np.abs(ratio - 1) ** 2
    logmag = np.log(np.abs(np.where(ratio == 0, 1.0, ratio))) ** 2
    phase = np.angle(ratio) ** 2

    def wrms(x, w):
        return float(np.sqrt(np.sum(w * x) / np.sum(w))) if np.sum(w) > 0 else float("nan")

    def mean_chi2(values, mask):
        n = int(mask.sum())
        return (float(np.sum(values[mask]) / n) if n else float("nan")), n

    channels = []
    for a, o in enumerate(data.outputs):
        for b, i in enumerate(data.inputs):
            c2, n = mean_chi2(chi2[:, a, b], usable[:, a, b])
            channels.append(ChannelFit(o, i, wrms(rel[:, a, b], weight[:, a, b]), c2, wrms(logmag[:, a, b], weight[:, a, b]),
                                       float(np.degrees(wrms(phase[:, a, b], weight[:, a, b]))), n, gains.get((a, b))))
    f = data.frequency_hz
    if band_edges_hz is None:
        band_edges_hz = 10.0 ** np.arange(np.floor(np.log10(f.min())), np.ceil(np.log10(f.max())) + 1)
    bands = []
    for lo, hi in zip(band_edges_hz[:-1], band_edges_hz[1:]):
        m = ((f >= lo) & (f < hi))[:, None, None] & usable
        if m.any():
            c2, n = mean_chi2(chi2, m)
            bands.append(BandFit(float(lo), float(hi), wrms(rel[m], weight[m]), c2, n))
    resonances = compare_resonances(system, data, closed) if system is not None else []
    total, n = mean_chi2(chi2, usable)
    return Comparison(data, model, r, wrms(rel, weight), total, channels, bands, resonances, n,
                      _nothing_to_judge(data, model))


def data_resonances(data: TransferData, prominence: float = 0.3) -> list[tuple[float, float]]:
    """(frequency, damping ratio) of the peaks of the largest singular value of H(f):
    peaks prominent by ``prominence`` decades, damping from the half-power width."""
    sigma = np.linalg.svd(np.where(data.usable, data.response, 0.0), compute_uv=False)[:, 0]
    level = np.log10(np.maximum(sigma, 1e-300))
    peaks, _ = scipy.signal.find_peaks(level, prominence=prominence)
    f = data.frequency_hz
    found = []
    for p in peaks:
        half = sigma[p] / np.sqrt(2)
        lo = p
        while lo > 0 and sigma[lo] > half:
            lo -= 1
        hi = p
        while hi < len(f) - 1 and sigma[hi] > half:
            hi += 1
        width = f[hi] - f[lo]
        found.append((float(f[p]), float(width / (2 * f[p]))))
    return found


def compare_resonances(system: System, data: TransferData, closed: bool = False,
                       tolerance: float = 0.05) -> list[Resonance]:
    """Model poles in the data's band against the data's resonances: matched (within
    a frequency bin), shifted (within ``tolerance``), missing in the model, not in data.
    The band is where the data was measured (its usable points)."""
    f = data.frequency_hz[data.usable.any(axis=(1, 2))]
    if len(f) < 2:
        return []
    modes = system.modes(closed=closed)
    poles = [(float(fr), float(z)) for fr, z in zip(modes.frequency_hz, modes.damping_ratio)
             if f.min() <= fr <= f.max() and np.isfinite(z) and z < PHYSICAL_DAMPING]
    peaks = data_resonances(data)
    resolution = float(np.median(np.diff(f)))
    used, out = set(), []
    for fd, zd in peaks:
        options = [(abs(fm - fd), k) for k, (fm, _) in enumerate(poles) if k not in used
                   and abs(fm - fd) <= tolerance * fd]
        if options:
            _, k = min(options)
            used.add(k)
            fm, zm = poles[k]
            status = "matched" if abs(fm - fd) <= resolution else "shifted"
            out.append(Resonance(status, fm, fd, zm, zd))
        else:
            out.append(Resonance("missing in model", None, fd, None, zd))
    # a model pole whose peak the data does not show (it may be hidden by a neighbour)
    out.extend(Resonance("not in data", fm, None, zm, None) for k, (fm, zm) in enumerate(poles)
               if k not in used)
    return sorted(out, key=lambda r: r.data_hz or r.model_hz)
