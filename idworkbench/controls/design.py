"""Controller design for a physical model, with the policy for robust designs.

A specification (:mod:`idworkbench.controls.spec`) turns the model into one
generalized plant, or with a ``[robust]`` section into the nominal plant and its
perturbed copies. :func:`design_controller` designs for them with :mod:`synthesis`;
when the robust (tuned) design fails, the nominal design is returned instead,
verified on every plant of the set, and the failure is said in the notes and in
``robust_error``: a user gets a checked controller and the reason, not a traceback.

A robust design is certified on its set of plants only; the box its uncertain values
span is searched for a worse plant (:mod:`idworkbench.controls.worstcase`), the worst
found is added to the set and the design tuned again from where it was, until the
search finds nothing more than :data:`WORSE` above the design's worst (at most
:data:`ROUNDS` designs). The result says how many plants and rounds it took, the worst
plant found over the box and that no bound over every plant of the box is computed.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from synthesis.design import synthesize, synthesize_robust
from synthesis.errors import SynthesisError
from synthesis.lmi import Design
from synthesis.plant import GeneralizedPlant
from synthesis.verify import Controller, verify

from ..errors import ModelError, WorkbenchError
from ..limits import CONTROLLER_ORDER
from ..model.model import Model
from ..system.signals import System, build, laws_matrices
from .spec import Spec
from .worstcase import StabilityMargin, WorstCase, search_worst_case, stability_margin

ROUNDS = 4            # robust designs on a growing set, at most
WORSE = 0.005         # the box's worst found may exceed the design's worst by this share, and the set stays
ADDED = 8             # plants added to the set per round: the worst found and the next worst elsewhere in the
                      # box (one a round, the quad's worst had moved from corner to corner: 4 rounds left 2.7 %)


@dataclass(frozen=True)
class ControlDesign:
    """A controller designed for one plant or a set of them (the nominal first)."""

    design: Design
    plants: tuple[GeneralizedPlant, ...]
    robust_error: str | None = None      # why the robust design failed, if it did
    worst_case: WorstCase | None = None  # the search of the box, for a robust design
    rounds: tuple[tuple[int, float, float], ...] = ()   # each design on the growing set: its plants, its
                                                        # worst on them, the worst the box search found
    stability: StabilityMargin | None = None             # how much larger a box its vertices keep stable

    @property
    def plant(self) -> GeneralizedPlant:
        return self.plants[0]

    @property
    def succeeded(self) -> bool:
        """Stable on every plant, and robust when a robust design was asked for."""
        return self.design.stable and self.robust_error is None

    def to_dict(self) -> dict:
        out = {**self.design.to_dict(), "plant": str(self.plant)}
        if len(self.plants) > 1:
            out["plants"] = [{"name": p.name, "stable": v.stable, "hinf": v.hinf if v.stable else None}
                             for p, v in zip(self.plants, self.design.verification)]
            out["robust_error"] = self.robust_error
        if self.worst_case is not None:
            out["worst_case"] = self.worst_case.to_dict()
            out["rounds"] = [{"plants": n, "worst_on_the_set": a, "worst_found_in_the_box": w} for n, a, w in self.rounds]
            out["certified_over_the_box"] = self.worst_case.upper_bound is not None
        if self.stability is not None:
            out["robust_stability"] = self.stability.to_dict()
        return out

    def __str__(self) -> str:
        lines = [str(self.plant), str(self.design)]
        if self.worst_case is not None:
            lines.append(f"  over the box: {self.worst_case}")
        if self.stability is not None:
            lines.append(f"  {self.stability}")
        return "\n".join(lines)


def classical_controller(system: System, spec: Spec) -> Controller | None:
    """The model's own control laws that the specification opens and that read one of
    its measurements and drive one of its controls, as one controller (the classical
    design that the synthesis replaces: quad2005_control's velocity damping of L and P);
    None when there are none."""
    opened = set(system.loops if spec.open is None else spec.open)
    laws = {n: l for n, l in system.loops.items() if n in opened}
    matrices = laws_matrices(laws, spec.measurements, spec.controls)
    return None if matrices is None else Controller(*matrices, tuple(spec.measurements), tuple(spec.controls))


def design_controller(target: Model | GeneralizedPlant, spec: Spec | None = None, *,
                      objective: str | None = None, gamma_max: float | None = None,
                      time_limit: float | None = None, stable_controller: bool = False,
                      order: int | None = None) -> ControlDesign:
    """Design for a model through ``spec``, or for a generalized plant as it is.
    ``objective`` and ``gamma_max`` override the specification's; ``time_limit`` (s)
    bounds the design and ``stable_controller`` asks for a controller without unstable
    poles (see :func:`synthesis.design.synthesize`).

    A ``[robust]`` set, or a controller of a fixed ``order``, is tuned
    (:func:`synthesis.design.synthesize_robust`) from the model's own laws that the
    specification opens where they stabilize every plant (their worst norm over the
    set is said in the notes, the classical design to beat), else from the nominal
    design."""
    if not isinstance(target, (Model, GeneralizedPlant)):
        raise WorkbenchError(f"target is {type(target).__name__}", key="target",
                             expected="a Model with a specification, or a synthesis GeneralizedPlant")
    if spec is not None and not isinstance(spec, Spec):
        raise WorkbenchError(f"spec is {type(spec).__name__}", key="spec",
                             expected="a Spec (idworkbench.controls.spec.read_spec(path))")
    if order is not None and not (isinstance(order, int) and 1 <= order <= CONTROLLER_ORDER):
        raise WorkbenchError(f"controller order {order!r}", key="order",
                             expected=f"a whole number of states from 1 to {CONTROLLER_ORDER} (the limit)")
    if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
        raise WorkbenchError(f"time limit {time_limit!r} s", key="time_limit",
                             expected="a finite number of seconds above 0 (or None for none)")
    if isinstance(target, GeneralizedPlant):
        plants, classical = [target], None
        max_states = None
    else:
        if spec is None:
            raise ModelError("a model needs a synthesis specification", file=target.source.file,
                             expected="a specification (see idworkbench.controls.spec for the format)")
        nominal = build(target)
        plants = spec.plants(target) if spec.robust else [spec.plant(nominal, name=target.name)]
        classical = classical_controller(nominal, spec)
        max_states = spec.max_states
    objective = objective or (spec.objective if spec else "hinf")
    gamma_max = gamma_max if gamma_max is not None else (spec.gamma_max if spec else None)
    sizes = {"time_limit": time_limit}
    if max_states is not None:
        sizes["max_states"] = max_states
    if len(plants) == 1 and order is None:
        return ControlDesign(synthesize(plants[0], objective, gamma_max=gamma_max,
                                        stable_controller=stable_controller, **sizes), tuple(plants))
    where = (spec.source if spec else "<plant>")
    if objective != "hinf":
        raise ModelError("a [robust] set or a fixed order is designed for H-infinity", file=where,
                         key="synthesis.objective", expected='"hinf"')
    start, said = None, []
    if classical is not None:
        checks = [verify(p, classical) for p in plants]
        unstable = [p.name for p, v in zip(plants, checks) if not v.stable]
        said.append(f"the model's own laws ({classical.order} states): " +
                    (f"unstable on {', '.join(unstable)}" if unstable else
                     f"worst H-infinity {max(v.hinf for v in checks):.6g} over the {len(plants)} plant(s)"))
        start = None if unstable else classical
    try:
        d = synthesize_robust(plants, start=start, order=order, stable_controller=stable_controller, **sizes)
        if spec is not None and spec.robust:
            return _over_the_box(target, spec, d, list(plants), said, stable_controller, time_limit, sizes)
    except SynthesisError as err:
        if len(plants) == 1:
            raise
        nominal_design = synthesize(plants[0], objective, **sizes)
        checked = dataclasses.replace(nominal_design, verification=[verify(p, nominal_design.controller)
                                                                    for p in plants])
        checked.notes.extend(said + [f"robust design failed ({err}): the nominal design, checked on the set"])
        return ControlDesign(checked, tuple(plants), str(err))
    return ControlDesign(dataclasses.replace(d, notes=said + _price(plants[0], d, sizes) + d.notes), tuple(plants))


def _price(nominal: GeneralizedPlant, d: Design, sizes: dict) -> list[str]:
    """The price of robustness and of a fixed order: the nominal plant's full-order optimum."""
    optimum = synthesize(nominal, "hinf", **sizes).gamma_optimal
    return [f"the nominal plant's full-order optimum {optimum:.6g}: this design's worst case is "
            f"{100 * (d.gamma_achieved / optimum - 1):+.1f} % from it"]


def _over_the_box(model: Model, spec: Spec, d: Design, plants: list[GeneralizedPlant], said: list[str],
                  stable_controller: bool, time_limit: float | None, sizes: dict) -> ControlDesign:
    """The robust design checked over its box: searched, the worst plant found added to
    the set and the design tuned again from its controller, for at most ROUNDS designs."""
    t0 = time.perf_counter()
    left = lambda: None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1.0)
    box = spec.box(model)
    search = search_worst_case(box, d.controller, d.gamma_bound, time_limit=left())
    rounds, error = [(len(plants), d.gamma_achieved, search.worst_found)], None
    while search.worst_found > (1 + WORSE) * d.gamma_achieved and len(rounds) < ROUNDS:
        grown = plants + [box.plant(x) for x in search.worst_points((1 + WORSE) * d.gamma_achieved, ADDED)]
        try:
            redesign = synthesize_robust(grown, start=d.controller, stable_controller=stable_controller,
                                         time_limit=left())
        except SynthesisError as err:       # the controller so far cannot be tuned on the worse plant
            error = f"the design could not be tuned on the worst plant found ({err})"
            break
        plants, d = grown, redesign
        search = search_worst_case(box, d.controller, d.gamma_bound, time_limit=left())
        rounds.append((len(plants), d.gamma_achieved, search.worst_found))
    if not np.isfinite(search.worst_found):
        error = error or "a plant of the box is unstable with the controller"
    grew = (f"{len(rounds)} designs, the set grown to {len(plants)} plants by the worst found in the box ("
            + "; ".join(f"{n} plants: {a:.6g} on them, {w:.6g} found in the box" for n, a, w in rounds) + ")"
            if len(rounds) > 1 else f"one design on {len(plants)} plants")
    margin = stability_margin(box, d.controller)
    said.append(grew + (f"; {error}" if error else ""))
    return ControlDesign(dataclasses.replace(d, notes=said + _price(plants[0], d, sizes) + d.notes),
                         tuple(plants), error, search, tuple(rounds), margin)
