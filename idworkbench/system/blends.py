"""Optimal complementary filters: the blend of N sensors of one degree of freedom that
the sensors' noise asks for, designed by the workbench's own synthesis.

Each sensor i reads the same motion plus its noise n_i, whose amplitude spectral density
is |N_i(j 2 pi f)| (a filter in the model files' convention, one-sided, in the sensor's
units per sqrt(Hz)). Filters H_1 .. H_N that sum to one pass the motion unchanged and
the noise as sum_i H_i n_i. With H_N = 1 - sum_{i<N} H_i the blended noise is

    n_N + sum_{i<N} H_i (n_i - n_N)

a feedback problem for the row K = [H_1 .. H_{N-1}] (measurements n_i - n_N, control
added to n_N; sensor N the one least noisy at high frequency, where the K found rolls
off): the generalized plant of Dehaeze's two-sensor method (KAGRA's `kontrol`
solves that one by Riccati synthesis), here for any N and solved by
:func:`synthesis.design.synthesize`. Objectives, each sensor's noise times its weight W_i:

- 'hinf': the peak over frequency of the blended noise ASD, sqrt(sum_i |H_i W_i N_i|^2);
- 'h2': its H2 norm, sqrt(2 int_0^inf sum_i |H_i W_i N_i B|^2 df): the blended noise's
  rms times sqrt(2), for one-sided ASDs; B a band-pass of the band asked for (second
  order at each edge), or 1 over all frequencies (finite where sensor N's noise falls).

A weight W on the blended noise itself (every sensor's) multiplies each W_i N_i.

The filters are those of one state-space controller, so their sum is one to rounding;
its order is the sum of the noises' (and weights') orders. What a blend achieves is
computed over frequency, filter by filter and noise by noise (:func:`_norm`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
import scipy.linalg
import scipy.optimize

from synthesis.design import synthesize
from synthesis.export import SAMPLE_RATE, export_controller
from synthesis.plant import GeneralizedPlant
from synthesis.verify import Controller

from ..errors import ModelError
from ..model.filters import TWO_PI, Filter, StateSpaceFilter
from .freqresp import frequency_response

OBJECTIVES = ("hinf", "h2")
RELAX = 1e-3           # H-infinity: the filters certified within this share of the optimum (the
                       # synthesis's default, tuned for controllers, had left a three-sensor blend 5 % above
                       # a nested pair's)
CONTROL_WEIGHT = 1e-3   # the weight of the control beside a band's (or a strictly proper weight's) blended
                        # noise (both scaled to 1)


@dataclass(frozen=True)
class Blend:
    """Complementary filters of named sensors, with what they achieve."""

    objective: str
    sensors: tuple[str, ...]
    filters: tuple[control.StateSpace, ...]     # H_i, in the order of ``sensors``
    noises: tuple[control.StateSpace, ...]      # W W_i N_i (B too for h2): what the objective weighs
    achieved: float                             # the objective, from the filters and noises computed anew
    bound: float                                # the synthesis's certified bound (inf: none, said in the notes)
    limit: float                                # what no blend beats, causal or not (see :func:`noise_limit`)
    band_hz: tuple[float, float] | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def order(self) -> int:
        return self.filters[0].nstates

    def response(self, freq_hz) -> np.ndarray:
        """[sensor, f] complex response of each filter."""
        return np.array([_response(h, freq_hz)[:, 0, 0] for h in self.filters])

    def blended_noise(self) -> control.StateSpace:
        """The blended weighted noise sum_i H_i W_i N_i, one output, every noise input."""
        return _blended(self.filters, self.noises)

    def blended_asd(self, freq_hz) -> np.ndarray:
        """sqrt(sum_i |H_i W_i N_i|^2) at ``freq_hz`` (Hz): the weighted blended noise."""
        return np.sqrt(_blended_power(self.filters, self.noises, freq_hz))

    def complementarity_error(self, freq_hz=None) -> float:
        """max |sum_i H_i - 1| over ``freq_hz`` (default 1e-4 to 1e4 Hz)."""
        f = np.logspace(-4, 4, 801) if freq_hz is None else freq_hz
        return float(np.max(np.abs(self.response(f).sum(axis=0) - 1)))

    def to_dict(self) -> dict:
        out = {"objective": self.objective, "achieved": self.achieved,
               "bound": self.bound if np.isfinite(self.bound) else None, "limit": self.limit,
               "order": self.order,
               "band_hz": list(self.band_hz) if self.band_hz else None,
               "complementarity_error": self.complementarity_error(), "notes": list(self.notes), "filters": {}}
        for name, h in zip(self.sensors, self.filters):
            num, den = (np.atleast_1d(np.squeeze(x)) for x in control.tfdata(control.tf(h)))
            out["filters"][name] = {"num": [float(x) for x in num], "den": [float(x) for x in den],
                                    **model_file_form(num, den)}
        return out

    def __str__(self) -> str:
        what = "peak blended noise" if self.objective == "hinf" else "H2 norm of the blended noise"
        lines = [f"{self.objective} blend of {', '.join(self.sensors)}: {what} {self.achieved:.4g} "
                 f"(certified bound {self.bound:.4g}; no blend beats {self.limit:.4g}), filters of order "
                 f"{self.order}, complementary to {self.complementarity_error():.1e}"]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def controller(self) -> Controller:
        """The blend as one controller: the blended signal from every sensor's reading
        (output "blend", inputs the sensors), each element its filter. The filters of
        :func:`optimal_blend` share one controller's states, so it has that order; other
        filters are stacked side by side."""
        systems = [control.ss(h) for h in self.filters]
        shared = all(np.array_equal(h.A, systems[0].A) and np.array_equal(h.C, systems[0].C) for h in systems)
        a = systems[0].A if shared else scipy.linalg.block_diag(*[h.A for h in systems])
        b = np.hstack([h.B for h in systems]) if shared else scipy.linalg.block_diag(*[h.B for h in systems])
        c = systems[0].C if shared else np.hstack([h.C for h in systems])
        return Controller(a, b, c, np.hstack([h.D for h in systems]), inputs=self.sensors, outputs=("blend",))

    def export(self, format: str, path: str | Path, *, sample_rate: float = SAMPLE_RATE,
               prefix: str = "BLEND") -> dict:
        """Write the filters as a controller is written (:func:`synthesis.export.export_controller`):
        to Foton, one module per sensor (``PREFIX_BLEND_SENSOR``), or as JSON, .mat or
        .npz; never over an existing file."""
        return export_controller(self.controller(), format, path, sample_rate=sample_rate, prefix=prefix,
                                 summary={k: v for k, v in self.to_dict().items() if k != "filters"})

    def plot(self, path: str | Path | None = None, freq_hz=None):
        """The filters' magnitudes, and each sensor's weighted noise beside the blend."""
        from ..plots import figure
        f = np.logspace(-3, 2, 500) if freq_hz is None else np.asarray(freq_hz, dtype=float)
        fig, (top, bottom) = figure(2, height=3.0)
        for name, h, n in zip(self.sensors, self.response(f), self.noises):
            top.loglog(f, np.abs(h), label=f"H {name}")
            bottom.loglog(f, _asd(n, f), lw=1, alpha=0.7, label=f"{name} noise")
        bottom.loglog(f, self.blended_asd(f), "k", lw=2, label="blended")
        top.set_ylabel("|H|")
        bottom.set_ylabel("weighted noise ASD (units / sqrt(Hz))")
        bottom.set_xlabel("frequency (Hz)")
        for ax in (top, bottom):
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize="small")
        top.set_title(f"{self.objective} optimal blend")
        if path is not None:
            fig.savefig(path, dpi=130)
        return fig


def model_file_form(num: np.ndarray, den: np.ndarray) -> dict:
    """gain, zeros_hz, poles_hz, resonant_zeros and resonant_poles of num / den as a
    model file writes a filter (roots in Hz, pairs as [f, Q], the gain at DC), or, for
    roots in the right half plane (which that form cannot write), the roots in rad/s."""
    zeros, poles = np.roots(np.trim_zeros(num, "f") if np.any(num) else [0.0]), np.roots(den)
    if np.any(zeros.real > 0) or np.any(poles.real > 0) or not np.any(num):
        return {"zeros_s": [[float(z.real), float(z.imag)] for z in zeros],
                "poles_s": [[float(p.real), float(p.imag)] for p in poles],
                "model_file_form": "none: right-half-plane roots"}
    out: dict = {"zeros_hz": [], "poles_hz": [], "resonant_zeros": [], "resonant_poles": []}
    for roots, real, pairs in ((zeros, "zeros_hz", "resonant_zeros"), (poles, "poles_hz", "resonant_poles")):
        for r in roots:
            if abs(r.imag) <= 1e-9 * max(abs(r), 1e-300):
                out[real].append(float(-r.real / TWO_PI))
            elif r.imag > 0:
                out[pairs].append([float(abs(r) / TWO_PI), float(abs(r) / (-2 * r.real))])
    normalized = Filter(1.0, tuple(out["zeros_hz"]), tuple(out["poles_hz"]),
                        tuple(map(tuple, out["resonant_zeros"])), tuple(map(tuple, out["resonant_poles"])))
    n1, d1 = normalized.polynomials()
    out["gain"] = float((num[np.flatnonzero(num)[0]] / den[0]) / (n1[0] / d1[0]))
    return out


def _system(noise: Filter | control.StateSpace, what: str) -> control.StateSpace:
    """A noise or weight as a stable, proper system with one output."""
    if not isinstance(noise, (Filter, StateSpaceFilter, control.StateSpace, control.TransferFunction)):
        raise ModelError(f"{what} is {type(noise).__name__}", key=what,
                         expected="a Filter (idworkbench.model.filters) or a python-control system")
    if isinstance(noise, (Filter, StateSpaceFilter)):
        if noise.relative_degree < 0:
            raise ModelError(f"{what} has more zeros than poles: an ASD model must be proper", key=what,
                             expected="as many poles as zeros, or more")
        noise = noise.statespace()
    sys = control.ss(noise)
    if sys.noutputs != 1:
        raise ModelError(f"{what} has {sys.noutputs} outputs", key=what, expected="one output (a sensor's noise)")
    if sys.nstates and np.max(np.linalg.eigvals(sys.A).real) >= 0:
        raise ModelError(f"{what} has poles with Re >= 0", key=what,
                         expected="poles in the left half plane (a root at 0 Hz would give infinite noise)")
    return sys


PROBE_HZ = np.logspace(-4, 4, 401)     # where a noise model is looked at before a design
NOISE_PEAK = (1e-30, 1e10)              # the range of a noise ASD's peak (SI per rtHz) a design takes
NOISE_SPREAD = 1e12                     # a sensor noisier than another by more than this at every frequency
                                        # takes no part in a blend (1e200 apart had been a LinAlgError)


def _noise(noise: Filter | control.StateSpace, what: str) -> control.StateSpace:
    """A noise model (a sensor's, a tilt's): a system as :func:`_system` makes it, of
    positive gain (an ASD has no sign) and a peak within NOISE_PEAK."""
    if isinstance(noise, Filter):
        if not noise.gain > 0:
            raise ModelError(f"{what} has gain {noise.gain:g}", key=what,
                             expected="a gain > 0: an ASD is positive (and a noise of zero is left out, not written)")
        peak = float(np.max(np.abs(noise.response(PROBE_HZ))))
    else:
        peak = None
    sys = _system(noise, what)
    peak = float(np.max(_asd(sys, PROBE_HZ))) if peak is None else peak
    if not NOISE_PEAK[0] <= peak <= NOISE_PEAK[1]:
        raise ModelError(f"{what} peaks at {peak:.3g} over {PROBE_HZ[0]:g}-{PROBE_HZ[-1]:g} Hz", key=what,
                         expected=f"an ASD whose peak is within {NOISE_PEAK[0]:g}-{NOISE_PEAK[1]:g} (SI units per "
                                  "rtHz: a seismometer's is near 1e-9 m/rtHz)")
    return sys


def _check_spread(noises: Sequence[control.StateSpace], names: Sequence[str]) -> None:
    """Refuse a sensor NOISE_SPREAD noisier than another at every frequency: the blend
    is the other alone, and numbers that far apart are below a solver's precision."""
    asd = np.array([_asd(n, PROBE_HZ) for n in noises])
    for i, name in enumerate(names):
        for j, other in enumerate(names):
            ratio = np.min(asd[i] / np.maximum(asd[j], 1e-300))
            if i != j and ratio > NOISE_SPREAD:
                raise ModelError(f"sensor {name} is at least {ratio:.3g} times as noisy as {other} at every "
                                 f"frequency ({PROBE_HZ[0]:g}-{PROBE_HZ[-1]:g} Hz)", key=f"sensors.{name}.noise",
                                 expected=f"noises within {NOISE_SPREAD:g} of each other somewhere (or {other} "
                                          f"alone, without {name}: a blend would not use it)")


def _static_blend(objective: str, names: tuple[str, ...], noises: list[control.StateSpace]) -> Blend:
    """The blend of sensors whose noises are all flat: constant filters, each sensor
    weighed by the inverse of its noise power, the least blended noise there is."""
    power = np.array([float(_asd(n, [1.0])[0]) ** 2 for n in noises])
    shares = (1 / power) / np.sum(1 / power)
    filters = tuple(control.ss([], [], [], [[h]]) for h in shares)
    achieved = _norm(filters, noises, objective)
    return Blend(objective, names, filters, tuple(noises), achieved, achieved, noise_limit(noises, objective), None,
                 ("the noises are all flat: the best blend is constant, each sensor weighed by the inverse of its "
                  "noise power",))


def _band_pass(band_hz: tuple[float, float]) -> control.StateSpace:
    lo, hi = (TWO_PI * f for f in band_hz)
    s = control.tf("s")
    return control.ss((s / lo) ** 2 / ((s / lo) ** 2 + np.sqrt(2) * s / lo + 1)
                      / ((s / hi) ** 2 + np.sqrt(2) * s / hi + 1))


def optimal_blend(noises: Mapping[str, Filter | control.StateSpace], *, objective: str = "hinf",
                  weights: Mapping[str, Filter | control.StateSpace] | None = None,
                  weight: Filter | control.StateSpace | None = None,
                  band_hz: Sequence[float] | None = None) -> Blend:
    """Complementary filters for the named sensors' ``noises`` (filters or one-output
    systems, at least two), optimal in ``objective`` (see the module), each noise
    multiplied by its weight in ``weights``, and the blended noise by ``weight`` (one
    for every sensor: the inverse of a requirement, say, which asks for the blend
    nearest what the sensors allow at every frequency at once); ``band_hz`` for 'h2'."""
    if not isinstance(objective, str) or objective not in OBJECTIVES:
        raise ModelError(f"objective {objective!r}", key="objective", expected=" or ".join(OBJECTIVES))
    if not isinstance(noises, Mapping):
        raise ModelError(f"noises are {type(noises).__name__}", key="sensors",
                         expected="a dict of sensor name -> noise ASD model (Filter or python-control system)")
    if len(noises) < 2:
        raise ModelError(f"{len(noises)} sensor(s): a blend needs two or more", key="sensors")
    if band_hz is not None:
        try:
            band_hz = tuple(float(b) for b in band_hz)
        except (TypeError, ValueError):
            raise ModelError(f"band {band_hz!r}", key="band", expected="[low, high] in Hz") from None
        if objective != "h2" or len(band_hz) != 2 or not 0 < band_hz[0] < band_hz[1] < np.inf:
            raise ModelError(f"band {band_hz}", key="band",
                             expected="[low, high] in Hz, 0 < low < high, with objective = 'h2'")
    names = tuple(noises)
    weighted = []
    for name in names:
        sys = _noise(noises[name], f"sensors.{name}.noise")
        if weights and name in weights:
            sys = _system(weights[name], f"sensors.{name}.weight") * sys
        weighted.append(sys)
    _check_spread(weighted, names)
    output = None if weight is None else _system(weight, "weight")
    if objective == "hinf" and output is None and not any(n.nstates for n in weighted):
        return _static_blend(objective, names, weighted)
    if band_hz is not None:
        output = _band_pass(band_hz) if output is None else _band_pass(band_hz) * output
    last = _passing_sensor(weighted)
    order = [i for i in range(len(names)) if i != last] + [last]
    if objective == "h2" and output is None and np.any(weighted[last].D):
        raise ModelError(f"an h2 blend over all frequencies needs the sensor least noisy at high frequency "
                         f"({names[last]}) to fall there (strictly proper): a flat noise's power is infinite",
                         key="band", expected="a band [low, high] (Hz), or a noise that falls at high frequency")
    # one scale for the noises and one for the weight (the blend is unchanged by them):
    # O(1) numbers for the solver
    probe = 1j * TWO_PI * np.logspace(-4, 4, 401)
    peak = lambda sys: float(np.max(np.abs(np.asarray(sys(probe))))) or 1.0
    scale = max(peak(n) for n in weighted)
    scaled = [_balanced(control.ss(n.A, n.B, n.C / scale, n.D / scale)) for n in (weighted[i] for i in order)]
    realized = None
    if output is not None:      # balanced too: unbalanced, a weighted H2 design had come out with no states
        out_scale = peak(output)
        realized = _balanced(control.ss(output.A, output.B, output.C / out_scale, output.D / out_scale))
        scale *= out_scale
    design = synthesize(_plant(scaled, realized), objective, relax=RELAX)
    k = design.controller
    filters = [control.ss(k.A, k.B[:, [j]], k.C, k.D[:, [j]]) for j in range(len(names) - 1)]
    filters.append(control.ss(k.A, -k.B.sum(axis=1, keepdims=True), k.C, 1 - k.D.sum(axis=1, keepdims=True)))
    filters = [filters[order.index(i)] for i in range(len(names))]
    judged = tuple(weighted if output is None else [output * n for n in weighted])
    notes = tuple(design.notes)
    if output is not None and not np.any(output.D):
        notes += (f"the synthesis weighs the control by {CONTROL_WEIGHT:g} besides the weighted blended noise "
                  "(a strictly proper weight or band feeds no control through); 'achieved' is the blend's own "
                  "norm without it",)
    achieved, bound = _norm(filters, judged, objective), design.gamma_bound * scale
    if objective == "h2" and not bound >= achieved * (1 - 1e-6):
        # the synthesis's H2 comes from its closed loop's Lyapunov equation, which near-DC
        # poles (a tilt's 1 / f^2 cut at 1 mHz) can leave far off: 0 for 2.77e-8
        notes += (f"the synthesis's H2 ({bound:.3g}) is below the blend's own ({achieved:.3g}): no certificate",)
        bound = np.inf
    return Blend(objective, names, tuple(filters), judged, achieved, bound, noise_limit(judged, objective),
                 band_hz, notes)


def _passing_sensor(noises: Sequence[control.StateSpace]) -> int:
    """The sensor whose filter is 1 - (the others): it must pass at high frequency,
    where the synthesis's controllers roll off, so the least noisy there (at 10 kHz).
    With a geophone given first, a weighted geophone / seismometer pair had come out 36
    times its limit."""
    return int(np.argmin([float(np.abs(np.asarray(n(1j * TWO_PI * 1e4))).max()) for n in noises]))


G = 9.81                # m/s^2, what a tilted horizontal inertial sensor reads as acceleration
TILT_CUT_HZ = 1e-3      # Hz: below this, the tilt's 1 / f^2 rise is cut off (a noise model must be stable)


def tilt_noise(tilt: Filter | control.StateSpace, what: str = "tilt") -> control.StateSpace:
    """The motion a horizontal inertial sensor reads from a tilt of ASD |T| (rad per
    sqrt(Hz)): g theta / w^2, as the stable filter g T / (s + w_c)^2 (w_c from
    TILT_CUT_HZ, far below any crossover, so a blend sees the 1 / f^2 rise)."""
    wc = TWO_PI * TILT_CUT_HZ
    return control.ss(control.tf([G], [1.0, 2 * wc, wc ** 2])) * _noise(tilt, what)


def with_tilt(noise: Filter | control.StateSpace, tilt: Filter | control.StateSpace,
              what: str = "sensor") -> control.StateSpace:
    """A horizontal inertial sensor's noise and the motion it reads from tilt, as one
    noise of two inputs (their powers add)."""
    own = _system(noise, f"{what}.noise")
    tilted = tilt_noise(tilt, f"{what}.tilt")
    both = control.append(own, tilted)
    return control.ss(both.A, both.B, np.ones((1, 2)) @ both.C, np.ones((1, 2)) @ both.D)


def sensor_correction(ground: Filter | control.StateSpace, seismometer: Filter | control.StateSpace, *,
                      tilt: Filter | control.StateSpace | None = None, objective: str = "h2",
                      band_hz: Sequence[float] | None = None) -> Blend:
    """The sensor-correction filter H of a ground seismometer fed forward into a
    position sensor that reads stage minus ground (the seed's "feed-forward from the
    low-frequency sensors"): the corrected sensor reads the stage minus
    (1 - H) ground + H (seismometer noise + tilt), a blend of two "sensors": the ground
    motion itself, through 1 - H, and the seismometer's noise and tilt (``tilt``, rad
    per sqrt(Hz), read as g theta / w^2), through H. ``ground`` is the ground motion's
    ASD (m per sqrt(Hz)), falling at high frequency. The blend's filters are named
    "ground" (1 - H) and "seismometer" (H, the filter to apply).

    H2 over all frequencies by default. In a band (``band_hz``) H is free outside it: on
    a microseism-like ground with tilt, H2 in 0.01-10 Hz left |H| at 0.93 at 1 mHz (where
    the tilt is largest) and 1.4 at 100 Hz, against 0.023 and 0.005 over all frequencies
    (tested). The H-infinity optimum fixes H only where the corrected noise peaks: it
    passes 19 times the seismometer at 1 Hz, so the corrected sensor reads 18 times the
    ground there (tested)."""
    noise = _system(seismometer, "sensors.seismometer.noise") if tilt is None else \
        with_tilt(seismometer, tilt, "sensors.seismometer")
    return optimal_blend({"ground": ground, "seismometer": noise}, objective=objective,
                         band_hz=band_hz if objective == "h2" else None)


def noise_limit(noises: Sequence[control.StateSpace], objective: str, freq_hz=None) -> float:
    """The least blended noise any filters summing to one give, frequency by frequency
    (causal or not): 1 / sum_i 1 / |W_i N_i|^2 in power; its peak for 'hinf', its H2
    norm sqrt(2 int_0^inf ... df) for 'h2' (on ``freq_hz``, default 1e-6 to 1e5 Hz)."""
    f = GRID_HZ if freq_hz is None else np.asarray(freq_hz, dtype=float)
    power = [_asd(n, f) ** 2 for n in noises]
    with np.errstate(divide="ignore"):
        least = 1 / np.sum([1 / p for p in power], axis=0)
    if objective == "hinf":
        return float(np.sqrt(np.max(least)))
    return _h2_on_grid(least, f)


GRID_HZ = np.logspace(-6, 5, 20001)     # where H2 norms of noise are integrated


def _h2_on_grid(power: np.ndarray, freq_hz: np.ndarray) -> float:
    """sqrt(2 int_0^inf power df) (a one-sided ASD's power) by the trapezoid rule."""
    return float(np.sqrt(2 * np.trapezoid(power, freq_hz)))


def _blended(filters: Sequence[control.StateSpace], noises: Sequence[control.StateSpace]) -> control.StateSpace:
    """sum_i H_i n_i as one system: the row [H_1 n_1, ..., H_N n_N] over every noise input."""
    row = control.append(*[h * n for h, n in zip(filters, noises)])
    return control.ss(row.A, row.B, np.ones((1, row.noutputs)) @ row.C, np.ones((1, row.noutputs)) @ row.D)


def _response(sys: control.StateSpace, freq_hz) -> np.ndarray:
    """[f, output, input] complex response at ``freq_hz`` (Hz)."""
    return frequency_response(sys.A, sys.B, sys.C, sys.D, np.atleast_1d(np.asarray(freq_hz, dtype=float)))


def _asd(noise: control.StateSpace, freq_hz) -> np.ndarray:
    """The ASD of a one-output noise system driven by unit white inputs: the root sum of
    squares over its inputs."""
    return np.sqrt(np.sum(np.abs(_response(noise, freq_hz)[:, 0, :]) ** 2, axis=1))


def _blended_power(filters: Sequence[control.StateSpace], noises: Sequence[control.StateSpace],
                   freq_hz) -> np.ndarray:
    """sum_i |H_i|^2 |n_i|^2 at ``freq_hz`` (Hz), each filter and noise evaluated on its
    own: the realization of the whole sum (38 states, with a weight of 9e12) had read
    7.19 at 44 Hz where its factors give 3.31."""
    return np.sum([np.abs(_response(h, freq_hz)[:, 0, 0]) ** 2 * _asd(n, freq_hz) ** 2
                   for h, n in zip(filters, noises)], axis=0)


def _norm(filters: Sequence[control.StateSpace], noises: Sequence[control.StateSpace], objective: str) -> float:
    """The objective of the blend, from its filters and the weighted noises alone, over
    frequency (GRID_HZ, with DC and 1e8 Hz): the peak of the blended ASD, refined between
    the grid's neighbours of the largest point, or its H2 norm integrated. (A Lyapunov
    equation of a blend of a blend, 40 states with nearly cancelling poles, had given 0;
    the Hamiltonian of a weighted one's sum, 3.375 for 3.310.)"""
    power = _blended_power(filters, noises, GRID_HZ)
    if objective == "h2":
        return _h2_on_grid(power, GRID_HZ)
    ends = _blended_power(filters, noises, [0.0, 1e8])
    i = int(np.argmax(power))
    lo, hi = np.log10(GRID_HZ[max(i - 1, 0)]), np.log10(GRID_HZ[min(i + 1, len(GRID_HZ) - 1)])
    inner = scipy.optimize.minimize_scalar(lambda x: -_blended_power(filters, noises, [10 ** x])[0],
                                           bounds=(lo, hi), method="bounded", options={"xatol": 1e-9})
    return float(np.sqrt(max(power[i], -inner.fun, *ends)))


def _balanced(sys: control.StateSpace) -> control.StateSpace:
    """The same system by a diagonal change of its states that balances A's rows and
    columns and makes B and C alike in size: a noise of 1e-10 / sqrt(Hz) realized with
    the 1e-10 in B and 3e10 in C had looked disconnected to the synthesis."""
    if not sys.nstates:
        return sys
    _, (t, _) = scipy.linalg.matrix_balance(sys.A, permute=False, separate=True)
    a, b, c = sys.A / t[:, None] * t[None, :], sys.B / t[:, None], sys.C * t[None, :]
    nb, nc = np.abs(b).max(), np.abs(c).max()
    k = np.sqrt(nc / nb) if nb > 0 and nc > 0 else 1.0
    return control.ss(a, b * k, c / k, sys.D)


def _plant(noises: list[control.StateSpace], output: control.StateSpace | None = None) -> GeneralizedPlant:
    """The generalized plant: disturbances the noise inputs of every sensor, one
    control u (added to the last sensor's noise), measurements n_i - n_N, performance
    the blended noise e = n_N + u, through the ``output`` filter (a weight, a band) if
    given; then, if that filter is strictly proper (a band-pass), also CONTROL_WEIGHT u,
    as u alone would reach the performance only through states, a singular problem."""
    blocks = lambda key, rows, cols: scipy.linalg.block_diag(
        *[np.reshape(getattr(n, key), (rows(n), cols(n))) for n in noises])
    states, inputs, one = (lambda n: n.nstates), (lambda n: n.ninputs), (lambda n: 1)
    a, b1 = blocks("A", states, states), blocks("B", states, inputs)
    c, d = blocks("C", one, states), blocks("D", one, inputs)          # row i: n_i's output
    last = len(noises) - 1
    measured = {"C2": c[:last] - c[[last]], "D21": d[:last] - d[[last]]}
    if output is None:
        return GeneralizedPlant.from_arrays(
            {"A": a, "B1": b1, "B2": np.zeros((a.shape[0], 1)), "C1": c[[last]], "D11": d[[last]],
             "D12": np.ones((1, 1)), **measured}, name="blend")
    no, n = output.nstates, a.shape[0]
    weighed = [] if np.any(output.D) else [CONTROL_WEIGHT]
    rows = np.zeros((len(weighed), n + no))
    # e = c_N x + d_N w + u drives the output filter: x_o' = A_o x_o + B_o e, z = C_o x_o + D_o e
    return GeneralizedPlant.from_arrays(
        {"A": np.block([[a, np.zeros((n, no))], [output.B @ c[[last]], output.A]]),
         "B1": np.vstack([b1, output.B @ d[[last]]]), "B2": np.vstack([np.zeros((n, 1)), output.B]),
         "C1": np.vstack([np.hstack([output.D @ c[[last]], output.C]), rows]),
         "D11": np.vstack([output.D @ d[[last]], np.zeros((len(weighed), b1.shape[1]))]),
         "D12": np.vstack([output.D, np.reshape(weighed, (-1, 1))]),
         "C2": np.hstack([measured["C2"], np.zeros((last, no))]), "D21": measured["D21"]}, name="blend")
