"""The library of physical effects a model may be missing, generated from the model.

An :class:`Effect` is a name a scientist recognizes ("centre-of-mass offset of top")
and its :class:`Parameter` s, each changing one or more model addresses.
:func:`candidate_effects` makes, from the model's own elements: a centre-of-mass
offset, mass and inertia errors and tilted principal axes of each stage; stiffness
errors of each group of nominally identical springs and asymmetries within it, single
stiffness components (axial, shear, rotational) of general springs, wire
length and break-off height errors, extra loss; gain, orientation, position errors
and unmodelled lags of each sensor and actuator; and unmodelled resonances (an extra
mass on a spring) on each stage. Every parameter has a prior width (PRIOR_WIDTH) that
the fits respect, and physical bounds they keep to as constraints (a mass, an inertia
or a stiffness above a tenth of the model's, a wire above a tenth of its length).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..data.measurement import TransferData
from ..errors import WorkbenchError
from ..model.elements import DESIGN, DOF6, INERTIA, RPY, XYZ, Blade, GeneralSpring, Stage, Wire
from ..model.model import Model
from ..physics.assembly import freeze_design

# Prior widths: how far from the model a built suspension plausibly is, by the unit
# of a parameter (relative ones: masses, inertias, stiffnesses, gains). A fit is
# pulled towards the model by (theta / prior)^2, so that what the data cannot see
# stays put, and a value beyond PLAUSIBLE prior widths is reported as implausible.
PRIOR_WIDTH = {"relative": 0.05, "m": 5e-3, "rad": np.radians(2.0), "s": 1e-3}
PLAUSIBLE = 3.0
POSITIVE = -0.9   # lower bound of a relative change of a mass, an inertia or a stiffness: a
                  # fit may take it to a tenth of the model's, never through zero
SHORTEST = 0.1    # a wire's zero-force length is fitted no shorter than this share of the model's
RESONANCE = "unmodelled resonance near"        # how a resonance effect's name begins
RESONANCE_PLACES = 0.05   # resonance candidates closer than this (relative) are one: the
                          # frequency parameter's prior spans 30 %, and a resonator's x, y and z
                          # modes are one resonance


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
    prior: float = 0.0      # prior width of theta (0: by unit, from PRIOR_WIDTH)

    def __post_init__(self):
        if not self.prior:
            object.__setattr__(self, "prior", PRIOR_WIDTH["relative" if self.relative else self.unit])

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
    structure: Resonator | Rebalanced | Joint | None = field(default=None, compare=False, repr=False)

    def apply(self, model: Model, theta: Sequence[float]) -> Model:
        """The model with this effect of size ``theta`` added."""
        if self.structure is not None:
            return self.structure(model, np.asarray(theta, dtype=float))
        return model.with_values(_changes(self.parameters, model, theta))


def _changes(parameters: Sequence[Parameter], model: Model, theta: Sequence[float]) -> dict[str, float]:
    """The new values at the parameters' addresses for ``theta``."""
    deltas: dict[str, float] = {}     # parameters may share an address (two tilts)
    for p, t in zip(parameters, theta):
        for address, value in p.changes(model, float(t)).items():
            deltas[address] = deltas.get(address, 0.0) + value - float(model.get(address))
    return {a: float(model.get(a)) + d for a, d in deltas.items()}


@dataclass(frozen=True)
class Rebalanced:
    """Attachment heights changed and the wires re-cut so that the stages hang at their
    design heights again (hardware re-balanced after the change), where the plain
    effect leaves the wires as cut and the stages sag or rise."""

    parameters: tuple[Parameter, ...]
    wires: tuple[str, ...]

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        recut = {f"springs.{w}.length": DESIGN for w in self.wires}
        return freeze_design(m.with_values({**_changes(self.parameters, m, theta), **recut}, recut=True))


def candidate_effects(model: Model, data: TransferData | None = None, resonance_grid: int = 12,
                      resonances_hz: Sequence[float] | None = None) -> list[Effect]:
    """Effects generated from the model's own stages, springs, sensors and actuators,
    and an unmodelled resonance on each stage at each of ``resonances_hz`` (Hz: where
    a measured mode has no partner in the model), or else, with data, at
    ``resonance_grid`` frequencies across its band."""
    effects: list[Effect] = []
    free = [n for n, s in model.stages.items() if not s.fixed]
    for name in free:
        stage = f"stages.{name}"
        effects.append(Effect(f"centre-of-mass offset of {name}", "com_offset", tuple(
            Parameter(f"com.{a}", ((f"{stage}.com.{a}", 1.0),), False, 1e-3, "m") for a in XYZ)))
        effects.append(Effect(f"mass error of {name}", "mass", (
            Parameter("mass", ((f"{stage}.mass", 1.0),), True, 1e-3, "", lower=POSITIVE),)))
        effects.append(Effect(f"inertia errors of {name}", "inertia", tuple(
            Parameter(f"I{a}", ((f"{stage}.inertia.{a}", 1.0),), True, 1e-3, "", lower=POSITIVE) for a in INERTIA)))
        effects.append(Effect(f"tilt of the principal axes of {name}", "axes_tilt", tuple(
            Parameter(a, ((f"{stage}.inertia_axes.{a}", 1.0),), False, 1e-2, "rad")
            for a in RPY)))
    for group in _identical_spring_groups(model):
        effects.extend(_spring_effects(model, group))
    for section, kind in (("sensors", "sensor"), ("actuators", "actuator")):
        for name, element in getattr(model, section).items():
            effects.extend(_transducer_effects(section, kind, name, element, model))
    if resonances_hz is None:
        f = None if data is None else data.frequency_hz
        resonances_hz = () if f is None or not resonance_grid else np.geomspace(f.min() * 1.2, f.max() / 1.2,
                                                                                resonance_grid)
    places: list[float] = []
    for fr in sorted(float(x) for x in resonances_hz):
        if not places or fr > places[-1] * (1 + RESONANCE_PLACES):
            places.append(fr)
    for name in free:
        effects.extend(_resonance_effect(name, fr) for fr in places)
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
    return [f"springs.{name}.stiffness.{a}.{b}" for a in DOF6 for b in DOF6
            if model.get(f"springs.{name}.stiffness.{a}.{b}") != 0]


def _spring_effects(model: Model, group: list[str]) -> list[Effect]:
    label = group[0] if len(group) == 1 else f"{group[0]} ... ({len(group)} alike)"
    all_k = tuple((a, 1.0) for n in group for a in _stiffness_addresses(model, n))
    out = [Effect(f"stiffness error of {label}", "stiffness", (Parameter("stiffness", all_k, True, 1e-3, "",
                                                                         lower=POSITIVE),)),
           Effect(f"extra loss in {label}", "damping", (
               Parameter("loss_angle", tuple((f"springs.{n}.loss_angle", 1.0) for n in group), False, 1e-3, "rad",
                         lower=0.0, prior=1e-2),))]
    if len(group) > 1:
        out.extend(Effect(f"asymmetry: {n} stiffer than its {len(group) - 1} siblings", "asymmetry", (
            Parameter("stiffness", tuple((a, 1.0) for a in _stiffness_addresses(model, n)), True, 1e-3, "",
                      lower=POSITIVE),))
            for n in group)
    first = model.springs[group[0]]
    if isinstance(first, GeneralSpring):
        # one stiffness of its own (axial, shear, rotational): a spring stiffer along one
        # axis is not a spring stiffer in all six
        for a in DOF6:
            address = f"stiffness.{a}.{a}"
            if model.get(f"springs.{group[0]}.{address}") != 0:
                out.append(Effect(f"{a} stiffness error of {label}", "stiffness_component", (
                    Parameter("stiffness", tuple((f"springs.{n}.{address}", 1.0) for n in group), True, 1e-3, "",
                              lower=POSITIVE),)))
                if len(group) > 1:
                    out.extend(Effect(f"{a} stiffness error of {n} alone", "stiffness_component", (
                        Parameter("stiffness", ((f"springs.{n}.{address}", 1.0),), True, 1e-3, "",
                                  lower=POSITIVE),))
                        for n in group)
    if isinstance(first, Wire):
        if not isinstance(model.raw(f"springs.{group[0]}.length"), str):
            shortest = min(float(model.get(f"springs.{n}.length")) for n in group)
            out.append(Effect(f"length error of {label}", "length", (
                Parameter("length", tuple((f"springs.{n}.length", 1.0) for n in group), False, 1e-4, "m",
                          lower=-(1 - SHORTEST) * shortest),)))
        heights = (
            Parameter("lower dz", tuple((f"springs.{n}.lower_position.z", 1.0) for n in group), False, 1e-4, "m"),
            Parameter("upper dz", tuple((f"springs.{n}.upper_position.z", 1.0) for n in group), False, 1e-4, "m"))
        out.append(Effect(f"break-off height error of {label}", "breakoff", heights))
        # the same with the stages re-balanced to their heights; a longer wire re-balanced
        # is this with its upper break-off raised
        out.append(Effect(f"break-off height error of {label}, stages re-balanced", "breakoff_rebalanced",
                          heights, Rebalanced(heights, tuple(group))))
    if isinstance(first, Blade):
        out.append(Effect(f"as-built stiffness error of {label} (tips sag)", "blade_as_built", (_as_built(group),)))
        if len(group) > 1:
            out.extend(Effect(f"as-built stiffness error of {n} alone (its tip sags)", "blade_as_built",
                              (_as_built([n]),)) for n in group)
    return out


def _as_built(blades: Sequence[str]) -> Parameter:
    """A blade built softer or stiffer than designed, with the same unloaded shape: its
    stiffness and its force at the design tip position change by one factor, so under
    the same load its tip sags (or rises) and the stages below drop with it (the UIM
    blades 3 % soft: 4.85 mm). The stiffness error effect is the design changed (the
    preload kept: the tip where it was designed)."""
    return Parameter("stiffness", tuple((f"springs.{n}.{q}", 1.0) for n in blades for q in ("stiffness", "preload")),
                     True, 1e-3, "", lower=POSITIVE)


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
    tilt = tuple(Parameter(f"tilt {k}", tuple((f"{key}.direction.{a}", norm * w[i]) for i, a in enumerate(XYZ)
                                              if abs(w[i]) > 1e-12), False, 1e-2, "rad")
                 for k, w in (("1", u), ("2", v)))
    out = [Effect(f"{kind} gain error of {name}", f"{kind}_gain",
                  (Parameter("gain", ((f"{key}.gain", 1.0),), True, 1e-3, ""),)),
           Effect(f"{kind} orientation error of {name}", f"{kind}_orientation", tilt),
           Effect(f"unmodelled pole (lag) in the {kind} chain of {name}", f"{kind}_lag",
                  (Parameter("time constant", ((f"{key}.time_constant", 1.0),), False, 1e-4, "s", lower=0.0),))]
    if section == "sensors":
        out.append(Effect(f"{kind} position error of {name}", f"{kind}_position", tuple(
            Parameter(f"d{a}", ((f"{key}.position.{a}", 1.0),), False, 1e-3, "m") for a in XYZ)))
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
    return Effect(f"{RESONANCE} {frequency_hz:.3g} Hz on {stage}", "resonance",
                  (Parameter("mass fraction", (), True, 1e-3, "", lower=0.0),
                   Parameter("frequency", (), True, 1e-2, "", prior=0.3)),     # the grid's spacing
                  Resonator(stage, frequency_hz))


def find_effects(library: Sequence[Effect], names: Sequence[str]) -> list[Effect]:
    """Effects of ``library`` (from :func:`candidate_effects`) by name: exact, or a
    unique part of a name."""
    chosen = []
    for name in names:
        exact = [e for e in library if e.name == name]
        partial = exact or [e for e in library if name.lower() in e.name.lower()]
        if len(partial) != 1:
            options = "; ".join(e.name for e in partial[:8]) or "none"
            raise WorkbenchError(f"effect {name!r} matches {len(partial)} candidates ({options})", key="effect",
                                 expected="one effect named exactly (idwb diagnose lists them)")
        chosen.append(partial[0])
    return chosen


def effect_targets(effect: Effect) -> list[str]:
    """The addresses an effect changes, sorted: what identifies it in a model's history
    when its name no longer does."""
    return sorted({address for p in effect.parameters for address, _ in p.targets})


def earlier_effects(model: Model, library: Sequence[Effect]) -> tuple[Effect, ...]:
    """The effects earlier fits added (from the model's history), but not their
    resonators: those are in the model now as stages and springs of their own (and
    the measured mode they explain has its partner, so the library has them no more).

    Each is found by its name, or else by the addresses it changes (the history's
    ``targets``): a fit can change what the library calls an effect. An asymmetry of
    one of two identical blades makes them two groups of one, so "asymmetry: blade3_ny
    stiffer than its 1 siblings" is then "stiffness error of blade3_ny", with the same
    address. One the model no longer has (its springs edited away) is left out."""
    found: dict[str, Effect] = {}
    by_name = {e.name: e for e in library}
    for step in model.history:
        names = step.get("effects", [])
        targets = step.get("targets", [None] * len(names))
        for name, addresses in zip(names, targets):
            if name.startswith(RESONANCE):
                continue
            effect = by_name.get(name) or next(
                (e for e in library if addresses and e.kind != "resonance" and effect_targets(e) == sorted(addresses)),
                None)
            if effect is not None:
                found.setdefault(effect.name, effect)
    return tuple(found.values())
