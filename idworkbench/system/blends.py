"""Optimal complementary filters: the blend of N sensors of one degree of freedom that
the sensors' noise asks for, never worse than a filter drawn by hand.

Each sensor i reads the same motion plus its noise n_i, whose amplitude spectral density
is |N_i(j 2 pi f)| (a filter in the model files' convention, one-sided, in the sensor's
units per sqrt(Hz)). Filters H_1 .. H_N that sum to one pass the motion unchanged and
the noise as sum_i H_i n_i. They are designed as a convex problem on a basis of fixed
stable poles (:mod:`idworkbench.system.blend_design`), for any N. Objectives, each
sensor's noise times its weight W_i:

- 'hinf': the peak over frequency of the blended noise ASD, sqrt(sum_i |H_i W_i N_i|^2)
  (and among the designs within 0.1 % of the least peak, the least rms);
- 'mixed' (the default): the least rms of the blended noise over the band where the
  noises have their corners, with the peak at most ``peak_factor`` (1.05) times the
  least: the H-infinity optimum alone sits at its peak level at every frequency (on a
  position sensor and a geophone its rms had been 8 x kontrol's);
- 'h2': its H2 norm, sqrt(2 int_0^inf sum_i |H_i W_i N_i B|^2 df): the blended noise's
  rms times sqrt(2), for one-sided ASDs; B a band-pass of the band asked for (second
  order at each edge), or 1 over all frequencies (finite where sensor N's noise falls);
  the blended noise held at or below the noisiest sensor's at every frequency (free
  outside a band, the filters had reached |H| of 6-11 there).

A weight W on the blended noise itself (every sensor's) multiplies each W_i N_i.

Every design is checked against baselines computed with it: the pointwise limit no
blend beats, each sensor alone, the classical complementary pairs
(:func:`idworkbench.model.filters.complementary_pair`, orders 1-4, the crossover
chosen) for two sensors, and for three each pair blended first and then blended with
the third. The best of them on the stated objective is what is returned, and the
result says which it is. What a blend achieves is computed over frequency, filter by
filter and noise by noise (:func:`_norm`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.special

from synthesis.export import SAMPLE_RATE, export_controller
from synthesis.plant import GeneralizedPlant
from synthesis.reduce import balanced_truncation
from synthesis.verify import Controller

from ..errors import ModelError
from ..model.filters import TWO_PI, Filter, StateSpaceFilter, complementary_pair
from .blend_design import PEAK_FACTOR, TIE, Basis, corners_hz, grid_weights, solve
from .freqresp import frequency_response

OBJECTIVES = ("mixed", "hinf", "h2")
FAR_FROM_LIMIT = 1.5   # a blend this many times the pointwise limit says so (a causal blend need not reach it)

@dataclass(frozen=True)
class Blend:
    """Complementary filters of named sensors, with what they achieve."""

    objective: str
    sensors: tuple[str, ...]
    filters: tuple[control.StateSpace, ...]     # H_i, in the order of ``sensors``
    noises: tuple[control.StateSpace, ...]      # W W_i N_i (B too for h2): what the objective weighs
    achieved: float                             # the objective, from the filters and noises computed anew
    limit: float                                # what no blend beats, causal or not (see :func:`noise_limit`)
    peak: float                                 # the blended noise ASD's peak (units / rtHz)
    rms: float                                  # its rms over ``rms_band_hz`` (units)
    rms_band_hz: tuple[float, float]
    method: str                                 # which design this is: the convex design, or a baseline
    baselines: dict[str, float] = field(default_factory=dict)    # each baseline's objective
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

    @property
    def best_baseline(self) -> tuple[str, float]:
        """The baseline best on the objective other than this design itself."""
        others = {k: v for k, v in self.baselines.items() if k != self.method}
        name = min(others, key=others.get) if others else ""
        return name, others.get(name, np.inf)

    def to_dict(self) -> dict:
        finite = lambda x: float(x) if np.isfinite(x) else None
        out = {"objective": self.objective, "achieved": self.achieved, "limit": self.limit, "peak": self.peak,
               "rms": self.rms, "rms_band_hz": list(self.rms_band_hz), "method": self.method,
               "baselines": {k: finite(v) for k, v in self.baselines.items()}, "order": self.order,
               "band_hz": list(self.band_hz) if self.band_hz else None,
               "complementarity_error": self.complementarity_error(), "notes": list(self.notes), "filters": {}}
        for name, h in zip(self.sensors, self.filters):
            num, den = (np.atleast_1d(np.squeeze(x)) for x in control.tfdata(control.tf(h)))
            out["filters"][name] = {"num": [float(x) for x in num], "den": [float(x) for x in den],
                                    **model_file_form(num, den)}
        return out

    def __str__(self) -> str:
        what = {"hinf": "peak blended noise", "h2": "H2 norm of the blended noise",
                "mixed": f"rms blended noise over {self.rms_band_hz[0]:.3g}-{self.rms_band_hz[1]:.3g} Hz"}
        name, best = self.best_baseline
        lines = [f"{self.objective} blend of {', '.join(self.sensors)}: {what[self.objective]} {self.achieved:.4g} "
                 f"(no blend beats {self.limit:.4g}), peak {self.peak:.4g}, rms {self.rms:.4g}; {self.method}, "
                 f"filters of order {self.order}, complementary to {self.complementarity_error():.1e}",
                 f"  best other baseline: {name} {best:.4g}" if name else "  no other baseline"]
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


def _band_pass(band_hz: tuple[float, float]) -> control.StateSpace:
    lo, hi = (TWO_PI * f for f in band_hz)
    s = control.tf("s")
    return control.ss((s / lo) ** 2 / ((s / lo) ** 2 + np.sqrt(2) * s / lo + 1)
                      / ((s / hi) ** 2 + np.sqrt(2) * s / hi + 1))


def optimal_blend(noises: Mapping[str, Filter | control.StateSpace], *, objective: str = "mixed",
                  weights: Mapping[str, Filter | control.StateSpace] | None = None,
                  weight: Filter | control.StateSpace | None = None,
                  band_hz: Sequence[float] | None = None, peak_factor: float = PEAK_FACTOR) -> Blend:
    """Complementary filters for the named sensors' ``noises`` (filters or one-output
    systems, at least two), optimal in ``objective`` (see the module), each noise
    multiplied by its weight in ``weights``, and the blended noise by ``weight`` (one
    for every sensor: the inverse of a requirement, say, which asks for the blend
    nearest what the sensors allow at every frequency at once); ``band_hz`` for 'h2';
    ``peak_factor`` for 'mixed'. Never worse on the objective than the baselines of the
    module, which the result lists."""
    if not isinstance(objective, str) or objective not in OBJECTIVES:
        raise ModelError(f"objective {objective!r}", key="objective", expected=" or ".join(OBJECTIVES))
    if not isinstance(noises, Mapping):
        raise ModelError(f"noises are {type(noises).__name__}", key="sensors",
                         expected="a dict of sensor name -> noise ASD model (Filter or python-control system)")
    if len(noises) < 2:
        raise ModelError(f"{len(noises)} sensor(s): a blend needs two or more", key="sensors")
    if isinstance(peak_factor, bool) or not isinstance(peak_factor, (int, float)) or not 1 <= peak_factor < np.inf:
        raise ModelError(f"peak_factor {peak_factor!r}", key="peak_factor",
                         expected="a number >= 1: the peak allowed, times the least")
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
    plain = weighted if weight is None else [_system(weight, "weight") * n for n in weighted]
    corners = corners_hz(plain)
    at_infinity = [float(np.abs(np.asarray(n.D)).sum()) for n in plain]
    if objective == "h2" and band_hz is None and min(at_infinity) > 0 and corners:
        quiet = names[int(np.argmin(at_infinity))]
        raise ModelError(f"an h2 blend over all frequencies needs the sensor least noisy at high frequency "
                         f"({quiet}) to fall there (strictly proper): a flat noise's power is infinite",
                         key="band", expected="a band [low, high] (Hz), or a noise that falls at high frequency")
    if not corners:             # every noise flat: constant filters are the best at every frequency at once
        return _static_blend(objective, names, plain, band_hz)
    return _Candidates(names, plain, objective, band_hz, peak_factor, Basis.over((min(corners), max(corners)))).best()


def _static_blend(objective: str, names: tuple[str, ...], noises: list[control.StateSpace],
                  band_hz: tuple[float, float] | None) -> Blend:
    """The blend of sensors whose noises are all flat: constant filters, each sensor
    weighed by the inverse of its noise power, the least blended noise there is."""
    power = np.array([float(_asd(n, [1.0])[0]) ** 2 for n in noises])
    shares = (1 / power) / np.sum(1 / power)
    filters = tuple(control.ss([], [], [], [[h]]) for h in shares)
    judged = noises if band_hz is None else [_band_pass(band_hz) * n for n in noises]
    achieved = _norm(filters, judged, "hinf" if objective == "mixed" else objective)
    band = band_hz or (0.0, 1.0)
    return Blend(objective, names, filters, tuple(judged), achieved, achieved, _norm(filters, noises, "hinf"),
                 _rms(filters, noises, band), band, "constant filters", {"constant filters": achieved}, band_hz,
                 ("the noises are all flat: the best blend is constant, each sensor weighed by the inverse of its "
                  "noise power (the rms, of flat noises, over 0-1 Hz)",))


@dataclass(frozen=True)
class _Candidate:
    """A blend under consideration: its filters' responses at any frequencies
    ([f, sensor], Hz) and, built only for the one returned, its filters as systems."""

    response: Callable[[np.ndarray], np.ndarray]
    filters: Callable[[], tuple[control.StateSpace, ...]]


class _Candidates:
    """The convex design and the baselines for one blend, each judged over frequency
    in the objective (the noises' ASDs computed once); :meth:`best` the blend of the best."""

    def __init__(self, names, noises, objective, band_hz, peak_factor, basis: Basis):
        self.names, self.noises, self.objective, self.band_hz = names, noises, objective, band_hz
        # at least a little above the least peak: held at it exactly, the rms has no room (infeasible)
        self.basis, self.peak_factor = basis, max(peak_factor, 1 + 2 * TIE)
        self.rms_band = band_hz or basis.band_hz
        self.judged = noises if band_hz is None else [_band_pass(band_hz) * n for n in noises]
        self.magnitude = np.array([_magnitude(n, basis.freq_hz) for n in noises])
        self.h2_weights = self._weights(basis.freq_hz)
        self.rms_hz = _rms_grid(self.rms_band)
        self.power = {"grid": _powers(noises, GRID_HZ), "judged": _powers(self.judged, GRID_HZ),
                      "rms": _powers(noises, self.rms_hz), "check": _powers(noises, CHECK_HZ)}
        self.allowed_peak = np.inf          # 'mixed': set by the convex design's least peak

    def best(self) -> Blend:
        convex, least = self._convex(lambda f: np.array([_magnitude(n, f) for n in self.noises]),
                                     self.power["grid"])
        if self.objective == "mixed":
            self.allowed_peak = least * self.peak_factor
        convex_name = f"convex design on {len(self.basis.poles_hz)} poles"
        found = {convex_name: convex, **self._alone()}
        if len(self.names) == 2:
            found.update(self._classical())
        if len(self.names) == 3:
            found.update(self._nested())
        judged = {what: self._judge(c) for what, c in found.items()}
        scores = {what: j[0] for what, j in judged.items()}
        method = min(scores, key=scores.get)
        if scores[method] * (1 + TIE) >= scores[convex_name]:      # within the tie the convex design stays
            method = convex_name
        if method == convex_name:
            found[method], reduced = self._reduced(found[method], scores[method])
            if reduced is not None:
                judged[method] = reduced
                scores[method] = reduced[0]
        notes = ()
        if method != convex_name:
            notes += (f"the convex design ({scores[convex_name]:.4g}) lost to this baseline on the objective",)
        limit = self._limit()
        if scores[method] > FAR_FROM_LIMIT * limit:
            notes += (f"{scores[method] / limit:.3g} x the pointwise limit, which a causal blend need not reach",)
        if self.objective == "mixed":
            notes += (f"the peak held within {self.peak_factor:g} x the least found ({least:.4g}); the rms minimized "
                      f"over {self.rms_band[0]:.3g}-{self.rms_band[1]:.3g} Hz",)
        score, peak, rms = judged[method]
        return Blend(self.objective, self.names, found[method].filters(), tuple(self.judged), score, limit, peak, rms,
                     self.rms_band, method, scores, self.band_hz, notes)

    def _weights(self, freq_hz: np.ndarray) -> np.ndarray:
        """The H2 weights on a design grid: the band's for 'h2', else the rms band's."""
        if self.objective == "h2":
            band = None if self.band_hz is None else _magnitude(_band_pass(self.band_hz), freq_hz) ** 2
        else:
            band = ((freq_hz >= self.rms_band[0]) & (freq_hz <= self.rms_band[1])).astype(float)
        return grid_weights(freq_hz, band)

    def _convex(self, magnitude: Callable[[np.ndarray], np.ndarray],
                fine_power: np.ndarray) -> tuple[_Candidate, float]:
        """The convex design for the weighted noises ``magnitude(f)`` [sensor, f] on a
        design grid, whose power on GRID_HZ is ``fine_power`` [f, sensor]: where its
        blended noise passes the bound it was held to between the grid's points, those
        frequencies are added to the grid and it is designed again (REFINE times at most)."""
        basis = self.basis
        for _ in range(REFINE + 1):
            m = magnitude(basis.freq_hz)
            cap = np.max(m, axis=0) * (1 - CAP_MARGIN) if self.objective == "h2" else None
            x, least = solve(basis, m, objective=self.objective, h2_weights=self._weights(basis.freq_hz),
                                peak_factor=self.peak_factor * (1 - CAP_MARGIN), cap=cap)
            blended = np.sum(np.abs(basis.response(GRID_HZ) @ x.T) ** 2 * fine_power, axis=1)
            # the bound judged: the noisiest sensor, the peak allowed, or (for 'hinf', whose
            # value is its peak) a peak past the tie by as much again
            bound = (np.max(fine_power, axis=1) if self.objective == "h2" else
                     np.full(GRID_HZ.size, (least * (self.peak_factor if self.objective == "mixed" else 1 + 2 * TIE)) ** 2))
            over = blended > bound * (1 + 1e-6)
            if not over.any():
                break
            worst = np.argsort(np.where(over, blended / bound, 0.0))[::-1][:REFINE_POINTS]
            basis = basis.refined(GRID_HZ[worst[over[worst]]])
        return _Candidate(lambda f: self.basis.response(f) @ x.T, lambda: self.basis.filters(x)), least

    def _reduced(self, convex: _Candidate, score: float) -> tuple[_Candidate, tuple | None]:
        """The convex design by balanced truncation of its filter bank (one system,
        the sensors its inputs, sharing every state) to the least order whose objective
        is within REDUCED_WITHIN of the full one's (found by bisection): a basis of 20
        poles spread over five decades is no filter to write into Foton. The bank's
        input matrix sums to zero across the sensors, and truncation keeps that, so the
        reduced filters still sum to one."""
        full = convex.filters()
        n = full[0].nstates
        bank = GeneralizedPlant.from_arrays({
            "A": full[0].A, "B1": np.hstack([h.B for h in full]), "B2": np.zeros((n, 0)), "C1": full[0].C,
            "C2": np.zeros((0, n)), "D11": np.hstack([h.D for h in full])}, name="blend")

        def truncated(order: int) -> tuple[_Candidate, tuple]:
            r = balanced_truncation(bank, order).plant
            filters = tuple(control.ss(r.A, r.B1[:, [i]], r.C1, r.D11[:, [i]]) for i in range(len(full)))
            candidate = _Candidate(lambda f: _bank_response(r.A, r.B1, r.C1, r.D11, f), lambda: filters)
            return candidate, self._judge(candidate)

        best, lo, hi = (convex, None), 0, n
        while hi - lo > 1:                      # the objective at order lo is too far off, at hi it is not
            middle = (lo + hi) // 2
            candidate, judged = truncated(middle)
            if judged[0] <= score * (1 + REDUCED_WITHIN):
                best, hi = (candidate, judged), middle
            else:
                lo = middle
        return best

    def _alone(self) -> dict[str, _Candidate]:
        out = {}
        for i, name in enumerate(self.names):
            one = np.eye(len(self.names))[i]
            out[f"{name} alone"] = _Candidate(lambda f, one=one: np.tile(one, (np.size(f), 1)),
                                              lambda one=one: tuple(control.ss([], [], [], [[x]]) for x in one))
        return out

    def _classical(self) -> dict[str, _Candidate]:
        """The best classical pair of each order 1-4, the low-pass on either sensor,
        its crossover the best of ten a decade over the basis's band on the design grid."""
        out = {}
        f = self.basis.freq_hz[1:-1]
        m2, w = self.magnitude[:, 1:-1] ** 2, self.h2_weights[1:-1]
        lo, hi = np.log10(self.basis.band_hz)
        crossovers = np.logspace(lo, hi, int(10 * (hi - lo)) + 1)
        for order in range(1, 5):
            low, high = (np.abs(r) ** 2 for r in _pair_response(crossovers[:, None], order, f[None, :]))
            scores = np.array([[self._grid_score(l0 * m2[0] + h0 * m2[1], w) for l0, h0 in ((l, h), (h, l))]
                               for l, h in zip(low, high)])
            if not np.isfinite(scores).any():
                continue
            at, swap = np.unravel_index(np.argmin(scores), scores.shape)
            crossover = float(crossovers[at])
            flip = (lambda pair: pair[::-1]) if swap else (lambda pair: pair)
            out[f"classical pair of order {order} at {crossover:.3g} Hz"] = _Candidate(
                lambda f, c=crossover, k=order, flip=flip: np.array(flip(_pair_response(c, k, f))).T,
                lambda c=crossover, k=order, flip=flip: tuple(flip(complementary_pair(c, k))))
        return out

    def _grid_score(self, power: np.ndarray, w: np.ndarray) -> float:
        peak = float(np.sqrt(np.max(power)))
        if self.objective == "hinf":
            return peak
        if self.objective == "mixed":
            return float(np.sum(w * power)) if peak <= self.allowed_peak else np.inf
        return float(np.sum(w * power)) if np.all(power <= np.max(self.magnitude[:, 1:-1], axis=0) ** 2) else np.inf

    def _nested(self) -> dict[str, _Candidate]:
        """Each pair blended first (the convex design), then that blend with the third."""
        out = {}
        for third in range(3):
            pair = [i for i in range(3) if i != third]
            first, _ = self._convex(lambda f, pair=pair: np.array([_magnitude(self.noises[i], f) for i in pair]),
                                    self.power["grid"][:, pair])

            def both(f, first=first, pair=pair, third=third):
                m = np.array([_magnitude(self.noises[i], f) for i in (*pair, third)])
                blended = np.sqrt(np.sum(np.abs(_on_design_grid(first, f)) ** 2 * m[:2].T ** 2, axis=1))
                return np.vstack([blended, m[2]])

            h = np.abs(first.response(GRID_HZ)) ** 2
            fine = np.column_stack([np.sum(h * self.power["grid"][:, pair], axis=1), self.power["grid"][:, third]])
            second, _ = self._convex(both, fine)
            def response(f, first=first, second=second, pair=pair, third=third):
                one, two = first.response(f), second.response(f)
                out = np.empty((np.size(f), 3), dtype=complex)
                out[:, pair] = one * two[:, [0]]
                out[:, third] = two[:, 1]
                return out

            def filters(first=first, second=second, pair=pair, third=third):
                one, two = first.filters(), second.filters()
                out = [None] * 3
                for h, i in zip(one, pair):
                    out[i] = two[0] * h
                out[third] = two[1]
                return tuple(out)

            out[f"{self.names[pair[0]]} and {self.names[pair[1]]} blended first"] = _Candidate(response, filters)
        return out

    def _judge(self, candidate: _Candidate) -> tuple[float, float, float]:
        """The objective, the peak and the rms over frequency; the objective inf outside
        its constraint (a peak above the one allowed, a blended noise above the noisiest)."""
        h = np.abs(candidate.response(GRID_HZ)) ** 2
        blended = np.sum(h * self.power["grid"], axis=1)
        i = int(np.argmax(blended))
        near = np.logspace(np.log10(GRID_HZ[max(i - 1, 0)]), np.log10(GRID_HZ[min(i + 1, GRID_HZ.size - 1)]), 201)
        ends = np.array([0.0, *near, 1e12])            # DC, about the grid's largest point, and far above it
        peak = float(np.sqrt(max(np.max(np.sum(np.abs(candidate.response(ends)) ** 2 * _powers(self.noises, ends),
                                                axis=1)), np.max(blended))))
        rms = float(np.sqrt(np.trapezoid(np.sum(np.abs(candidate.response(self.rms_hz)) ** 2 * self.power["rms"],
                                                axis=1), self.rms_hz)))
        if self.objective == "hinf":
            return peak, peak, rms
        if self.objective == "mixed":
            return (rms if peak <= self.allowed_peak * (1 + 1e-9) else np.inf), peak, rms
        check = np.sum(np.abs(candidate.response(CHECK_HZ)) ** 2 * self.power["check"], axis=1)
        inside = np.all(check <= np.max(self.power["check"], axis=1) * (1 + 1e-9))
        h2 = _h2_on_grid(np.sum(h * self.power["judged"], axis=1), GRID_HZ)
        return (h2 if inside else np.inf), peak, rms

    def _limit(self) -> float:
        if self.objective == "mixed":
            return _rms_limit(self.noises, self.rms_band)
        return noise_limit(self.judged, self.objective)


CAP_MARGIN = 1e-3     # the convex design's caps held this much inside the ones judged
REDUCED_WITHIN = 2e-3  # a convex design is reduced to the least order whose objective is within this share
REFINE = 3            # times a convex design's grid is refined where its bound was passed between points
REFINE_POINTS = 20    # frequencies added each time (the worst)
CHECK_HZ = np.logspace(-4, 4, 1601)      # where an h2 blend is checked never to pass the noisiest sensor


def _magnitude(sys: control.StateSpace, freq_hz: np.ndarray) -> np.ndarray:
    """The ASD on a design grid that starts at 0 and ends at infinity (there: |D|)."""
    out = np.empty(freq_hz.size)
    out[:-1] = _asd(sys, freq_hz[:-1])
    out[-1] = float(np.sqrt(np.sum(np.asarray(sys.D) ** 2)))
    return out


def _powers(noises: Sequence[control.StateSpace], freq_hz: np.ndarray) -> np.ndarray:
    """[f, sensor] each noise's power (ASD squared)."""
    return np.array([_asd(n, freq_hz) ** 2 for n in noises]).T


def _on_design_grid(candidate: _Candidate, freq_hz: np.ndarray) -> np.ndarray:
    """[f, sensor] responses on a design grid (0 ... infinity: there the response at 1e12 Hz)."""
    return candidate.response(np.r_[freq_hz[:-1], 1e12])


def _bank_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, freq_hz) -> np.ndarray:
    """[f, sensor] the responses of filters sharing A and C (one output, the sensors
    its inputs), in A's eigenvectors: d + (c V) (s - lambda)^-1 (V^-1 b), where V is
    well conditioned (else frequency by frequency, as any system)."""
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    poles, v = np.linalg.eig(a)
    if np.linalg.cond(v) > MODAL_CONDITION:
        return np.column_stack([_response(control.ss(a, b[:, [i]], c, d[:, [i]]), f)[:, 0, 0]
                                for i in range(b.shape[1])])
    left, right = c @ v, np.linalg.solve(v, b)
    return (left / (1j * TWO_PI * f[:, None] - poles[None, :])) @ right + d[0]


MODAL_CONDITION = 1e6   # eigenvector condition above which a filter bank is not evaluated in its modes


def _pair_response(crossover_hz, order: int, freq_hz) -> tuple[np.ndarray, np.ndarray]:
    """The low- and high-pass of :func:`idworkbench.model.filters.complementary_pair` at
    ``freq_hz`` (broadcast with ``crossover_hz``): with x = s / w, L = the lowest
    ``order`` terms of (1 + x)^(2 order - 1) over it, H = 1 - L."""
    x = 1j * np.asarray(freq_hz, dtype=float) / np.asarray(crossover_hz, dtype=float)
    n = 2 * order - 1
    terms = [scipy.special.comb(n, j) * x ** j for j in range(n + 1)]
    full = sum(terms)
    low = sum(terms[:order]) / full
    return low, 1 - low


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


def _rms_grid(band_hz: tuple[float, float]) -> np.ndarray:
    return np.logspace(np.log10(band_hz[0]), np.log10(band_hz[1]), 4001) if band_hz[0] > 0 \
        else np.linspace(0.0, band_hz[1], 4001)


def _rms(filters: Sequence[control.StateSpace], noises: Sequence[control.StateSpace],
         band_hz: tuple[float, float]) -> float:
    """The blended noise's rms over ``band_hz`` (Hz): sqrt(int ASD^2 df), one-sided."""
    f = _rms_grid(band_hz)
    return float(np.sqrt(np.trapezoid(_blended_power(filters, noises, f), f)))


def _rms_limit(noises: Sequence[control.StateSpace], band_hz: tuple[float, float]) -> float:
    """The least rms over ``band_hz`` any filters summing to one give (pointwise)."""
    f = _rms_grid(band_hz)
    with np.errstate(divide="ignore"):
        least = 1 / np.sum([1 / _asd(n, f) ** 2 for n in noises], axis=0)
    return float(np.sqrt(np.trapezoid(least, f)))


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
