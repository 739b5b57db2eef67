"""The loop to the end: compare, diagnose, add the best effect, refit, and again, until
the model explains the data or a stated stop.

Each step adds the diagnosis's best effect (:func:`idworkbench.fitting.diagnose.diagnose`),
or, where none explains the data, its top one if that removes half the excess chi2
(:data:`GREEDY`: several effects hidden at once), and refits it with every effect added
before (:func:`~idworkbench.fitting.diagnose.fit_effects`).
A model far from its hardware in many parameters at once makes single effects stall:
each explains a little of a misfit that many parameters share (the 2005 quad against
a production suspension of another design: chi2 per point 9.9e4 -> 7.9e4 -> 7.7e4
in two single steps). So where a single step leaves chi2 above :data:`STALL` of where
it started while far above the noise (:data:`FAR`), or does not lower it at all, or
the diagnosis finds no significant effect, the next step is the block update from the
identified modes: every mass, stiffness, length and break-off at once
(:func:`~idworkbench.fitting.diagnose.fit` with ``kinds``), started where the measured
modes put them (:mod:`idworkbench.fitting.modal_start`). After a block step that helps,
the loop goes back to single effects; a block that would follow a block (it stalled, or
the diagnosis after it finds nothing) is the wider one of :data:`BLOCKS`, with every
inertia too. It stops at the noise (chi2 per point at most
:data:`~idworkbench.fitting.compare.CONSISTENT`), when the widest block stalls too, after
``max_steps``, or when its time limit runs out (every fit then ends at its next
iteration: a step cut short keeps what it reached if that lowered chi2), and says which.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..data.measurement import TransferData
from ..errors import WorkbenchError, require
from ..model.model import Model
from ..physics.assembly import freeze_design
from ..system.signals import build
from .compare import CONSISTENT, compare_arrays, json_value, model_response
from .diagnose import Candidate, Diagnosis, diagnose, fit, fit_effects, judgeable, open_executor, past, unexplained_parts
from .effects import NUISANCE_KINDS, candidate_effects, nuisances

STALL = 0.5                 # a step that leaves chi2 above this fraction of where it began has stalled
FAR = 10.0                  # ... when chi2 per point is still above this (near the noise a small
                            # gain is what is left to gain)
# the blocks, narrow to wide: a block that follows a block (nothing between them changed
# the model) is the next wider one. Inertia only in the second: in the first it cost the
# undamped quad of another design the noise within 10 minutes (23 effects: 551 -> 49,
# measured on a loaded machine); without it a production quad stalls at 110 (its top
# and UIM inertias 2-5 % off)
BLOCKS = (("mass", "stiffness", "length", "breakoff"), ("mass", "inertia", "stiffness", "length", "breakoff"))
GREEDY = 0.5                # with no effect explaining 95 % of the excess chi2, the loop adds the top one if
                            # it is significant, plausible and removes at least this share: with several
                            # effects hidden at once none removes 95 % alone (a centre-of-mass offset beside
                            # a chain's delay and coil-driver stage removed 78 %)
MAX_STEPS = 8
TIME_LIMIT = 600.0          # s: the loop's default time limit
DIAGNOSIS = "diagnosis"
BLOCK = "block update from the modes"
CHAINS = "the chains' delays and gains"


@dataclass(frozen=True)
class Step:
    """One step of the loop: how its effects were chosen, which, and chi2 per point
    before and after."""

    number: int
    how: str                          # DIAGNOSIS or BLOCK
    effects: tuple[str, ...]
    chi2_before: float
    chi2_after: float
    why: str = ""                     # why a block update was chosen
    implausible: tuple[str, ...] = () # effects of the model after it with a value beyond PLAUSIBLE prior widths

    def to_dict(self) -> dict:
        return {"step": self.number, "how": self.how, "effects": list(self.effects),
                "chi2_before": json_value(self.chi2_before), "chi2_after": json_value(self.chi2_after),
                "why": self.why, "implausible": list(self.implausible)}

    def __str__(self) -> str:
        names = ", ".join(self.effects) if len(self.effects) <= 3 else f"{len(self.effects)} effects"
        return (f"step {self.number} ({self.how}): {names}; chi2 per point {self.chi2_before:.4g} -> "
                f"{self.chi2_after:.4g}" + (f" [{self.why}]" if self.why else "")
                + (f" [implausible: {', '.join(self.implausible)}, beyond 3 prior widths]" if self.implausible else ""))


@dataclass(frozen=True)
class LoopResult:
    model: Model                      # the last model that lowered chi2
    steps: tuple[Step, ...]
    chi2_before: float
    chi2_after: float
    stopped: str                      # why the loop ended, in words
    unexplained: tuple[str, ...] = () # above the noise: where the last model's residual is (channels, band)

    @property
    def consistent(self) -> bool:
        return self.chi2_after <= CONSISTENT

    def to_dict(self) -> dict:
        return {"chi2_before": json_value(self.chi2_before), "chi2_after": json_value(self.chi2_after),
                "consistent": self.consistent, "stopped": self.stopped,
                "steps": [s.to_dict() for s in self.steps], "unexplained": list(self.unexplained)}

    def __str__(self) -> str:
        return "\n".join([str(s) for s in self.steps]
                         + [f"chi2 per point {self.chi2_before:.4g} -> {self.chi2_after:.4g}: {self.stopped}"]
                         + [f"  unexplained: {u}" for u in self.unexplained])


def run_loop(model: Model, data: TransferData, *, closed: bool = False, max_steps: int = MAX_STEPS,
             stall: float = STALL, blocks: Sequence[Sequence[str]] = BLOCKS, executor="local",
             progress: Callable[[int, int], None] | None = None,
             on_step: Callable[[Step], None] | None = None,
             on_model: Callable[[Model], None] | None = None,
             time_limit_s: float | None = TIME_LIMIT) -> LoopResult:
    """Run the loop from ``model`` against ``data`` (see the module's description),
    for at most ``time_limit_s`` seconds (None: no limit; a step under way when it
    runs out ends at its fits' next iterations).
    ``executor`` as for :func:`~idworkbench.fitting.diagnose.diagnose`, opened once for
    every step; ``on_step`` is told of each step as it ends (the command line prints it),
    ``on_model`` of the best model so far after each step that lowered chi2 (the command
    line writes it, so that a run stopped part-way loses nothing)."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    require("data", data, TransferData, "a TransferData (iw.load_measurement(path))")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise WorkbenchError(f"max_steps {max_steps!r}", key="max_steps", expected="a whole number of steps, 1 or more")
    if time_limit_s is not None and not (np.isfinite(time_limit_s) and time_limit_s >= 0):
        raise WorkbenchError(f"time limit {time_limit_s!r} s", key="time_limit_s",
                             expected="a finite number of seconds, at least 0 (or None for none)")
    pool, close = open_executor(executor)
    try:
        deadline = None if time_limit_s is None else time.time() + time_limit_s
        return _loop(freeze_design(model), data, closed, max_steps, stall, blocks, pool, progress, on_step,
                     on_model, deadline)
    finally:
        close()


def _loop(current: Model, data: TransferData, closed: bool, max_steps: int, stall: float,
          blocks: Sequence[Sequence[str]], pool, progress, on_step, on_model, deadline) -> LoopResult:
    began = time.time()
    base = compare_arrays(model_response(build(current), data, closed=closed), data)
    judgeable(base)                            # no verdict, not even "stalled", on data that cannot judge
    start = chi2 = base.chi2_per_point
    steps: list[Step] = []
    known = {e.kind for e in candidate_effects(current, data)}
    tiers = []                                 # the blocks this model has parameters for, each wider
    for block in blocks:
        kinds = [k for k in block if k in known]
        if kinds and (not tiers or set(kinds) > set(tiers[-1])):
            tiers.append(kinds)
    why = ""                                   # set when the next step is to be a block update
    tier = -1                                  # the block the last step fitted (-1: it was no block)
    stopped = f"stopped after {max_steps} steps, above the noise"
    for number in range(1, max_steps + 1):
        if chi2 <= CONSISTENT:
            break
        if past(deadline):
            stopped = _out_of_time(began, deadline, number, chi2)
            break
        if not why:
            diagnosis = diagnose(current, data, closed=closed, executor=pool, progress=progress, deadline=deadline)
            best = _step_effect(diagnosis)
            if best is None and _nuisances_explain(diagnosis):
                best = CHAINS
            if past(deadline):            # its refits were cut short: no step on a ranking they did not finish
                stopped = _out_of_time(began, deadline, number, chi2, "in its diagnosis")
                break
            if best is None:
                why = "the diagnosis finds no significant single effect"
        if why and tier + 1 >= len(tiers):
            stopped = (f"{why}, and the model has no parameters of the blocks' kinds "
                       f"({', '.join(sorted({k for b in blocks for k in b}))})" if not tiers else
                       f"{why}, and the widest block ({', '.join(tiers[-1])}) was the last step: the model misses "
                       "something neither single effects nor its own parameters explain")
            break
        if why:
            tier += 1
            fitted, candidates = fit(current, data, kinds=tiers[tier], closed=closed, executor=pool,
                                     deadline=deadline)
            how = BLOCK
        elif best is CHAINS:
            chain_effects = list(nuisances(candidate_effects(current, data)))
            fitted, candidates = fit_effects(current, data, chain_effects, closed=closed, executor=pool,
                                             deadline=deadline)
            how, tier = CHAINS, -1
        else:
            fitted, candidates = fit_effects(current, data, [best.effect], closed=closed, executor=pool,
                                             deadline=deadline)
            how, tier = DIAGNOSIS, -1
        after = float(fitted.history[-1]["chi2_after"])
        step = Step(number, how, tuple(c.effect.name for c in candidates if how in (BLOCK, CHAINS) or
                                       c.effect.name == best.effect.name or _moved_nuisance(c)), chi2, after, why,
                    tuple(c.effect.name for c in candidates if not c.plausible))
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if after < chi2:
            current = fitted
            if on_model is not None:
                on_model(current)
        # a step that did not lower chi2 has stalled wherever it is (repeating it gains nothing)
        stalled = after >= chi2 or (after > stall * chi2 and after > FAR)
        before, chi2 = chi2, min(chi2, after)
        if past(deadline):
            stopped = _out_of_time(began, deadline, number, chi2, "in its fit")
            break
        if how == BLOCK and stalled:
            why = f"the block of {', '.join(tiers[tier])} took chi2 per point from {before:.4g} only to {after:.4g}"
        else:
            why = (f"the last single effect took chi2 per point from {before:.4g} only to {after:.4g}"
                   if how == DIAGNOSIS and stalled else "")
    if chi2 <= CONSISTENT:
        stopped = f"at the noise (chi2 per point {chi2:.4g} <= {CONSISTENT})"
        return LoopResult(current, tuple(steps), start, chi2, stopped)
    last = compare_arrays(model_response(build(current), data, closed=closed), data)
    return LoopResult(current, tuple(steps), start, chi2, stopped, tuple(unexplained_parts(last)))


def _moved_nuisance(candidate: Candidate) -> bool:
    """A chain's delay or gain that the step's fit moved by more than twice its
    uncertainty: the step names it beside the effect it added."""
    return (candidate.effect.kind in NUISANCE_KINDS and candidate.theta is not None
            and bool(np.any(np.abs(candidate.theta) > 2 * candidate.sigma)))


def _nuisances_explain(diagnosis: Diagnosis) -> bool:
    """Whether the chains' delays and gains alone remove GREEDY of the excess chi2,
    where no candidate adds to them significantly: then they are the step."""
    excess = diagnosis.chi2_before - 1.0
    return (diagnosis.nuisance_chi2 is not None and excess > 0
            and diagnosis.chi2_before - diagnosis.nuisance_chi2 >= GREEDY * excess)


def _step_effect(diagnosis: Diagnosis) -> Candidate | None:
    """The effect a step adds: the diagnosis's best, or else its top candidate where
    that one is significant, plausible and removes GREEDY of the excess chi2."""
    if diagnosis.best is not None:
        return diagnosis.best
    top = diagnosis.candidates[0] if diagnosis.candidates else None
    if top is None or not (top.significant and top.plausible) or top.chi2_after is None:
        return None
    excess = diagnosis.chi2_before - 1.0
    return top if excess > 0 and diagnosis.chi2_before - top.chi2_after >= GREEDY * excess else None


def _out_of_time(began: float, deadline: float, number: int, chi2: float, where: str = "before it began") -> str:
    return (f"the time limit ({deadline - began:.0f} s) ran out at step {number}, {where}, above the noise "
            f"(chi2 per point {chi2:.4g}); the best model so far is kept")
