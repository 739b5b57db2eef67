"""Controller design for a physical model, with the policy for robust designs.

A specification (:mod:`idworkbench.controls.spec`) turns the model into one
generalized plant, or with a ``[robust]`` section into the nominal plant and its
perturbed copies. :func:`design_controller` designs for them with :mod:`synthesis`;
when the robust (V-K) design fails, the nominal design is returned instead,
verified on every plant of the set, and the failure is said in the notes and in
``robust_error``: a user gets a checked controller and the reason, not a traceback.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from synthesis.design import synthesize, synthesize_robust
from synthesis.errors import SynthesisError
from synthesis.lmi import Design
from synthesis.plant import GeneralizedPlant
from synthesis.verify import verify

from ..errors import ModelError
from ..model.model import Model
from ..system.signals import build
from .spec import Spec


@dataclass(frozen=True)
class ControlDesign:
    """A controller designed for one plant or a set of them (the nominal first)."""

    design: Design
    plants: tuple[GeneralizedPlant, ...]
    robust_error: str | None = None      # why the robust design failed, if it did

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
        return out

    def __str__(self) -> str:
        return f"{self.plant}\n{self.design}"


def design_controller(target: Model | GeneralizedPlant, spec: Spec | None = None, *,
                      objective: str | None = None, gamma_max: float | None = None,
                      time_limit: float | None = None, stable_controller: bool = False) -> ControlDesign:
    """Design for a model through ``spec``, or for a generalized plant as it is.
    ``objective`` and ``gamma_max`` override the specification's; ``time_limit`` (s)
    bounds the design and ``stable_controller`` asks for a controller without unstable
    poles (see :func:`synthesis.design.synthesize`)."""
    if isinstance(target, GeneralizedPlant):
        plants = [target]
        max_states = None
    else:
        if spec is None:
            raise ModelError("a model needs a synthesis specification", file=target.source.file,
                             expected="a specification (see idworkbench.controls.spec for the format)")
        plants = spec.plants(target) if spec.robust else [spec.plant(build(target), name=target.name)]
        max_states = spec.max_states
    objective = objective or (spec.objective if spec else "hinf")
    gamma_max = gamma_max if gamma_max is not None else (spec.gamma_max if spec else None)
    sizes = {"time_limit": time_limit, "stable_controller": stable_controller}
    if max_states is not None:
        sizes["max_states"] = max_states
    if len(plants) == 1:
        return ControlDesign(synthesize(plants[0], objective, gamma_max=gamma_max, **sizes), tuple(plants))
    if objective != "hinf":
        raise ModelError("a [robust] specification designs for H-infinity", file=spec.source,
                         key="synthesis.objective", expected='"hinf"')
    if stable_controller:
        raise ModelError("a stable controller is designed for one plant, not for a [robust] set",
                         file=spec.source, key="robust", expected="no [robust] section with a stable controller")
    del sizes["stable_controller"]
    try:
        return ControlDesign(synthesize_robust(plants, **sizes), tuple(plants))
    except SynthesisError as err:
        nominal = synthesize(plants[0], objective, **sizes)
        checked = dataclasses.replace(nominal, verification=[verify(p, nominal.controller) for p in plants])
        checked.notes.append(f"robust design failed ({err}): the nominal design, checked on the set")
        return ControlDesign(checked, tuple(plants), str(err))
