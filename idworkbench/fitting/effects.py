"""The library of physical effects a model may be missing, generated from the model.

An :class:`Effect` is a name a scientist recognizes ("centre-of-mass offset of top")
and its :class:`Parameter` s, each changing one or more model addresses.
:func:`candidate_effects` makes, from the model's own elements: a centre-of-mass
offset, mass and inertia errors and tilted principal axes of each stage; stiffness
errors of each group of nominally identical springs and asymmetries within it, single
stiffness components (axial, shear, rotational) of general springs, wire
length and break-off height errors, extra loss; gain, orientation, position errors
and unmodelled lags of each sensor and actuator; unmodelled resonances (an extra
mass on a spring) on each stage; and for
each measurement chain an unknown delay, a lag, a stage of one zero and one pole,
narrow resonances (one more at each place a measured mode has no partner, as many as
the data show), crosstalk into another channel (flat or inductive), a calibrated
readout's actuation error and, where stated uncertain, its gain (the delays and gains
are refitted with every candidate: :func:`nuisances`). Every parameter has a prior width (PRIOR_WIDTH) that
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
from ..model.elements import DESIGN, DOF6, INERTIA, RPY, XYZ, Blade, GeneralSpring, Resonance, Stage, Wire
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
ROOTS = "unmodelled zero and pole in chain"    # how a chain's added stage begins
STAGE_MOVED = "zero and pole of the stage of chain"   # ... and its refit, once the model has it
CHAIN_RESONANCE = "unmodelled resonance in chain"
RESONANCE_MOVED = "chain resonance"
CHAIN_RESONANCE_PRIOR = {True: 0.05, False: 1.5}    # ln-widths of a chain resonance's frequencies (a measured
                          # mode's place: 5 %) and of its Q factors
CHAIN_RESONANCE_Q = 30.0  # where a chain resonance's Q factors start
NARROW = 5.0              # ... and the lowest they may reach: a broad bump is no narrow resonance (at Q 0.2 one
                          # had stood in for the real ETMX file's delay, at Q 2 for a smooth shape of its readout)
LEAK_PRIOR = 0.01         # a chain's crosstalk into another stage's drive: plausible to 3 %
INDUCTIVE_RATIO_PRIOR = 1.0   # an inductive crosstalk's band centre / its L/R corner, starting at 1: plausible to
                          # a corner at a quarter of the centre (below that the leak is flat in the band: the
                          # flat crosstalk), and at any corner above it (a coil's L/R corner is often kHz)
SHARPEST_RATIO = 1e-6     # ... and the least of that ratio (a corner a million times the centre: no corner)
CALIBRATION_PRIOR = 0.1   # a calibration's actuation model: plausible to 30 % off (beside the model's own
                          # error, a loop measured at another time than the data)
DELAY_PRIOR = 3.3e-3      # s: a chain's unknown delay is plausible to PLAUSIBLE widths, 10 ms
ROOT_PRIOR = 1.15         # ln-frequency width of a chain's added zero and pole: within the decade
                          # (a factor sqrt(10)) around where they start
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
    structure: Structure | None = field(default=None, compare=False, repr=False)   # how apply() changes the model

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
        f = _band(data)
        resonances_hz = () if f is None or not resonance_grid else np.geomspace(f.min() * 1.2, f.max() / 1.2,
                                                                                resonance_grid)
    measured = sorted({float(x) for x in resonances_hz})
    places: list[float] = []
    for fr in measured:
        if not places or fr > places[-1] * (1 + RESONANCE_PLACES):
            places.append(fr)
    for name in free:
        effects.extend(_resonance_effect(name, fr) for fr in places)
    seen = _alike_chains(model, data)
    for name in model.chains:       # a chain's narrow resonances at every measured one: two 0.5 % apart are two
        effects.extend(_chain_effects(name, model, _band(data), measured, new=name not in seen))
    return effects


def _alike_chains(model: Model, data: TransferData | None) -> set[str]:
    """The chains that every measured channel through them also passes through an
    earlier chain (a drive's and a readout's, with one transfer function between them):
    a lag, a stage or a resonance in one is the same in the other, so the library
    offers each such element once, in the earlier chain."""
    if data is None:
        return set()
    usable = data.usable.any(axis=0)          # [output, input]
    carried = {}
    for name in model.chains:
        rows = [k for k, o in enumerate(data.outputs) if o == name]
        cols = [k for k, i in enumerate(data.inputs) if i == name]
        mask = np.zeros_like(usable)
        mask[rows, :] = True
        mask[:, cols] = True
        carried[name] = frozenset(zip(*np.nonzero(mask & usable)))
    alike, earlier = set(), []
    for name, channels in carried.items():
        if channels and any(carried[e] == channels for e in earlier):
            alike.add(name)
        earlier.append(name)
    return alike


def _band(data: TransferData | None) -> np.ndarray | None:
    """The frequencies (Hz) the data measured: a DTT file records 16000 lines of which
    a swept band of 1000 is measured."""
    if data is None:
        return None
    f = data.frequency_hz[data.usable.any(axis=(1, 2))]
    return f if f.size else None


def _chain_effects(name: str, model: Model, freq_hz: np.ndarray | None, places: Sequence[float],
                   new: bool = True) -> list[Effect]:
    """What a measurement chain may hide: an unknown delay (the front end's, a
    calibration's), a lag, a zero and a pole (a coil driver's or whitening stage not
    modelled) near each of three places around the band, a gain where the chain
    states it as uncertain, within that, crosstalk into another stage's signal (flat,
    or inductive), a narrow resonance at each resonance place where the chain has
    none, and, for a calibrated readout, the calibration's actuation error. Not
    ``new``: no new lag, stage or resonance (an earlier chain's are the same to the data)."""
    key = f"chains.{name}"
    chain = model.chains[name]
    delay, lag = (float(model.get(f"{key}.{f}")) for f in ("delay", "time_constant"))
    out = [Effect(f"unknown delay in chain {name}", "chain_delay", (
               Parameter("delay", ((f"{key}.delay", 1.0),), False, 1e-4, "s", lower=-delay, prior=DELAY_PRIOR),))]
    if new or lag:
        out.append(Effect(f"unmodelled pole (lag) in chain {name}", "chain_lag", (
            Parameter("time constant", ((f"{key}.time_constant", 1.0),), False, 1e-4, "s", lower=-lag),)))
    uncertainty = float(model.get(f"{key}.gain_uncertainty"))
    if uncertainty > 0:
        out.append(Effect(f"gain error of chain {name}", "chain_gain", (
            Parameter("gain", ((f"{key}.gain", 1.0),), True, 1e-3, "", lower=POSITIVE, prior=uncertainty),)))
    centre = None if freq_hz is None or not len(freq_hz) else float(np.sqrt(np.min(freq_hz) * np.max(freq_hz)))
    out += _leak_effects(name, model, centre)
    out += _resonance_effects(name, model, places if new else ())
    if chain.loop is not None and chain.loop_calibrated:
        error = float(model.get(f"{key}.calibration_actuation_error"))
        out.append(Effect(f"actuation error of the calibration of chain {name}", "chain_calibration", (
            Parameter("actuation error", ((f"{key}.calibration_actuation_error", 1.0),), False, 1e-3, "",
                      lower=POSITIVE - error, prior=CALIBRATION_PRIOR),
            Parameter("actuation delay", ((f"{key}.calibration_actuation_delay", 1.0),), False, 1e-5, "s",
                      prior=DELAY_PRIOR))))
    if float(model.get(f"{key}.stage_zero_hz")) > 0:
        out.append(Effect(f"{STAGE_MOVED} {name}", "chain_stage", tuple(
            Parameter(what, ((f"{key}.stage_{what}_hz", 1.0),), True, 1e-2, "", lower=POSITIVE, prior=ROOT_PRIOR)
            for what in ("zero", "pole"))))
    elif new and freq_hz is not None and len(freq_hz):
        low, high = float(np.min(freq_hz)), float(np.max(freq_hz))
        for place in (low / np.sqrt(10), np.sqrt(low * high), high * np.sqrt(10)):
            out.append(Effect(f"{ROOTS} {name} near {place:.3g} Hz", "chain_roots", (
                Parameter("zero", (), True, 1e-2, "", prior=ROOT_PRIOR),
                Parameter("pole", (), True, 1e-2, "", prior=ROOT_PRIOR)), ChainRoots(name, place)))
    return out


def _leak_effects(name: str, model: Model, centre: float | None) -> list[Effect]:
    """Crosstalk of a chain into another signal: flat, or inductive (its share at the
    band's centre ``centre`` Hz and the ratio of that centre to its corner); once the
    chain has one, that one refitted from where it is."""
    chain = model.chains[name]
    key = f"chains.{name}"
    size = Parameter("crosstalk", ((f"{key}.leak_gain", 1.0),), False, 1e-4, "", prior=LEAK_PRIOR)
    out = []
    for target in _leak_targets(model, chain):
        if chain.leak_signal == target and not float(model.get(f"{key}.leak_corner_hz")) > 0:
            out.append(Effect(f"crosstalk of chain {name} into {target}", "chain_leak", (size,)))
            continue
        if chain.leak_signal != target:
            out.append(Effect(f"crosstalk of chain {name} into {target}", "chain_leak", (size,),
                              ChainLeak(name, target)))
        if centre is None:
            continue
        start = (0.0, 1.0)                     # no share, the corner at the centre: the screening's first-order
                                               # view of it then has a corner's shape (at no corner, none of the
                                               # real ETMX file's ranked it within reach)
        if chain.leak_signal == target:        # refit the inductive one the chain has, from where it is
            ratio = centre / float(model.get(f"{key}.leak_corner_hz"))
            start = (float(model.get(f"{key}.leak_gain")) * ratio, ratio)
        out.append(Effect(f"inductive crosstalk of chain {name} into {target}", "chain_leak", (
            dataclasses.replace(size, name="crosstalk at the band's centre", targets=()),
            Parameter("centre / corner", (), False, 1e-2, "", lower=-start[1], prior=INDUCTIVE_RATIO_PRIOR)),
            ChainLeak(name, target, centre, start)))
    return out


def _resonance_effects(name: str, model: Model, places: Sequence[float]) -> list[Effect]:
    """The chain's resonances refitted where they are, and a new narrow one at each
    resonance place outside their peaks (within half a peak's width of its centre)."""
    out = []
    have = {r: res for r, res in model.resonances.items() if res.chain == name}
    for rname in have:
        key = f"resonances.{rname}"
        lowest_q = {q: NARROW / float(model.get(f"{key}.{q}")) - 1 for q in ("q", "antiresonance_q")}
        out.append(Effect(f"{RESONANCE_MOVED} {rname} of chain {name}", "chain_resonance", tuple(
            Parameter(what, ((f"{key}.{what}", 1.0),), True, 1e-3 if what.endswith("hz") else 1e-2, "",
                      lower=lowest_q.get(what, POSITIVE), prior=CHAIN_RESONANCE_PRIOR[what.endswith("hz")])
            for what in ("frequency_hz", "antiresonance_hz", "q", "antiresonance_q"))))
    peaks = [(float(model.get(f"resonances.{r}.frequency_hz")), float(model.get(f"resonances.{r}.q"))) for r in have]
    for place in places:
        element = resonance_name(name, place)
        if element in model.resonances or any(abs(place - f) < f / (2 * q) for f, q in peaks):
            continue
        out.append(Effect(f"{CHAIN_RESONANCE} {name} near {place:.3g} Hz", "chain_resonance", tuple(
            Parameter(what, (), True, 1e-3 if what.startswith("f") else 1e-2, "",
                      lower=-np.inf if what.startswith("f") else float(np.log(NARROW / CHAIN_RESONANCE_Q)),
                      prior=CHAIN_RESONANCE_PRIOR[what.startswith("f")])
            for what in ("f resonance", "f antiresonance", "Q resonance", "Q antiresonance")),
            NewChainResonance(name, place, element)))
    return out


def resonance_name(chain: str, place_hz: float) -> str:
    """The name a chain resonance found near ``place_hz`` takes in the model:
    ``l1_exc_91p8hz`` (an address has no dots in its names)."""
    return f"{chain}_{place_hz:.3g}hz".replace(".", "p")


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

    def where(self, theta: np.ndarray) -> str:
        # the name gives the place the search started from; say where it went
        return f"fitted at {self.frequency_hz * (1 + float(theta[1])):.3g} Hz"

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
class ChainRoots:
    """A stage of one real zero and one real pole added to a chain that has none,
    both starting at ``frequency_hz``, where they cancel: theta = (ln(zero / f0),
    ln(pole / f0)). A coil driver's or a whitening board's stage is such a pair. Once
    the model has it, its two frequencies are addresses that later fits refit."""

    chain: str
    frequency_hz: float

    def roots_hz(self, theta: np.ndarray) -> tuple[float, float]:
        return tuple(float(self.frequency_hz * np.exp(np.clip(t, -20, 20))) for t in theta[:2])

    def where(self, theta: np.ndarray) -> str:
        zero, pole = self.roots_hz(theta)
        return f"zero at {zero:.3g} Hz, pole at {pole:.3g} Hz"

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        zero, pole = self.roots_hz(theta)
        key = f"chains.{self.chain}"
        return m.with_values({f"{key}.stage_zero_hz": zero, f"{key}.stage_pole_hz": pole})


def _leak_targets(model: Model, chain) -> list[str]:
    """Where a chain's signal may leak: the chain's own leak once it has one; else, for
    an actuator or a sensor the model's others, for a stage's force (``uim_x_force``,
    a drive standing for its coils) the same force on every other free stage.
    Crosstalk is between channels of electronics: a readout of a stage's motion
    (``tst_x``, an interferometer's) has none (on the real ETMX file, "the readout
    reads the UIM's motion" had been offered, and taken)."""
    if chain.leak_signal is not None:
        return [chain.leak_signal]
    signal = chain.signal
    for group in (model.actuators, model.sensors):
        if signal in group:
            return [n for n in group if n != signal]
    free = [n for n, s in model.stages.items() if not s.fixed]
    for stage in free:
        if signal.startswith(f"{stage}_") and signal.endswith("_force"):
            rest = signal[len(stage):]
            return [f"{other}{rest}" for other in free if other != stage]
    return []


@dataclass(frozen=True)
class ChainLeak:
    """A chain's signal leaking into another model signal (a coil driver's crosstalk
    into another stage's drive). Flat (``centre_hz`` 0): theta[0] is the share.
    Inductive: a mutual inductance into a circuit whose L/R corner is commonly far
    above a suspension's band, so the share rises with frequency from the start and a
    corner is what the data must show: theta = (the share at ``centre_hz`` were there
    no corner, centre_hz / corner), each added to ``start`` (where a refit starts)."""

    chain: str
    target: str
    centre_hz: float = 0.0
    start: tuple[float, float] = (0.0, 0.0)

    def values(self, theta: np.ndarray) -> tuple[float, float]:
        """Share and corner (Hz; 0 for a flat leak) at theta."""
        if not self.centre_hz:
            return float(theta[0]), 0.0
        share = self.start[0] + float(theta[0])
        ratio = max(self.start[1] + float(theta[1]), SHARPEST_RATIO)
        return share / ratio, self.centre_hz / ratio

    def where(self, theta: np.ndarray) -> str:
        gain, corner = self.values(theta)
        if not corner:
            return f"share {gain:.3g}"
        return f"share {gain * self.centre_hz / corner:.3g} at {self.centre_hz:.3g} Hz, corner {corner:.3g} Hz"

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        gain, corner = self.values(theta)
        chain = dataclasses.replace(m.chains[self.chain], leak_signal=self.target, leak_gain=gain,
                                    leak_corner_hz=corner)
        return dataclasses.replace(m, chains={**m.chains, self.chain: chain})


@dataclass(frozen=True)
class NewChainResonance:
    """A narrow resonance added to a chain (a resonant mount, a cable): a pole pair
    and the zero pair beside it, starting together at ``frequency_hz`` with Q
    CHAIN_RESONANCE_Q, where they cancel; theta = ln-offsets of the two frequencies
    and of the two Q factors. It enters the model as ``[resonances.<element>]``."""

    chain: str
    frequency_hz: float
    element: str

    def values(self, theta: np.ndarray) -> tuple[float, ...]:
        x = np.exp(np.clip(np.asarray(theta[:4], dtype=float), -20, 20))
        return (self.frequency_hz * x[0], self.frequency_hz * x[1], CHAIN_RESONANCE_Q * x[2], CHAIN_RESONANCE_Q * x[3])

    def where(self, theta: np.ndarray) -> str:
        fp, fz, qp, qz = self.values(theta)
        return f"resonance {fp:.4g} Hz Q {qp:.3g}, antiresonance {fz:.4g} Hz Q {qz:.3g}"

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        fp, fz, qp, qz = (float(v) for v in self.values(theta))
        resonance = Resonance(self.chain, fp, qp, fz, qz)
        return dataclasses.replace(m, resonances={**m.resonances, self.element: resonance})


@dataclass(frozen=True)
class Joint:
    """Several effects applied in turn, their parameters one after the other: a
    candidate refitted together with the effects an earlier step already added."""

    effects: tuple[Effect, ...]

    def _parts(self, theta: np.ndarray) -> list[np.ndarray]:
        return np.split(np.asarray(theta, dtype=float), np.cumsum([len(e.parameters) for e in self.effects])[:-1])

    def where(self, theta: np.ndarray) -> str:
        return "; ".join(e.structure.where(part) for e, part in zip(self.effects, self._parts(theta))
                         if hasattr(e.structure, "where"))

    def __call__(self, m: Model, theta: np.ndarray) -> Model:
        for effect, part in zip(self.effects, self._parts(theta)):
            m = effect.apply(m, part)
        return m


Structure = Resonator | Rebalanced | ChainRoots | ChainLeak | NewChainResonance | Joint
"""An effect that changes a model otherwise than by adding to its values."""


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


NUISANCE_KINDS = ("chain_delay", "chain_gain")


def nuisances(library: Sequence[Effect]) -> tuple[Effect, ...]:
    """The chains' delays and stated-uncertain gains: refitted with every candidate
    (as a comparison fits a free gain), for a real measurement's chain has a delay
    that turns the phase of every effect the diagnosis tries (4 ms on the real ETMX
    file: 130 degrees across its band), so that no effect fits alone."""
    return tuple(e for e in library if e.kind in NUISANCE_KINDS)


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
                continue         # in the model now as elements of their own
            if name.startswith(ROOTS):         # in the chain now: refit where it is
                name = f"{STAGE_MOVED} {name[len(ROOTS):].split(' near ')[0].strip()}"
            elif name.startswith(CHAIN_RESONANCE):     # a resonance of its own now: refit where it is
                chain, _, place = name[len(CHAIN_RESONANCE):].strip().partition(" near ")
                name = f"{RESONANCE_MOVED} {resonance_name(chain, float(place.split()[0]))} of chain {chain}"
            effect = by_name.get(name) or next(
                (e for e in library if addresses and e.kind != "resonance" and effect_targets(e) == sorted(addresses)),
                None)
            if effect is not None:
                found.setdefault(effect.name, effect)
    return tuple(found.values())
