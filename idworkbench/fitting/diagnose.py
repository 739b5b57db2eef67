"""Which physical effect is the model missing? Candidates, ranking, refits, a verdict.

1. :func:`candidate_effects` generates, from the model itself, the effects a scientist
   would suspect: a centre-of-mass offset, mass and inertia errors and tilted principal
   axes of each stage; stiffness errors of each group of nominally identical springs
   and asymmetries within it, wire length and break-off height errors, extra loss;
   gain, orientation, position errors and unmodelled lags of each sensor and actuator;
   and unmodelled resonances (an extra mass on a spring) on each stage.
2. Each candidate is ranked by how much of the weighted residual its first-order
   sensitivity explains (one rebuild per parameter, in parallel).
3. The best are refitted by nonlinear least squares on the weighted residual, with
   parameter uncertainties from the Jacobian; a likelihood-ratio test with a
   look-elsewhere (Bonferroni) correction decides which effects are significant.
4. The verdict says it in words; when nothing explains the residual it says where the
   unexplained part is.

The weighted residual is that of :mod:`idworkbench.fitting.compare`: real and imaginary parts
of (H_model - H_data) / (|H_data| sigma), unit variance each for a right model.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np
import scipy.optimize
import scipy.stats

from .compare import compare_arrays, model_response, residuals
from ..model.elements import Blade, GeneralSpring, Stage, Wire
from ..physics.equilibrium import EquilibriumError
from ..errors import ModelError
from ..data.measurement import TransferData
from ..physics.assembly import freeze_design
from ..model.model import Model
from ..system.signals import build

CONSISTENT = 1.5          # chi2 per point at which a model counts as explaining the data
EXPLAINS = 0.95           # share of the excess chi2 a real effect removes (one of several)
ROBUST = 10.0             # residual (in sigma) beyond which a point stops steering the ranking
SIGNIFICANCE = 1e-3       # family-wise false-alarm probability for calling an effect real


@dataclass(frozen=True)
class Parameter:
    """One fitted number of an effect. Its value theta changes each target address by
    ``coefficient * theta`` (absolute) or by a factor ``1 + coefficient * theta``."""

    name: str
    targets: tuple[tuple[str, float], ...]
    relative: bool
    scale: float           # a typical size of theta: the sensitivity step and fit scale
    unit: str
    lower: float = -np.inf  # physical bounds on theta (a lag or a loss cannot be negative)

    def changes(self, model: Model, theta: float) -> dict[str, float]:
        out = {}
        for address, coefficient in self.targets:
            nominal = float(model.get(address))
            out[address] = nominal * (1 + coefficient * theta) if self.relative else nominal + coefficient * theta
        return out


@dataclass(frozen=True)
class Effect:
    """A physical effect: a name a scientist recognizes and its parameters."""

    name: str
    kind: str
    parameters: tuple[Parameter, ...]
    structure: "Resonator | Joint | None" = field(default=None, compare=False, repr=False)

    def apply(self, model: Model, theta: Sequence[float]) -> Model:
        """The model with this effect of size ``theta`` added."""
        if self.structure is not None:
            return self.structure(model, np.asarray(theta, dtype=float))
        deltas: dict[str, float] = {}     # parameters may share an address (two tilts)
        for p, t in zip(self.parameters, theta):
            for address, value in p.changes(model, float(t)).items():
                deltas[address] = deltas.get(address, 0.0) + value - float(model.get(address))
        return model.with_values({a: float(model.get(a)) + d for a, d in deltas.items()})


@dataclass(frozen=True)
class Candidate:
    """A ranked and (if refitted) fitted effect."""

    effect: Effect
    predicted_chi2: float            # chi2 per point after the first-order fit
    error_before: float
    chi2_before: float
    theta: np.ndarray | None = None  # fitted values
    sigma: np.ndarray | None = None  # their standard uncertainties
    error_after: float | None = None
    chi2_after: float | None = None
    p_value: float | None = None
    significant: bool = False
    channels: tuple[str, ...] = ()   # the channels the fit improves most

    def record(self) -> dict:
        params = []
        if self.theta is not None:
            for p, t, s in zip(self.effect.parameters, self.theta, self.sigma):
                params.append({"name": p.name, "value": float(t), "sigma": float(s), "unit": p.unit,
                               "relative": p.relative})
        return {"effect": self.effect.name, "kind": self.effect.kind, "parameters": params,
                "error_before": self.error_before, "error_after": self.error_after,
                "chi2_before": self.chi2_before, "chi2_after": self.chi2_after,
                "predicted_chi2": self.predicted_chi2, "p_value": self.p_value,
                "significant": self.significant, "channels": list(self.channels)}

    def describe(self) -> str:
        if self.theta is None:
            return f"{self.effect.name}: predicted chi2/pt {self.predicted_chi2:.3g} (not refitted)"
        sizes = ", ".join(f"{p.name} = {_fmt(t, p)} +- {_fmt(s, p)}"
                          for p, t, s in zip(self.effect.parameters, self.theta, self.sigma))
        return (f"{self.effect.name} ({sizes}): chi2/pt {self.chi2_before:.3g} -> {self.chi2_after:.3g}, "
                f"error {self.error_before:.3g} -> {self.error_after:.3g}"
                + (f"; explains {', '.join(self.channels[:3])}" if self.channels else ""))


def _fmt(value: float, p: Parameter) -> str:
    return f"{100 * value:.3g} %" if p.relative else f"{value:.3g} {p.unit}"


@dataclass(frozen=True)
class Diagnosis:
    chi2_before: float
    error_before: float
    candidates: list[Candidate]          # ranked: refitted ones first, by chi2 after
    verdict: str
    unexplained: list[str]               # where the residual remains, when nothing explains it

    @property
    def best(self) -> Candidate | None:
        """The effect to add: significant, and explaining the data, or most of it (a real
        effect among several removes nearly all of the misfit it causes)."""
        top = self.candidates[0] if self.candidates else None
        return top if top is not None and top.significant and _explains(top, self.chi2_before) else None

    def record(self) -> dict:
        return {"verdict": self.verdict, "chi2_before": self.chi2_before, "error_before": self.error_before,
                "candidates": [c.record() for c in self.candidates], "unexplained": self.unexplained}

    def __str__(self) -> str:
        lines = [self.verdict, "candidates (best first):"]
        for k, c in enumerate(self.candidates[:8], 1):
            lines.append(f"  {k}. {'*' if c.significant else ' '} {c.describe()}")
        lines.extend(f"  unexplained: {u}" for u in self.unexplained)
        return "\n".join(lines)


# --- the library of candidate effects ----------------------------------------------------
def candidate_effects(model: Model, data: TransferData | None = None,
                      resonance_grid: int = 12) -> list[Effect]:
    """Effects generated from the model's own stages, springs, sensors and actuators."""
    effects: list[Effect] = []
    free = [n for n, s in model.stages.items() if not s.fixed]
    for name in free:
        stage = f"stages.{name}"
        effects.append(Effect(f"centre-of-mass offset of {name}", "com_offset", tuple(
            Parameter(f"com.{a}", ((f"{stage}.com.{a}", 1.0),), False, 1e-3, "m") for a in "xyz")))
        effects.append(Effect(f"mass error of {name}", "mass", (
            Parameter("mass", ((f"{stage}.mass", 1.0),), True, 1e-3, ""),)))
        effects.append(Effect(f"inertia errors of {name}", "inertia", tuple(
            Parameter(f"I{a}", ((f"{stage}.inertia.{a}", 1.0),), True, 1e-3, "") for a in ("xx", "yy", "zz"))))
        effects.append(Effect(f"tilt of the principal axes of {name}", "axes_tilt", tuple(
            Parameter(a, ((f"{stage}.inertia_axes.{a}", 1.0),), False, 1e-2, "rad")
            for a in ("roll", "pitch", "yaw"))))
    for group in _identical_spring_groups(model):
        effects.extend(_spring_effects(model, group))
    for section, kind in (("sensors", "sensor"), ("actuators", "actuator")):
        for name, element in getattr(model, section).items():
            effects.extend(_transducer_effects(section, kind, name, element, model))
    if data is not None and resonance_grid:
        f = data.frequency_hz
        for name in free:
            for fr in np.geomspace(f.min() * 1.2, f.max() / 1.2, resonance_grid):
                effects.append(_resonance_effect(name, float(fr)))
    return effects


def _identical_spring_groups(model: Model) -> list[list[str]]:
    """Springs of one kind, between the same stages, with the same written stiffness."""
    groups: dict[tuple, list[str]] = {}
    for name, s in model.springs.items():
        if isinstance(s, Wire):
            key = ("wire", s.upper_stage or model.springs[s.upper_blade].stage, s.lower_stage,
                   str(s.stiffness), str(s.youngs_modulus), str(s.radius))
        elif isinstance(s, Blade):
            key = ("blade", s.stage, str(s.stiffness))
        else:
            key = ("general", s.upper_stage, s.lower_stage, str(s.stiffness))
        groups.setdefault(key, []).append(name)
    return list(groups.values())


def _stiffness_addresses(model: Model, name: str) -> list[str]:
    s = model.springs[name]
    if isinstance(s, Wire):
        return [f"springs.{name}.stiffness" if s.stiffness is not None else f"springs.{name}.youngs_modulus"]
    if isinstance(s, Blade):
        return [f"springs.{name}.stiffness"]
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    return [f"springs.{name}.stiffness.{a}.{b}" for i, a in enumerate(names) for j, b in enumerate(names)
            if model.get(f"springs.{name}.stiffness.{a}.{b}") != 0]


def _spring_effects(model: Model, group: list[str]) -> list[Effect]:
    label = group[0] if len(group) == 1 else f"{group[0]} ... ({len(group)} alike)"
    all_k = tuple((a, 1.0) for n in group for a in _stiffness_addresses(model, n))
    out = [Effect(f"stiffness error of {label}", "stiffness", (Parameter("stiffness", all_k, True, 1e-3, ""),)),
           Effect(f"extra loss in {label}", "damping", (
               Parameter("loss_angle", tuple((f"springs.{n}.loss_angle", 1.0) for n in group), False, 1e-3, "rad",
                         lower=0.0),))]
    if len(group) > 1:
        out.extend(Effect(f"asymmetry: {n} stiffer than its {len(group) - 1} siblings", "asymmetry", (
            Parameter("stiffness", tuple((a, 1.0) for a in _stiffness_addresses(model, n)), True, 1e-3, ""),))
            for n in group)
    first = model.springs[group[0]]
    if isinstance(first, Wire):
        if not isinstance(model.raw(f"springs.{group[0]}.length"), str):
            out.append(Effect(f"length error of {label}", "length", (
                Parameter("length", tuple((f"springs.{n}.length", 1.0) for n in group), False, 1e-4, "m"),)))
        out.append(Effect(f"break-off height error of {label}", "breakoff", (
            Parameter("lower dz", tuple((f"springs.{n}.lower_position.z", 1.0) for n in group), False, 1e-4, "m"),
            Parameter("upper dz", tuple((f"springs.{n}.upper_position.z", 1.0) for n in group), False, 1e-4, "m"))))
    return out


def _perpendicular(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = direction / np.linalg.norm(direction)
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _transducer_effects(section: str, kind: str, name: str, element, model: Model) -> list[Effect]:
    key = f"{section}.{name}"
    direction = np.asarray(model.get(f"{key}.direction"), dtype=float)
    norm = float(np.linalg.norm(direction))
    u, v = _perpendicular(direction)
    tilt = tuple(Parameter(f"tilt {k}", tuple((f"{key}.direction.{a}", norm * w[i]) for i, a in enumerate("xyz")
                                              if abs(w[i]) > 1e-12), False, 1e-2, "rad")
                 for k, w in (("1", u), ("2", v)))
    out = [Effect(f"{kind} gain error of {name}", f"{kind}_gain", (Parameter("gain", ((f"{key}.gain", 1.0),), True, 1e-3, ""),)),
           Effect(f"{kind} orientation error of {name}", f"{kind}_orientation", tilt),
           Effect(f"unmodelled pole (lag) in the {kind} chain of {name}", f"{kind}_lag",
                  (Parameter("time constant", ((f"{key}.time_constant", 1.0),), False, 1e-4, "s", lower=0.0),))]
    if section == "sensors":
        out.append(Effect(f"{kind} position error of {name}", f"{kind}_position", tuple(
            Parameter(f"d{a}", ((f"{key}.position.{a}", 1.0),), False, 1e-3, "m") for a in "xyz")))
    return out


@dataclass(frozen=True)
class Resonator:
    """An extra mass on isotropic translational (and rotational) springs tuned to
    ``frequency_hz``, attached at a stage's centre of mass: theta[0] is that mass
    relative to the stage's. A class, not a closure, so that it can be sent to
    another process."""

    stage: str
    frequency_hz: float

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        mr = max(abs(float(theta[0])), 1e-9) * float(m.get(f"stages.{self.stage}.mass"))
        inertia = mr * 1e-3
        w2 = (2 * np.pi * self.frequency_hz * (1 + float(theta[1]))) ** 2
        com = np.asarray(m.get(f"stages.{self.stage}.com"), dtype=float)
        origin = np.asarray(m.get(f"stages.{self.stage}.position"), dtype=float) + com
        name = f"resonator_{self.stage}_{int(round(self.frequency_hz * 1000))}"
        stiffness = tuple(tuple((mr * w2 if i < 3 else inertia * w2) if i == j else 0.0 for j in range(6))
                          for i in range(6))
        spring = GeneralSpring(upper_stage=self.stage, lower_stage=name,
                               upper_position=tuple(float(x) for x in com), stiffness=stiffness,
                               # it carries the extra mass's weight: an upward push on it
                               preload=(0.0, 0.0, mr * float(m.get("model.gravity")), 0.0, 0.0, 0.0))
        stages = {**m.stages, name: Stage(mass=mr, inertia=(inertia,) * 3,
                                           position=tuple(float(x) for x in origin))}
        return dataclasses.replace(m, stages=stages, springs={**m.springs, f"{name}_spring": spring})


@dataclass(frozen=True)
class Joint:
    """Several effects applied in turn, their parameters one after the other: a
    candidate refitted together with the effects an earlier step already added."""

    effects: tuple[Effect, ...]

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        splits = np.cumsum([len(e.parameters) for e in self.effects])[:-1]
        for effect, part in zip(self.effects, np.split(theta, splits)):
            m = effect.apply(m, part)
        return m


def joint(effects: Sequence[Effect]) -> Effect:
    if len(effects) == 1:
        return effects[0]
    return Effect(" + ".join(e.name for e in effects), "joint",
                  tuple(p for e in effects for p in e.parameters), Joint(tuple(effects)))


def _resonance_effect(stage: str, frequency_hz: float) -> Effect:
    return Effect(f"unmodelled resonance near {frequency_hz:.3g} Hz on {stage}", "resonance",
                  (Parameter("mass fraction", (), True, 1e-3, "", lower=0.0), Parameter("frequency", (), True, 1e-2, "")),
                  Resonator(stage, frequency_hz))


# --- evaluation ----------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """What every evaluation needs: picklable, so it can run in another process."""

    model: Model
    data: TransferData
    closed: bool = False

    def residual(self, effect: Effect | None = None, theta: Sequence[float] = ()) -> np.ndarray:
        model = self.model if effect is None else effect.apply(self.model, theta)
        return _weighted_residual(model, self.data, self.closed)


PENALTY = 1e4   # residual of a non-physical model (say, inertias no rigid body has)


def _weighted_residual(model: Model, data: TransferData, closed: bool) -> np.ndarray:
    """Real and imaginary parts of the normalized residual; a fit that wanders out of
    the physical models gets a large residual instead of an exception, so it turns back."""
    try:
        r = residuals(model_response(build(model), data, closed=closed), data)
    except (ModelError, EquilibriumError):
        return np.full(2 * data.response.size, PENALTY)
    return _stacked(r)


def _stacked(r: np.ndarray) -> np.ndarray:
    """A complex residual array as the real vector least squares works on."""
    return np.concatenate([r.real.ravel(), r.imag.ravel()])


def _sensitivity(task) -> np.ndarray:
    problem, effect, r0 = task
    columns = []
    for k, p in enumerate(effect.parameters):
        theta = np.zeros(len(effect.parameters))
        theta[k] = p.scale
        columns.append((problem.residual(effect, theta) - r0) / p.scale)
    return np.array(columns).T


def _map(function, tasks: list, executor: Executor | None, progress) -> list:
    if executor is None:
        out = []
        for k, t in enumerate(tasks):
            out.append(function(t))
            progress(k + 1, len(tasks))
        return out
    futures = [executor.submit(function, t) for t in tasks]
    out = []
    for k, fut in enumerate(futures):
        out.append(fut.result())
        progress(k + 1, len(tasks))
    return out


def diagnose(model: Model, data: TransferData, *, effects: Iterable[Effect] | None = None,
             refit: int = 3, closed: bool = False, executor: Executor | str | None = "local",
             progress: Callable[[int, int], None] | None = None) -> Diagnosis:
    """Rank the candidate effects by their first-order power to explain the residual,
    refit the best fully (and the next ``refit - 1`` too, unless the best already
    explains the data to the noise level), and decide which are significant.

    ``executor``: 'local' (a process pool on the local cores), None (serial), a Dask
    scheduler address 'tcp://host:port', or any concurrent.futures Executor."""
    progress = progress or (lambda done, total: None)
    # the model stands for built hardware: its wires are cut and blades preloaded for
    # the nominal design, so an added effect moves the stages instead of re-cutting them
    earlier = _earlier_effects(model, data)
    model = freeze_design(model)
    problem = Problem(model, data, closed)
    effects = list(effects) if effects is not None else candidate_effects(model, data)
    base = compare_arrays(model_response(build(model), data, closed=closed), data)
    r0 = _stacked(base.residual)
    chi2_0 = float(r0 @ r0) / len(r0)

    pool, close = _executor(executor)
    try:
        jacobians = _map(_sensitivity, [(problem, e, r0) for e in effects], pool, progress)
        ranked = _rank(effects, jacobians, r0)
        tasks = [(problem, effect, step, r0, predicted, base, len(effects), earlier)
                 for predicted, effect, step in ranked[:refit]]
        # The best first: if it explains the data to the noise, no challenger can do
        # significantly better, and refitting them (a wrong effect's fit wanders) is
        # skipped; otherwise the challengers are refitted side by side.
        refitted = _map(_refit_task, tasks[:1], None, lambda d, t: None)
        if refitted and refitted[0].chi2_after > CONSISTENT:
            refitted += _map(_refit_task, tasks[1:], pool, lambda d, t: None)
    finally:
        close()
    candidates = (_supported(sorted(refitted, key=lambda c: c.chi2_after))
                  + [Candidate(e, p, base.error, chi2_0) for p, e, _ in ranked[refit:]])
    verdict, unexplained = _verdict(chi2_0, candidates, base)
    return Diagnosis(chi2_0, base.error, candidates, verdict, unexplained)


def _rank(effects: list[Effect], jacobians: list[np.ndarray], r0: np.ndarray) -> list[tuple]:
    """(predicted chi2 per point, effect, first-order step), best first.

    Robust first order: a resonance shifted by many linewidths makes its points'
    residual wildly nonlinear in any parameter, so each residual is passed through
    c tanh(r / c) and its sensitivity weighted by sech^2(r / c); the ranking is then
    carried by the many points where the effect is still linear (mass and spring
    lines, cross-couplings), which tell mass, stiffness and inertia apart."""
    clipped = ROBUST * np.tanh(r0 / ROBUST)
    weight = 1 - np.tanh(r0 / ROBUST) ** 2          # sech^2, without overflow
    ranked = []
    for effect, jac in zip(effects, jacobians):
        wj = weight[:, None] * jac
        step, *_ = np.linalg.lstsq(wj, -clipped, rcond=1e-10)
        predicted = clipped + wj @ step
        ranked.append((float(predicted @ predicted) / len(r0), effect, step))
    return sorted(ranked, key=lambda x: x[0])


def _executor(executor) -> tuple[Executor | None, Callable[[], None]]:
    """The executor to use and how to release it (only what this call opened)."""
    if executor is None or isinstance(executor, Executor):
        return executor, lambda: None
    if executor == "local":
        import os
        workers = os.cpu_count() or 1
        if workers == 1:
            return None, lambda: None
        pool = ProcessPoolExecutor(workers)
        return pool, pool.shutdown
    if isinstance(executor, str) and executor.startswith("tcp://"):
        from distributed import Client      # dask.distributed: work that outgrows one machine
        client = Client(executor)
        return client.get_executor(), client.close
    raise ValueError(f"executor {executor!r}: expected 'local', None, 'tcp://host:port' or an Executor")


def _refit_task(task) -> Candidate:
    return _refit(*task)


def _earlier_effects(model: Model, data: TransferData) -> tuple[Effect, ...]:
    """The effects earlier fits added (from the model's history), to refit with each
    candidate: one fitted first must not keep what a later one explains."""
    names = list(dict.fromkeys(n for step in model.history for n in step.get("effects", [])))
    return tuple(e for e in find_effects(model, names, data) if e.kind != "resonance") if names else ()


def _refit(problem: Problem, effect: Effect, start: np.ndarray, r0: np.ndarray, predicted: float,
           base, tests: int, earlier: tuple[Effect, ...] = ()) -> Candidate:
    """Refit one candidate (with the earlier effects, jointly); report its own parameters."""
    together = joint(earlier + (effect,))
    n_earlier = len(together.parameters) - len(effect.parameters)
    start = np.concatenate([np.zeros(n_earlier), start])
    scales = np.array([p.scale for p in together.parameters])
    lower = np.array([p.lower for p in together.parameters])
    fit = _robust_fit(lambda t: problem.residual(together, t), start, scales, lower)
    n_real = len(r0)
    before, after = float(r0 @ r0), float(fit.fun @ fit.fun)
    dof = n_real - len(start)
    inflation = max(1.0, after / dof)           # misfit beyond the noise widens the errors
    sigma = (_uncertainties(fit.jac) * np.sqrt(inflation))[n_earlier:]
    theta = fit.x[n_earlier:]
    # likelihood ratio: the drop in chi2 is chi2(k) distributed if the effect is absent;
    # scaled by the remaining misfit, and corrected for looking at every candidate
    drop = (before - after) / inflation
    p_value = float(scipy.stats.chi2.sf(max(drop, 0.0), len(effect.parameters)))
    significant = p_value * tests < SIGNIFICANCE and drop > 0
    try:
        fitted_model = together.apply(problem.model, fit.x)
        after_cmp = compare_arrays(model_response(build(fitted_model), problem.data, closed=problem.closed),
                                   problem.data)
    except (ModelError, EquilibriumError):      # the fit ended outside the physical models
        return Candidate(effect, predicted, base.error, before / n_real, theta, sigma, np.inf, np.inf,
                         1.0, False)
    improvement = sorted(((c0.chi2_per_point - c1.chi2_per_point, f"{c1.output}<-{c1.input}")
                          for c0, c1 in zip(base.channels, after_cmp.channels)), reverse=True)
    channels = tuple(name for gain, name in improvement[:5] if gain > 0)
    return Candidate(effect, predicted, base.error, before / n_real, theta, sigma, after_cmp.error,
                     after / n_real, p_value, significant, channels)


def _robust_fit(residual, start: np.ndarray, scales: np.ndarray, lower: np.ndarray):
    """Bounded least squares that first ignores the points a far-off start cannot
    explain yet (soft-L1 loss at ROBUST sigma), then polishes with the plain chi2."""
    start = np.maximum(start, lower + 1e-3 * scales)           # strictly inside the bounds
    options = dict(x_scale=scales, diff_step=1e-3, method="trf", bounds=(lower, np.inf))
    # The rough stage only has to reach the right basin: a few steps. A right effect
    # then converges in a few more; a wrong one would wander (each step also costs a
    # finite-difference Jacobian), so both are capped.
    rough = scipy.optimize.least_squares(residual, start, loss="soft_l1", f_scale=ROBUST,
                                         max_nfev=5 * (len(start) + 1), **options)
    return scipy.optimize.least_squares(residual, rough.x, max_nfev=15 * (len(start) + 1), **options)


def _uncertainties(jac: np.ndarray) -> np.ndarray:
    """Standard uncertainties from the Jacobian by SVD: a parameter the data cannot see
    at all gets an infinite one, without spoiling the others."""
    u, sv, vt = np.linalg.svd(jac, full_matrices=False)
    seen = sv > 1e-10 * (sv[0] if len(sv) else 1.0)
    variance = np.sum((vt[seen].T / sv[seen]) ** 2, axis=1)
    blind = np.any(np.abs(vt[~seen]) > 1e-6, axis=0) if np.any(~seen) else np.zeros(jac.shape[1], bool)
    return np.where(blind, np.inf, np.sqrt(variance))


def _supported(candidates: list[Candidate]) -> list[Candidate]:
    """Only effects that fit nearly as well as the best are supported by the data: the
    others lowered a large misfit without explaining it."""
    if not candidates:
        return candidates
    best = candidates[0].chi2_after
    return [dataclasses.replace(c, significant=c.significant and c.chi2_after <= 2 * max(best, 1.0))
            for c in candidates]


def _explains(candidate: Candidate, chi2_0: float) -> bool:
    excess = chi2_0 - 1.0
    return candidate.chi2_after < CONSISTENT or (excess > 0 and (chi2_0 - candidate.chi2_after) >= EXPLAINS * excess)


def _verdict(chi2_0: float, candidates: list[Candidate], base) -> tuple[str, list[str]]:
    best = candidates[0] if candidates else None
    if chi2_0 < CONSISTENT and not (best and best.significant):
        return (f"the model is consistent with the data (chi2 per point {chi2_0:.3g}); "
                "no candidate effect is significant", [])
    if best and best.significant and best.chi2_after < CONSISTENT:
        alternatives = [c.effect.name for c in candidates[1:] if c.significant]
        return (f"missing effect: {best.describe()}"
                + (f"; as good: {', '.join(alternatives)}" if alternatives else ""), [])
    where = _unexplained(base)
    if best and best.significant and _explains(best, chi2_0):
        return (f"{best.effect.name} explains most of the residual (chi2 per point {chi2_0:.3g} -> "
                f"{best.chi2_after:.3g}); add it and diagnose again for the rest", where)
    closest = (f"; the closest, {best.effect.name}, only lowers chi2 per point to {best.chi2_after:.3g}"
               if best and np.isfinite(best.chi2_after) and best.theta is not None else "")
    return (f"no effect in the library explains the residual (chi2 per point {chi2_0:.3g}){closest}; "
            "the unexplained part is listed below", where)


def _unexplained(comparison) -> list[str]:
    """Where the residual is: the worst channels, the worst band, and the frequency at
    which those channels are most wrong relatively (chi2 would point at the sharpest
    measured resonance instead, where a small error has a large weight)."""
    worst = [c for c in comparison.worst_channels(4) if c.chi2_per_point > CONSISTENT]
    out = [f"channel {c.output} <- {c.input}: chi2/pt {c.chi2_per_point:.3g}" for c in worst]
    band = max(comparison.bands, key=lambda b: b.chi2_per_point, default=None)
    if band is not None and band.chi2_per_point > CONSISTENT:
        out.append(f"band {band.low_hz:.3g}-{band.high_hz:.3g} Hz: chi2/pt {band.chi2_per_point:.3g}")
    data = comparison.data
    if worst:
        idx = [(data.outputs.index(c.output), data.inputs.index(c.input)) for c in worst]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.stack([comparison.model_response[:, o, i] / data.response[:, o, i] for o, i in idx], 1)
            sigma = np.stack([data.uncertainty[:, o, i] for o, i in idx], 1)
        wrong = np.where((sigma < 0.3) & np.isfinite(ratio), np.abs(np.log(np.where(ratio == 0, 1, ratio))), 0)
        peak = int(np.argmax(np.max(wrong, axis=1)))
        out.append(f"the model is most wrong at {data.frequency_hz[peak]:.4g} Hz in those channels "
                   f"(|ln(H_model / H_data)| = {np.max(wrong[peak]):.2g})")
    out.extend(f"resonance {r}" for r in comparison.resonances if r.status == "missing in model")
    return out


# --- adding effects: the loop compare, diagnose, add, refit ----------------------------
def find_effects(model: Model, names: Sequence[str], data: TransferData | None = None) -> list[Effect]:
    """Library effects by name (exact, or a unique part of a name)."""
    library = candidate_effects(freeze_design(model), data)
    chosen = []
    for name in names:
        exact = [e for e in library if e.name == name]
        partial = exact or [e for e in library if name.lower() in e.name.lower()]
        if len(partial) != 1:
            options = "; ".join(e.name for e in partial[:8]) or "none"
            raise KeyError(f"effect {name!r} matches {len(partial)} candidates ({options}); "
                           "name one exactly (idwb diagnose lists them)")
        chosen.append(partial[0])
    return chosen


def fit_effects(model: Model, data: TransferData, effects: Sequence[Effect], *,
                closed: bool = False) -> tuple[Model, list[Candidate]]:
    """Add the effects to the (design-frozen) model and refit their parameters jointly
    with those of every effect an earlier step added (from the model's history), so
    that an effect fitted first cannot keep what a later one explains. Returns the new
    model, with the step appended to its history, and the fitted candidates."""
    earlier = [name for step in model.history for name in step.get("effects", [])]
    new_names = [e.name for e in effects]
    effects = [e for e in find_effects(model, [n for n in dict.fromkeys(earlier) if n not in new_names], data)
               if e.kind != "resonance"] + list(effects)
    base = freeze_design(model)
    splits = np.cumsum([len(e.parameters) for e in effects])[:-1]
    together = joint(effects)

    def apply_all(theta):
        return together.apply(base, theta)

    def residual(theta):
        return _weighted_residual(apply_all(theta), data, closed)

    before = compare_arrays(model_response(build(base), data, closed=closed), data)
    r0 = _stacked(before.residual)
    scales = np.array([p.scale for p in together.parameters])
    lower = np.array([p.lower for p in together.parameters])
    # a first-order step from the sensitivities, then nonlinear least squares
    jac = np.array([(residual(np.where(np.arange(len(scales)) == k, scales, 0.0)) - r0) / scales[k]
                    for k in range(len(scales))]).T
    weight = 1 - np.tanh(r0 / ROBUST) ** 2          # sech^2, without overflow
    start, *_ = np.linalg.lstsq(weight[:, None] * jac, -ROBUST * np.tanh(r0 / ROBUST), rcond=1e-10)
    fit = _robust_fit(residual, start, scales, lower)
    fitted = apply_all(fit.x)
    n_real = len(r0)
    sigma = _uncertainties(fit.jac) * np.sqrt(max(1.0, float(fit.fun @ fit.fun) / (n_real - len(scales))))
    after = compare_arrays(model_response(build(fitted), data, closed=closed), data)
    step = {"step": len(model.history) + 1 if model.history else 1, "effects": new_names,
            "chi2_before": before.chi2_per_point, "chi2_after": after.chi2_per_point,
            "error_before": before.error, "error_after": after.error}
    history = model.history or ({"step": 0, "effects": [], "chi2_after": before.chi2_per_point,
                                 "error_after": before.error},)
    step["step"] = len(history)
    fitted = dataclasses.replace(fitted, history=tuple(history) + (step,))
    out = []
    for effect, theta, s in zip(effects, np.split(fit.x, splits), np.split(sigma, splits)):
        out.append(Candidate(effect, after.chi2_per_point, before.error, before.chi2_per_point, theta, s,
                             after.error, after.chi2_per_point, None, True))
    return fitted, out
