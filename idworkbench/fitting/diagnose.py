"""Which physical effect is the model missing? Ranking, refits, a verdict, and the
step that adds effects to the model.

1. The candidates are the effect library's (:mod:`idworkbench.fitting.effects`).
2. Each is ranked by how much of the weighted residual its first-order sensitivity
   explains (one rebuild per parameter, in parallel).
3. The best are refitted by nonlinear least squares on the weighted residual, with
   parameter uncertainties from the Jacobian; a likelihood-ratio test with a
   look-elsewhere (Bonferroni) correction decides which effects are significant.
   When the best refit leaves misfit beyond the noise, they are refitted again from
   where the identified modes put them (:mod:`idworkbench.fitting.modal_start`),
   beside the effects that move the model's modes onto the measured ones best; a refit
   stuck in a false minimum starts again from each of the screening's estimates
   (:func:`_restarted`).
4. The verdict says it in words; when nothing explains the residual it says where the
   unexplained part is.
5. :func:`fit_effects` adds effects to the model and refits them jointly with every
   effect an earlier step added; :func:`fit` chooses them (by name, or the
   diagnosis's best) first.

The weighted residual is that of :mod:`idworkbench.fitting.compare`: real and imaginary parts
of (H_model - H_data) / (|H_data| sigma), unit variance each for a right model.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.stats

from ..data.measurement import TransferData
from ..errors import DataError, ModelError, WorkbenchError, require
from ..model.model import Model
from ..physics.assembly import freeze_design
from ..physics.equilibrium import EquilibriumError
from ..system.freqresp import blas_controller
from ..system.signals import build
from .compare import CONSISTENT, Comparison, compare_arrays, data_resonances, json_value, model_response, residuals
from .effects import (
    PLAUSIBLE,
    Effect,
    Parameter,
    candidate_effects,
    earlier_effects,
    effect_targets,
    find_effects,
    joint,
    nuisances,
)
from .modal_start import RESONANCE_DAMPING, ModalTargets, modal_fit, modal_targets

EXPLAINS = 0.95           # share of the excess chi2 a real effect removes (one of several)
ROBUST = 10.0             # residual (in sigma) beyond which a point stops steering the ranking
SIGNIFICANCE = 1e-3       # family-wise false-alarm probability for calling an effect real
REACH = 30.0              # refit every candidate whose first-order excess chi2 is within this factor of the best's
EQUIVALENT = 1.1          # when the best explains the data, challengers whose first-order score is within
                          # this factor of its are refitted too
SCHEDULER_TIMEOUT = 10.0  # seconds to reach a Dask scheduler (its default is 30)
MODAL_REFITS = 3          # effects refitted for moving the model's modes best, beside the first-order ranking
HELD = 0.5                # a parameter whose posterior width is above this share of its prior: not identifiable
RESTART = 2.0             # a refit ending above this many times the chi2 its screening predicted is stuck
FEW_FROM_BOTH = 6         # a fit step of at most this many parameters runs from its first-order and its modal
                          # start, and keeps the better end (a block runs from the better start only: from the
                          # quad's first-order start a block of 23 stalled at 28x the noise after 598 s)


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
    p_value: float | None = None     # of the likelihood-ratio test, corrected for the candidates tried
    significant: bool = False
    channels: tuple[str, ...] = ()   # the channels the fit improves most
    plausible: bool = True           # every fitted value within PLAUSIBLE prior widths
    held: tuple[bool, ...] = ()      # parameters the data cannot see, held near the model by their prior
    penalty: float = 0.0             # sum of (theta / prior)^2: how far from the model the fit went
    points: int = 0                  # real residuals the chi2 per point is over

    @property
    def rank(self) -> tuple[bool, float]:
        """What the ranking sorts by: plausible fits before implausible ones, then chi2
        after the fit plus the prior's penalty, per point (the posterior's misfit)."""
        after = np.inf if self.chi2_after is None else self.chi2_after
        return (not self.plausible, after + self.penalty / max(self.points, 1))

    def to_dict(self) -> dict:
        params = []
        if self.theta is not None:
            held = self.held or (False,) * len(self.theta)
            for p, t, s, h in zip(self.effect.parameters, self.theta, self.sigma, held):
                params.append({"name": p.name, "value": json_value(t), "sigma": json_value(s), "unit": p.unit,
                               "relative": p.relative, "prior": p.prior, "identifiable": not h})
        numbers = {k: json_value(getattr(self, k)) for k in ("error_before", "error_after", "chi2_before",
                                                                "chi2_after", "predicted_chi2", "p_value")}
        return {"effect": self.effect.name, "kind": self.effect.kind, "parameters": params, **numbers,
                "significant": self.significant, "plausible": self.plausible, "channels": list(self.channels)}

    def sizes(self) -> str:
        """The fitted parameters with their uncertainties, or why one is held."""
        if self.theta is None:
            return "not refitted"
        held = self.held or (False,) * len(self.theta)
        sizes = ", ".join(f"{p.name} not identifiable (held at {_fmt(t, p)})" if h else
                          f"{p.name} = {_fmt(t, p)} +- {_fmt(s, p)}"
                          for p, t, s, h in zip(self.effect.parameters, self.theta, self.sigma, held))
        where = getattr(self.effect.structure, "where", None)
        if where is not None and where(self.theta):
            sizes += f"; {where(self.theta)}"
        return sizes

    def describe(self) -> str:
        if self.theta is None:
            return f"{self.effect.name}: predicted chi2/pt {self.predicted_chi2:.3g} (not refitted)"
        flag = "" if self.plausible else " [implausible: beyond 3 prior widths]"
        return (f"{self.effect.name} ({self.sizes()}){flag}: chi2/pt {self.chi2_before:.3g} -> {self.chi2_after:.3g}, "
                f"error {self.error_before:.3g} -> {self.error_after:.3g}"
                + (f"; explains {', '.join(self.channels[:3])}" if self.channels else ""))


def _fmt(value: float, p: Parameter) -> str:
    return f"{100 * value:.3g} %" if p.relative else f"{value:.3g} {p.unit}".rstrip()


@dataclass(frozen=True)
class Alike:
    """A candidate that fits the data as well as the best, and the measurement that
    would tell the two apart: the transfer function (output <- input, measured or
    not) where their fitted models differ most, by how much (relative) and where (Hz);
    no output when no transfer function of the model separates them by 1 %. Then
    where the stages hang may (the dynamics cannot tell a wire cut short from its
    break-off moved with the stages re-balanced; a ruler can): the stage whose centre
    of mass sits most differently in the two, and by how much (m)."""

    candidate: Candidate
    output: str | None = None
    input: str | None = None
    difference: float = 0.0
    frequency_hz: float | None = None
    stage: str | None = None
    height_difference_m: float = 0.0

    def describe(self) -> str:
        c = self.candidate
        head = f"{c.effect.name} ({c.sizes()}; chi2/pt {c.chi2_after:.4g})"
        if self.output is not None:
            return (head + f": {self.output} <- {self.input} tells them apart ({100 * self.difference:.2g} % near "
                    f"{self.frequency_hz:.3g} Hz)")
        head += ": no transfer function of the model tells them apart by 1 %"
        if self.stage is not None:
            head += (f"; where {self.stage} hangs does (its centre of mass {1e3 * self.height_difference_m:.3g} mm "
                     "apart: a static position measurement)")
        return head

    def to_dict(self) -> dict:
        return {"effect": self.candidate.effect.name, "chi2_after": json_value(self.candidate.chi2_after),
                "output": self.output, "input": self.input, "difference": json_value(self.difference),
                "frequency_hz": json_value(self.frequency_hz), "stage": self.stage,
                "height_difference_m": json_value(self.height_difference_m)}


@dataclass(frozen=True)
class Diagnosis:
    chi2_before: float
    error_before: float
    candidates: list[Candidate]          # ranked: refitted ones first, by chi2 after
    verdict: str
    unexplained: list[str]               # where the residual remains, when nothing explains it
    nothing_to_judge: str | None = None  # why the data cannot judge the model, if it cannot
    alike: tuple[Alike, ...] = ()        # candidates the data cannot tell from the best
    nuisance_chi2: float | None = None   # chi2 per point with the chains' delays and gains fitted alone

    @property
    def best(self) -> Candidate | None:
        """The effect to add: significant, and explaining the data, or most of it (a real
        effect among several removes nearly all of the misfit it causes)."""
        top = self.candidates[0] if self.candidates else None
        return top if top is not None and top.significant and _explains(top, self.chi2_before) else None

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "chi2_before": json_value(self.chi2_before),
                "error_before": json_value(self.error_before), "nothing_to_judge": self.nothing_to_judge,
                "candidates": [c.to_dict() for c in self.candidates], "unexplained": self.unexplained,
                "alike": [a.to_dict() for a in self.alike]}

    def __str__(self) -> str:
        lines = [self.verdict, "candidates (best first):"]
        for k, c in enumerate(self.candidates[:8], 1):
            lines.append(f"  {k}. {'*' if c.significant else ' '} {c.describe()}")
        lines.extend(f"  unexplained: {u}" for u in self.unexplained)
        return "\n".join(lines)


# --- evaluation ----------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """What every evaluation needs: picklable, so it can run in another process."""

    model: Model
    data: TransferData
    closed: bool = False
    modes: ModalTargets | None = None     # the measured modes paired with the model's
    deadline: float | None = None         # time.time() after which a fit stops at its next iteration
    reference_chi2: float | None = None   # total chi2 with the chains' delays and gains fitted alone: what a
                                          # candidate's likelihood-ratio test starts from (they are in its fit)

    def residual(self, effect: Effect | None = None, theta: Sequence[float] = ()) -> np.ndarray:
        """Real and imaginary parts of the normalized residual of the model with
        ``effect`` at ``theta``; a fit that wanders out of the physical models (a mass
        or stiffness below zero, inertias no rigid body has, a stage that cannot hang)
        gets a large residual instead of an exception, so it turns back. Applying the
        effect is inside that guard too: a re-balanced or combined effect builds and
        checks its model as it applies (a UIM with principal moments 0.539, 0.034,
        0.449 had ended a whole diagnosis)."""
        try:
            model = self.model if effect is None else effect.apply(self.model, theta)
            r = residuals(model_response(build(model), self.data, closed=self.closed), self.data)
        except (ModelError, EquilibriumError):
            return np.full(2 * int(self.data.usable.sum()), PENALTY)
        return _stacked(r, self.data)


PENALTY = 1e4   # residual of a non-physical model (say, inertias no rigid body has)


def _non_physical(residual: np.ndarray) -> bool:
    """Whether a residual (of the data, or with the prior's few terms after it) is the
    guard's, for a model that cannot be built: no real residual equals PENALTY exactly
    at half its points."""
    return 2 * int(np.count_nonzero(residual == PENALTY)) > len(residual)


def _stacked(r: np.ndarray, data: TransferData) -> np.ndarray:
    """A complex residual array as the real vector least squares works on: the data's
    usable points only, so that sums per point count what was measured."""
    use = data.usable
    return np.concatenate([r.real[use], r.imag[use]])


def judgeable(comparison: Comparison) -> None:
    """A fit needs data that can judge the model, in the model's own units."""
    data = comparison.data
    if comparison.nothing_to_judge:
        raise DataError(f"nothing to judge: {comparison.nothing_to_judge}", file=data.source or data.metadata.get("source"))
    if data.metadata.get("free_gain"):
        raise DataError("some transfer functions are known only up to a free gain (from the channel map)",
                        file=data.metadata.get("channel_map"),
                        expected="a calibration (a gain or filter) for every mapped channel: a diagnosis "
                                 "fits physical parameters, which a free gain would absorb")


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
    futures = [executor.submit(_in_one_blas_thread, function, t) for t in tasks]
    out = []
    for k, fut in enumerate(futures):
        out.append(fut.result())
        progress(k + 1, len(tasks))
    return out


def diagnose(model: Model, data: TransferData, *, effects: Iterable[Effect] | None = None,
             refit: int = 12, closed: bool = False, executor: Executor | str | None = "local",
             progress: Callable[[int, int], None] | None = None, deadline: float | None = None) -> Diagnosis:
    """Screen the candidate effects by their first-order power to explain the
    residual; refit, side by side, every candidate within reach of the best (first-
    order excess chi2 within REACH of the best's; at least 3, at most ``refit``; only
    the best when the data are consistent, and only the close challengers when the
    best explains them), each a bounded nonlinear fit with its prior; rank them by what the refit achieves
    (posterior misfit, implausible values last), and decide which are significant.

    ``executor``: 'local' (a process pool on the local cores), None (serial), a Dask
    scheduler address 'tcp://host:port', or any concurrent.futures Executor. Past
    ``deadline`` (time.time()) every refit stops at its next iteration: the loop's time
    limit."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    require("data", data, TransferData, "a TransferData (iw.load_measurement(path))")
    progress = progress or (lambda done, total: None)
    # the model stands for built hardware: its wires are cut and blades preloaded for
    # the nominal design, so an added effect moves the stages instead of re-cutting them
    model = freeze_design(model)
    base = compare_arrays(model_response(build(model), data, closed=closed), data)
    if base.nothing_to_judge:
        return Diagnosis(float("nan"), float("nan"), [], f"nothing to judge: {base.nothing_to_judge}", [],
                         base.nothing_to_judge)
    judgeable(base)
    library, modes = _library(model, data, closed)
    earlier = earlier_effects(model, library)
    if sum(len(e.parameters) for e in earlier) > FEW_FROM_BOTH:
        # held where they were fitted: a block update's 20 parameters in every refit took
        # the far-away quad's diagnosis past 8 minutes; the step that adds the best
        # (fit_effects) refits them jointly with it
        earlier = ()
    nuisance = tuple(e for e in nuisances(library) if e.name not in {x.name for x in earlier})
    earlier = earlier + nuisance
    effects = [e for e in (effects if effects is not None else library) if e not in nuisance]
    problem = Problem(model, data, closed, deadline=deadline)
    r0 = _stacked(base.residual, data)
    chi2_0 = float(r0 @ r0) / len(r0)
    nuisance_chi2 = None
    if nuisance:
        alone = _fit_jointly(problem, nuisance, r0, np.zeros(sum(len(e.parameters) for e in nuisance)))
        problem = dataclasses.replace(problem, reference_chi2=alone.chi2_after)
        nuisance_chi2 = alone.chi2_after / len(r0)

    pool, close = open_executor(executor)
    try:
        jacobians = _map(_sensitivity, [(problem, e, r0) for e in effects], pool, progress)
        ranked = _rank(effects, jacobians, r0)
        count = _within_reach(ranked, refit)
        tasks = [(problem, effect, step, r0, predicted, base, len(effects), earlier)
                 for predicted, effect, step in ranked[:count]]
        # The best first. When it explains the data to the noise, plausibly, only the
        # challengers whose first-order score is as good as its are refitted (the
        # equivalents to name: a mass error and a stiffness error that only the ratio
        # k / m separates).
        refitted = _map(_refit_task, tasks[:1], None, lambda d, t: None)
        first, first_task = (refitted[0] if refitted else None), tasks[:1]
        if chi2_0 < CONSISTENT:                  # nothing to explain: the best says whether anything is significant
            tasks = []
        elif first is not None and first.plausible and first.chi2_after < CONSISTENT:
            tasks = [t for t in tasks[1:] if t[4] <= EQUIVALENT * tasks[0][4]]
        else:
            # Otherwise the first-order steps may have led into false minima (along a
            # parameter that moves resonances chi2 is spiky): every candidate within
            # reach is refitted again from where the measured modes put it, beside the
            # effects that move the model's modes onto them best (modal_start).
            if modes is None:                    # no measured mode pairs with the model's
                tasks = tasks[1:]
            else:
                problem = dataclasses.replace(problem, modes=modes)
                moving = _moving_the_modes(problem, effects, pool)
                chosen = ranked[:count] + [r for r in ranked[count:] if r[1].name in moving]
                tasks = [(problem, effect, step, r0, predicted, base, len(effects), earlier)
                         for predicted, effect, step in chosen]
                refitted = []
        refitted += _map(_refit_task, tasks, pool, lambda d, t: None)
        refitted = [c for c in refitted if c.chi2_after is not None]     # not those the deadline left as screened
        refitted = _restarted(refitted, {t[1].name: t for t in first_task + tasks}, pool)
    finally:
        close()
    fitted = {c.effect.name for c in refitted}       # by name: a worker returns a copy of the effect
    candidates = (_supported(sorted(refitted, key=lambda c: c.rank))
                  + [Candidate(e, p, base.error, chi2_0) for p, e, _ in ranked if e.name not in fitted])
    alike = _equivalents(candidates, chi2_0, problem)
    verdict, unexplained = _verdict(chi2_0, candidates, base, alike)
    if nuisance_chi2 is not None:
        verdict += (f" (the chains' delays and gains, refitted with every candidate, alone take chi2 per point "
                    f"to {nuisance_chi2:.3g})")
    return Diagnosis(chi2_0, base.error, candidates, verdict, unexplained, alike=alike, nuisance_chi2=nuisance_chi2)


def _library(model: Model, data: TransferData, closed: bool) -> tuple[list[Effect], ModalTargets | None]:
    """The candidate effects, with unmodelled resonances only where a measured mode has
    no partner in the model, and the measured modes paired with the model's. Where
    none pairs (a band above every mode of the model: the real ETMX file's), at the
    data's own narrow peaks, or else on a frequency grid."""
    modes = modal_targets(model, data, closed)
    if modes is not None:
        return candidate_effects(model, data, resonances_hz=modes.unpartnered_hz), modes
    peaks = [f for f, damping in data_resonances(data) if 0 < damping < RESONANCE_DAMPING]
    return candidate_effects(model, data, resonances_hz=peaks or None), None


def _restarted(refitted: list[Candidate], tasks: dict[str, tuple], pool) -> list[Candidate]:
    """The refits with those that are stuck done again from every start of the
    screening (:func:`_fit_jointly`'s ``every_start``), each kept where it ends lower.
    Stuck: ranked above the best refit by the screening, its refit ended above the
    best's and above RESTART times what the screening predicted (or the noise): its
    start led it into a false minimum (one UIM blade 3 % soft had stopped at -0.06 %
    and was named as the pair of blades). At most MODAL_REFITS, the screening's best
    first (a refit from every start costs three)."""
    if not refitted:
        return refitted
    best = min(refitted, key=lambda c: c.rank)
    stuck = sorted((c for c in refitted if c.predicted_chi2 < best.predicted_chi2 and c.effect.name in tasks
                    and c.chi2_after > max(best.chi2_after, RESTART * max(c.predicted_chi2, CONSISTENT))),
                   key=lambda c: c.predicted_chi2)[:MODAL_REFITS]
    again = {c.effect.name: c for c in _map(_refit_task, [tasks[c.effect.name] + (True,) for c in stuck], pool,
                                            lambda d, t: None)}
    better = {name: c for name, c in again.items() if c.chi2_after is not None}    # not those past the deadline
    return [better[c.effect.name] if c.effect.name in better and better[c.effect.name].chi2_after < c.chi2_after
            else c for c in refitted]


def _modal_task(task) -> float:
    problem, effect = task
    lower = np.array([p.lower for p in effect.parameters])
    return modal_fit(problem.modes, problem.model, effect, _priors(effect), lower, iterations=1)[1]


def _moving_the_modes(problem: Problem, effects: list[Effect], pool) -> set[str]:
    """Names of the (at most MODAL_REFITS) effects whose one-step fit to the paired
    modal frequencies leaves the least of their misfit, where that is under half of it."""
    misfit = problem.modes.misfit(problem.model)
    before = float(misfit @ misfit)
    costs = _map(_modal_task, [(problem, e) for e in effects], pool, lambda d, t: None)
    return {effects[k].name for k in np.argsort(costs)[:MODAL_REFITS] if costs[k] < 0.5 * before}


def _within_reach(ranked: list[tuple], most: int) -> int:
    """How many of the first-order ranking to refit: those whose predicted excess chi2
    is within REACH of the best's (a first-order score misjudges a large residual, so
    the reach is wide), at least 3, at most ``most``."""
    if not ranked:
        return 0
    best = max(ranked[0][0] - 1.0, 1e-3)
    reach = sum(1 for predicted, _, _ in ranked if predicted - 1.0 <= REACH * best)
    return int(min(most, max(3, reach), len(ranked)))


def _first_order_step(jac: np.ndarray, r0: np.ndarray, prior: np.ndarray, robust: bool = True) -> np.ndarray:
    """The robust first-order step (see :func:`_rank`; or the plain Gauss-Newton
    step, every point at its full weight), pulled towards the model by the prior:
    what the residual cannot see does not move."""
    weight = 1 - np.tanh(r0 / ROBUST) ** 2 if robust else np.ones_like(r0)     # sech^2, without overflow
    lhs = np.vstack([weight[:, None] * jac, np.diag(1 / prior)])
    rhs = np.concatenate([-ROBUST * np.tanh(r0 / ROBUST) if robust else -r0, np.zeros(len(prior))])
    step, *_ = np.linalg.lstsq(lhs, rhs, rcond=1e-10)
    return step


def _priors(effect: Effect) -> np.ndarray:
    return np.array([p.prior for p in effect.parameters])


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
        prior = _priors(effect)
        step = _first_order_step(jac, r0, prior)
        predicted = clipped + (weight[:, None] * jac) @ step
        ranked.append(((float(predicted @ predicted) + float(np.sum((step / prior) ** 2))) / len(r0), effect, step))
    return sorted(ranked, key=lambda x: x[0])


def open_executor(executor) -> tuple[Executor | None, Callable[[], None]]:
    """The executor to use for ``executor`` (see :func:`diagnose`) and how to release
    it (only what this call opened)."""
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
        from distributed import Client  # dask.distributed: work that outgrows one machine
        try:
            client = Client(executor, timeout=SCHEDULER_TIMEOUT)
        except OSError as err:
            raise WorkbenchError(f"cannot reach the Dask scheduler at {executor} within {SCHEDULER_TIMEOUT:g} s "
                                 f"({type(err).__name__})", key="scheduler",
                                 expected="the address of a running scheduler (dask scheduler prints it)") from None
        return client.get_executor(), client.close
    raise WorkbenchError(f"executor {executor!r}: expected 'local', None, 'tcp://host:port' or an Executor")


def _in_one_blas_thread(function, task):
    """A worker's problems are small: a BLAS thread pool in every worker would only
    compete with the others for the cores (any executor: ours, the caller's, Dask's).
    Measured on the Stanford platform's diagnosis with two workers on two cores: 1.5 s
    with one BLAS thread each, 9-30 s with the default threads."""
    with blas_controller().limit(limits=1, user_api="blas"):
        return function(task)


def _refit_task(task) -> Candidate:
    return _refit(*task)


@dataclass(frozen=True)
class _JointFit:
    """Effects fitted together: their values, uncertainties, and the drop in chi2."""

    together: Effect
    theta: np.ndarray
    sigma: np.ndarray          # widened by the misfit beyond the noise
    chi2_before: float         # sums, not per point
    chi2_after: float
    inflation: float           # chi2 per degree of freedom after the fit, at least 1
    held: tuple[bool, ...]     # parameters whose posterior is nearly their prior: the data cannot see them

    def p_value(self, parameters: int, tests: int = 1, reference: float | None = None) -> float:
        """Likelihood ratio: the drop in chi2 is chi2(parameters) distributed if the
        effects are absent; scaled by the remaining misfit, and corrected (Bonferroni)
        for looking at ``tests`` candidates. The drop is from ``reference`` where the
        fit holds nuisances (a chain's delay) that the test is not about."""
        drop = ((self.chi2_before if reference is None else reference) - self.chi2_after) / self.inflation
        return min(1.0, float(scipy.stats.chi2.sf(max(drop, 0.0), parameters)) * tests)


@dataclass(frozen=True)
class _Posterior:
    """What a fit minimizes: the data's residual, then the prior's as residuals of its
    own (theta / prior, a Tikhonov term: a MAP fit). Picklable, so that the columns of
    its Jacobian can be computed in other processes."""

    problem: Problem
    effect: Effect
    prior: np.ndarray

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        return np.concatenate([self.problem.residual(self.effect, theta), theta / self.prior])


def _fit_jointly(problem: Problem, effects: Sequence[Effect], r0: np.ndarray,
                 start: np.ndarray | None = None, pool: Executor | None = None,
                 every_start: bool = False) -> _JointFit:
    """Fit the effects' parameters together from ``start`` (default: the robust
    first-order step of all of them) or, with the measured modes, from where their
    frequencies put them if that costs less. With ``every_start`` (for up to
    FEW_FROM_BOTH parameters), from each of the screening's estimates: ``start``, the
    modes' and the plain first-order step (every point at full weight), keeping the
    best end. The Jacobian's columns are computed in ``pool`` if given."""
    together = joint(effects)
    prior = _priors(together)
    every_start = every_start and len(prior) <= FEW_FROM_BOTH
    # one rebuild per parameter: made once, for whichever first-order step needs it
    jac = _sensitivity((problem, together, r0)) if start is None or every_start else None
    if start is None:
        start = _first_order_step(jac, r0, prior)
    scales = np.array([p.scale for p in together.parameters])
    lower = np.array([p.lower for p in together.parameters])
    plausible = lambda t: _physical_start(problem, together, np.clip(t, -PLAUSIBLE * prior, PLAUSIBLE * prior))
    starts = [plausible(start)]
    if problem.modes is not None:         # and where the paired modal frequencies put them
        starts.append(modal_fit(problem.modes, problem.model, together, prior, lower)[0])
    if every_start:
        starts.append(plausible(_first_order_step(jac, r0, prior, robust=False)))
    else:
        starts = [min(starts, key=lambda t: _cost(problem, together, t, prior))]
    posterior = _Posterior(problem, together, prior)
    fits = [_robust_fit(posterior, t, scales, lower, pool, problem.deadline) for t in _distinct(starts)]
    fit = min(fits, key=lambda result: result.cost)
    data_part = fit.fun[:len(r0)]
    before, after = float(r0 @ r0), float(data_part @ data_part)
    inflation = max(1.0, after / (len(r0) - len(start)))   # misfit beyond the noise widens the errors
    width = _uncertainties(fit.jac)
    return _JointFit(together, fit.x, width * np.sqrt(inflation), before, after, inflation,
                     tuple(bool(h) for h in width > HELD * prior))


def _distinct(starts: list[np.ndarray]) -> list[np.ndarray]:
    """The starts in order, each only once."""
    out: list[np.ndarray] = []
    for t in starts:
        if not any(np.allclose(t, u) for u in out):
            out.append(t)
    return out


def _physical_start(problem: Problem, effect: Effect, start: np.ndarray) -> np.ndarray:
    """The start, halved towards the model until the model it makes is physical (a
    first-order step from a large residual can overshoot into wires of no length):
    a fit that starts where every neighbour is non-physical sees no slope at all."""
    for _ in range(12):
        if not _non_physical(problem.residual(effect, start)):
            return start
        start = start / 2
    return np.zeros_like(start)


def _cost(problem: Problem, effect: Effect, theta: np.ndarray, prior: np.ndarray) -> float:
    """chi2 with the prior's penalty: what the fit minimizes."""
    r = problem.residual(effect, theta)
    return float(r @ r) + float(np.sum((theta / prior) ** 2))


def _refit(problem: Problem, effect: Effect, start: np.ndarray, r0: np.ndarray, predicted: float,
           base: Comparison, tests: int, earlier: tuple[Effect, ...] = (), every_start: bool = False) -> Candidate:
    """Refit one candidate (with the earlier effects, jointly; from every start of the
    screening with ``every_start``); report its own parameters. Past the problem's
    deadline it is left as screened."""
    if past(problem.deadline):
        return Candidate(effect, predicted, base.error, float(r0 @ r0) / len(r0))
    n_earlier = sum(len(e.parameters) for e in earlier)
    fit = _fit_jointly(problem, earlier + (effect,), r0, np.concatenate([np.zeros(n_earlier), start]),
                       every_start=every_start)
    theta, sigma = fit.theta[n_earlier:], fit.sigma[n_earlier:]
    prior = _priors(effect)
    plausible = bool(np.all(np.abs(theta) <= PLAUSIBLE * prior))
    held, penalty = fit.held[n_earlier:], float(np.sum((theta / prior) ** 2))
    n_real = len(r0)
    p_value = fit.p_value(len(effect.parameters), tests, problem.reference_chi2)
    significant = p_value < SIGNIFICANCE and fit.chi2_after < min(fit.chi2_before, problem.reference_chi2 or np.inf)
    try:
        after_cmp = compare_arrays(model_response(build(fit.together.apply(problem.model, fit.theta)),
                                                  problem.data, closed=problem.closed), problem.data)
    except (ModelError, EquilibriumError):      # the fit ended outside the physical models
        return Candidate(effect, predicted, base.error, fit.chi2_before / n_real, theta, sigma, np.inf, np.inf,
                         1.0, False, plausible=False, held=held, penalty=penalty, points=n_real)
    improvement = sorted(((c0.chi2_per_point - c1.chi2_per_point, f"{c1.output}<-{c1.input}")
                          for c0, c1 in zip(base.channels, after_cmp.channels)), reverse=True)
    channels = tuple(name for gain, name in improvement[:5] if gain > 0)
    return Candidate(effect, predicted, base.error, fit.chi2_before / n_real, theta, sigma, after_cmp.error,
                     fit.chi2_after / n_real, p_value, significant, channels, plausible, held, penalty, n_real)


def _robust_fit(residual, start: np.ndarray, scales: np.ndarray, lower: np.ndarray, pool: Executor | None = None,
                deadline: float | None = None):
    """Bounded least squares that first ignores the points a far-off start cannot
    explain yet (soft-L1 loss at ROBUST sigma), then polishes with the plain chi2.
    Past ``deadline`` (time.time()) each stage ends at its next iteration, where it is."""
    start = np.maximum(start, lower + 1e-3 * scales)           # strictly inside the bounds
    residual = _Remembered(residual, 1e-2 * scales, pool)
    options = dict(x_scale=scales, jac=residual.jacobian, method="trf", bounds=(lower, np.inf),
                   callback=None if deadline is None else _Deadline(deadline))
    # The rough stage only has to reach the right basin: a few steps. A right effect
    # then converges in a few more; a wrong one would wander (each step also costs a
    # finite-difference Jacobian), so both are capped.
    rough = scipy.optimize.least_squares(residual, start, loss="soft_l1", f_scale=ROBUST,
                                         max_nfev=5 * (len(start) + 1), **options)
    if past(deadline):               # where the rough stage ended, its cost as the plain chi2's
        rough.cost = 0.5 * float(rough.fun @ rough.fun)
        return rough
    fit = scipy.optimize.least_squares(residual, rough.x, max_nfev=15 * (len(start) + 1), **options)
    # A lightly damped resonance pins its parameter far finer than the difference step:
    # the undamped quad's PUM mass has a basin 1e-5 wide, so the fit stopped at chi2
    # 7.5 at -1.99972 % (truth -2 %: 0.98). Where the posterior width is below ten
    # steps, polish again with steps of a tenth of it.
    width = _uncertainties(fit.jac)
    fine = np.where(np.isfinite(width), np.clip(0.1 * width, 1e-6 * scales, residual.steps), residual.steps)
    if np.any(fine < residual.steps) and not past(deadline):
        residual.steps = fine
        polished = scipy.optimize.least_squares(residual, fit.x, max_nfev=15 * (len(start) + 1), **options)
        fit = polished if polished.cost <= fit.cost else fit
    return fit


def past(deadline: float | None) -> bool:
    """Whether ``deadline`` (time.time(), or None for none) has passed."""
    return deadline is not None and time.time() > deadline


@dataclass(frozen=True)
class _Deadline:
    """A least-squares callback that ends the fit where it is once the deadline has
    passed (picklable: fits run in other processes, which share the clock)."""

    deadline: float

    def __call__(self, intermediate_result) -> None:
        if past(self.deadline):
            raise StopIteration


class _Remembered:
    """A residual that remembers its last value, with a Jacobian by forward
    differences of set sizes (a hundredth of each parameter's scale; finer where
    :func:`_robust_fit` polishes again). scipy's relative steps vanish
    as a parameter passes through zero, where the model's change drowns in rounding:
    a fit that lands on zero then sees no slope and stops there (seen: a wire length
    error fitted 0 where -1.7 mm was right). The columns are computed in ``pool`` when
    one is given (a block of 23 parameters spends most of its time there)."""

    def __init__(self, residual, steps: np.ndarray, pool: Executor | None = None):
        self.residual, self.steps, self.pool, self.last = residual, steps, pool, (None, None)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        value = self.residual(theta)
        self.last = (theta.tobytes(), value)
        return value

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Forward differences; backward ones for a parameter whose forward step leaves
        the physical models (an inertia on the triangle inequality's edge), whose
        column would otherwise be the guard's PENALTY, not a slope."""
        f0 = self.last[1] if self.last[0] == theta.tobytes() else self.residual(theta)
        steps = self.steps.copy()
        values = _map(self.residual, list(theta + np.diag(steps)), self.pool, lambda done, total: None)
        outside = [k for k, f in enumerate(values) if _non_physical(f)]
        if outside:
            steps[outside] *= -1
            back = _map(self.residual, [theta + steps[k] * np.eye(len(theta))[k] for k in outside], self.pool,
                        lambda done, total: None)
            for k, f in zip(outside, back):
                values[k] = f
        return np.array([(f - f0) / h for f, h in zip(values, steps)]).T


def _uncertainties(jac: np.ndarray) -> np.ndarray:
    """Standard uncertainties from the Jacobian by SVD: a parameter the data cannot see
    at all gets an infinite one, without spoiling the others."""
    u, sv, vt = np.linalg.svd(jac, full_matrices=False)
    seen = sv > 1e-10 * (sv[0] if len(sv) else 1.0)
    variance = np.sum((vt[seen].T / sv[seen]) ** 2, axis=1)
    blind = np.any(np.abs(vt[~seen]) > 1e-6, axis=0) if np.any(~seen) else np.zeros(jac.shape[1], bool)
    return np.where(blind, np.inf, np.sqrt(variance))


def _supported(candidates: list[Candidate]) -> list[Candidate]:
    """Only effects that fit nearly as well as the best plausible one are supported by
    the data: the others lowered a large misfit without explaining it. (An implausible
    fit sets no bar: a chain resonance of Q 0.02 had lowered the real ETMX file's chi2
    further than the crosstalk that explains it.)"""
    if not candidates:
        return candidates
    best = min((c.chi2_after for c in candidates if c.plausible), default=min(c.chi2_after for c in candidates))
    return [dataclasses.replace(c, significant=c.significant and c.plausible and c.chi2_after <= 2 * max(best, 1.0))
            for c in candidates]


def _explains(candidate: Candidate, chi2_0: float) -> bool:
    excess = chi2_0 - 1.0
    return candidate.chi2_after < CONSISTENT or (excess > 0 and (chi2_0 - candidate.chi2_after) >= EXPLAINS * excess)


def _verdict(chi2_0: float, candidates: list[Candidate], base, alike: tuple[Alike, ...]) -> tuple[str, list[str]]:
    best = candidates[0] if candidates else None
    alike_text = "; as good: " + "; ".join(a.describe() for a in alike) if alike else ""
    if chi2_0 < CONSISTENT and not (best and best.significant):
        return (f"the model is consistent with the data (chi2 per point {chi2_0:.3g}); "
                "no candidate effect is significant", [])
    if best and best.significant and best.chi2_after < CONSISTENT:
        return f"missing effect: {best.describe()}" + alike_text, []
    where = unexplained_parts(base)
    if best and best.significant and _explains(best, chi2_0):
        return (f"{best.effect.name} explains most of the residual (chi2 per point {chi2_0:.3g} -> "
                f"{best.chi2_after:.3g}); add it and diagnose again for the rest"
                + alike_text, where)
    implausible = [c for c in candidates if c.theta is not None and not c.plausible and c.chi2_after is not None
                   and _explains(c, chi2_0)]
    closest = (f"; the closest, {best.effect.name}, only lowers chi2 per point to {best.chi2_after:.3g}"
               if best and best.chi2_after is not None and np.isfinite(best.chi2_after) and best.theta is not None
               else "")
    beyond = (f"; {implausible[0].effect.name} would explain it only with an implausible value "
              f"({implausible[0].sizes()})" if implausible else "")
    return (f"no effect in the library explains the residual (chi2 per point {chi2_0:.3g}){closest}{beyond}; "
            "the unexplained part is listed below", where)


def _equivalents(candidates: list[Candidate], chi2_0: float, problem: Problem) -> tuple[Alike, ...]:
    """When the best explains the data or most of it: the (at most 3) plausible
    candidates that fit as well (total chi2 within 10, or 5 %), each with the
    measurement that would tell it from the best."""
    best = candidates[0] if candidates else None
    if best is None or not best.significant or not (best.chi2_after < CONSISTENT or _explains(best, chi2_0)):
        return ()
    total = best.chi2_after * best.points
    alike = [c for c in candidates[1:] if c.theta is not None and c.plausible and c.chi2_after is not None
             and c.chi2_after * c.points - total <= max(10.0, 0.05 * total)]
    return tuple(_separating(problem, best, c) for c in alike[:3])


def _separating(problem: Problem, a: Candidate, b: Candidate) -> Alike:
    """Where the two fitted models differ most, over every transfer function the
    model has at the data's frequencies: the measurement that separates them."""
    try:
        systems = [build(c.effect.apply(problem.model, c.theta)) for c in (a, b)]
    except (ModelError, EquilibriumError):
        return Alike(b)
    f = problem.data.frequency_hz
    # what one can drive and read on both (a resonator's own stage is in one of them only)
    names_i = [n for n in systems[0].input_names() if not n.endswith("_noise") and n in systems[1].input_names()]
    names_o = [n for n in systems[0].output_names() if n in systems[1].output_names()]
    h = [sys.response(names_i, names_o, f, closed=problem.closed) for sys in systems]
    scale = np.maximum(np.abs(h[0]), np.abs(h[1]))
    kept = scale > 1e-9 * scale.max()
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(kept, np.abs(h[0] - h[1]) / scale, 0.0)
    k, o, i = np.unravel_index(int(np.argmax(rel)), rel.shape)
    if rel[k, o, i] >= 0.01:
        return Alike(b, names_o[o], names_i[i], float(rel[k, o, i]), float(f[k]))
    where = [_centres_of_mass(sys) for sys in systems]
    apart = {n: float(np.linalg.norm(where[0][n] - where[1][n])) for n in where[0] if n in where[1]}
    stage = max(apart, key=apart.get, default=None)
    if stage is None or apart[stage] < STATIC_APART:
        return Alike(b)
    return Alike(b, stage=stage, height_difference_m=apart[stage])


STATIC_APART = 1e-5     # m: stage positions closer than this are not told apart by a ruler


def _centres_of_mass(system) -> dict[str, np.ndarray]:
    """Where each free stage's centre of mass hangs at equilibrium (m, world frame)."""
    model, eq = system.model, system.mechanics.equilibrium
    return {n: np.asarray(model.get(f"stages.{n}.position"), float) + np.asarray(model.get(f"stages.{n}.com"), float)
            + d[:3] for n, d in eq.displacement.items()}


def unexplained_parts(comparison) -> list[str]:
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
def fit_effects(model: Model, data: TransferData, effects: Sequence[Effect], *,
                closed: bool = False, executor: Executor | str | None = None,
                deadline: float | None = None) -> tuple[Model, list[Candidate]]:
    """Add the effects to the (design-frozen) model and refit their parameters jointly
    with those of every effect an earlier step added (from the model's history), so
    that an effect fitted first cannot keep what a later one explains. Returns the new
    model, with the step appended to its history, and the fitted candidates; they are
    significant when the step's likelihood-ratio test (on the added parameters)
    passes at :data:`SIGNIFICANCE`. ``executor`` as for :func:`diagnose` (the fit's
    Jacobians are computed there; serial by default); ``deadline`` as for :func:`diagnose`."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    require("data", data, TransferData, "a TransferData (iw.load_measurement(path))")
    base = freeze_design(model)
    new_names = [e.name for e in effects]
    library = candidate_effects(base, data, resonances_hz=())
    kept = list(earlier_effects(base, library))
    kept += [e for e in nuisances(library) if e.name not in {k.name for k in kept}]
    effects = [e for e in kept if e.name not in new_names] + list(effects)
    before = compare_arrays(model_response(build(base), data, closed=closed), data)
    judgeable(before)
    # many effects at once start where the measured modes put them (far from the data,
    # a first-order step from the model leads into a false minimum)
    problem = Problem(base, data, closed, modal_targets(base, data, closed), deadline)
    r0 = _stacked(before.residual, data)
    # the earlier effects start where they were fitted, the new ones at their first-order
    # step, and again from the modes: each start a diagnosis may have refitted from, so
    # that a fit of its best effect reaches at least its refit
    added_effects = [e for e in effects if e.name in new_names]
    added = joint(added_effects)
    start = np.concatenate([np.zeros(sum(len(e.parameters) for e in effects if e.name not in new_names)),
                            _first_order_step(_sensitivity((problem, added, r0)), r0, _priors(added))])
    pool, close = open_executor(executor)
    try:
        fit = _fit_jointly(problem, effects, r0, start, pool=pool, every_start=True)
    finally:
        close()
    fitted = fit.together.apply(base, fit.theta)
    after = compare_arrays(model_response(build(fitted), data, closed=closed), data)
    history = model.history or ({"step": 0, "effects": [], "chi2_after": before.chi2_per_point,
                                 "error_after": before.error},)
    step = {"step": len(history), "effects": new_names, "targets": [effect_targets(e) for e in added_effects],
            "chi2_before": before.chi2_per_point, "chi2_after": after.chi2_per_point,
            "error_before": before.error, "error_after": after.error}
    fitted = dataclasses.replace(fitted, history=tuple(history) + (step,))
    p_value = fit.p_value(len(added.parameters))
    splits = np.cumsum([len(e.parameters) for e in effects])[:-1]
    out = [Candidate(effect, after.chi2_per_point, before.error, before.chi2_per_point, theta, s,
                     after.error, after.chi2_per_point, p_value, p_value < SIGNIFICANCE,
                     plausible=bool(np.all(np.abs(theta) <= PLAUSIBLE * _priors(effect))))
           for effect, theta, s in zip(effects, np.split(fit.theta, splits), np.split(fit.sigma, splits))]
    return fitted, out


def fit(model: Model, data: TransferData, effect_names: Sequence[str] | None = None, *, closed: bool = False,
        kinds: Sequence[str] | None = None, executor: Executor | str | None = "local",
        progress: Callable[[int, int], None] | None = None, deadline: float | None = None
        ) -> tuple[Model, list[Candidate]]:
    """One step of the loop: the effects named (exactly, or by a unique part of a
    name), every effect of the ``kinds`` given (a block: e.g. mass, stiffness, length
    and breakoff update every stage's mass and every link's wires at once, for a model
    that differs from the data in many parameters), or else the diagnosis's best,
    added and refitted jointly by :func:`fit_effects` (``deadline`` as for :func:`diagnose`)."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    require("data", data, TransferData, "a TransferData (iw.load_measurement(path))")
    if effect_names or kinds:
        library = _library(freeze_design(model), data, closed)[0]
        effects = find_effects(library, effect_names) if effect_names else []
        if kinds:
            known = sorted({e.kind for e in library})
            unknown = [k for k in kinds if k not in known]
            if unknown:
                raise WorkbenchError(f"no effect of kind {', '.join(unknown)} in this model's library", key="kinds",
                                     expected=f"among {', '.join(known)}")
            named = {e.name for e in effects}
            effects += [e for e in library if e.kind in kinds and e.name not in named]
    else:
        diagnosis = diagnose(model, data, closed=closed, executor=executor, progress=progress, deadline=deadline)
        if diagnosis.nothing_to_judge:
            raise DataError(diagnosis.verdict, file=data.source or data.metadata.get("source"))
        best = diagnosis.best
        if best is None:
            raise WorkbenchError("the diagnosis finds no significant effect to add",
                                 expected="an effect named by hand (idwb fit --effect NAME)")
        effects = [best.effect]
    return fit_effects(model, data, effects, closed=closed, executor=executor, deadline=deadline)
