"""The design review of a reference design: the seed's six questions for one model.

The seed (section 3) asks of a reference design: 1) the dynamics of every degree of
freedom; 2) the isolation loops of the platform; 3) the suspension's dynamics with its
local damping and their effect on performance; 4) the couplings of ground, sensor and
actuator noise into test-mass motion, showing whether the requirement is met; 5) the
global position feedback and the rms test-mass position; 6) that every state is
observable and controllable. :func:`review_design` answers them from a model, a
noise budget and a review specification (TOML)::

    budget = "bsc_reference"              # a built-in budget name, or a path relative to this file
    ground = "ground_x"                   # the ground input of the isolation figure
    isolation_hz = 10.0                   # Hz, where isolation and the requirement are quoted
    platform_loops = ["loop1_*", "loop2_*"]   # the platform's isolation loops (opened for
                                          # "without the platform loops"); shell patterns
    global_sensor = "tm_length"           # optional: the global readout; every loop reading
                                          # it is one loop (margins, rms drive per stage)
    designed_blends = "bsc_optimal"       # optional: the same design with its blends designed
    blend_targets = ["stage1_x", "quad_tst_x"]   # whose rms the two are compared by
    blend_band_hz = [0.1, 10.0]           # Hz, the band of that rms
    blend_loops = ["loop1_h1"]            # loops reading a designed blend whose margins are
                                          # compared (4 s each on bsc_reference: not all by default)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np

from .. import builtin
from ..errors import ModelError, read_toml
from ..model.modelfile import load_model
from ..system.signals import System, build
from ..system.margins import Margins, drives_to_sensor, laws_as_controller, loop_margins
from .budget import Budget, BudgetSpec, _rms, builtin_budget, compute_budget, read_budget_spec
from .observability import Reachability, reachability

REVIEW_KEYS = {"budget", "ground", "isolation_hz", "platform_loops", "global_sensor", "designed_blends",
               "blend_targets", "blend_band_hz", "blend_loops"}


@dataclass(frozen=True)
class ReviewSpec:
    budget: Path
    ground: str
    isolation_hz: float
    platform_loops: tuple[str, ...]
    global_sensor: str | None = None
    designed_blends: str | None = None      # a model: built-in name or path relative to the review
    blend_targets: tuple[str, ...] = ()
    blend_band_hz: tuple[float, float] = (0.1, 10.0)
    blend_loops: tuple[str, ...] = ()
    source_file: str = "<review>"


def read_review_spec(path: str | Path) -> ReviewSpec:
    """A review specification (the module docstring), checked key by key."""
    path = Path(path)
    source = str(path)
    data = read_toml(path, "review")
    unknown = set(data) - REVIEW_KEYS
    if unknown:
        raise ModelError(f"unknown key(s) {', '.join(sorted(unknown))}", file=source,
                         expected=", ".join(sorted(REVIEW_KEYS)))
    for key in ("budget", "ground"):
        if not isinstance(data.get(key), str):
            raise ModelError("missing or not a name", file=source, key=key, expected=f'{key} = "..."')
    try:
        budget = builtin_budget(data["budget"]) if "/" not in data["budget"] else None
        budget = budget or path.parent / data["budget"]
        found = budget.is_file()
    except (OSError, ValueError):             # a name no file system takes (too long, a NUL in it)
        found = False
    if not found:
        raise ModelError(f"no budget {data['budget']!r}", file=source, key="budget",
                         expected="a built-in budget name or a path relative to this file")
    loops = _names(data, "platform_loops", source, "loop names or patterns", '["loop1_*", ...]')
    hz = data.get("isolation_hz", 10.0)
    if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not hz > 0:
        raise ModelError(f"{hz!r} is not a frequency", file=source, key="isolation_hz", expected="Hz > 0")
    sensor = data.get("global_sensor")
    if sensor is not None and not isinstance(sensor, str):
        raise ModelError("not a name", file=source, key="global_sensor", expected='"tm_length"')
    designed = data.get("designed_blends")
    if designed is not None and not isinstance(designed, str):
        raise ModelError("not a model name", file=source, key="designed_blends", expected='"bsc_optimal"')
    if designed is not None and "/" in designed:
        designed = str(path.parent / designed)
    targets = _names(data, "blend_targets", source, "output names", '["stage1_x", "quad_tst_x"]')
    band = data.get("blend_band_hz", [0.1, 10.0])
    if not (isinstance(band, list) and len(band) == 2 and all(isinstance(b, (int, float)) and not isinstance(b, bool)
                                                              for b in band) and 0 < band[0] < band[1]):
        raise ModelError(f"blend_band_hz = {str(band)[:40]}", file=source, key="blend_band_hz",
                         expected="[low, high] in Hz, 0 < low < high")
    blend_loops = _names(data, "blend_loops", source, "loop names or patterns", '["loop1_h1", ...]')
    return ReviewSpec(budget, data["ground"], float(hz), loops, sensor, designed, targets,
                      (float(band[0]), float(band[1])), blend_loops, source)


def _names(data: dict, key: str, source: str, what: str, example: str) -> tuple[str, ...]:
    """An optional list of names (empty when absent), or a clear error."""
    names = data.get(key, [])
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise ModelError(f"not a list of {what}", file=source, key=key, expected=example)
    return tuple(names)


def builtin_review(model_name: str) -> Path | None:
    return builtin.path("reviews", model_name)


@dataclass(frozen=True)
class GlobalLoop:
    """The global readout's loop: its margins and the drive each stage needs."""

    sensor: str
    laws: list[str]
    margins: Margins
    drive_rms: dict[str, float]        # actuator drive -> rms over the budget's band (drive unit)
    drive_unit: dict[str, str]

    def __str__(self) -> str:
        drives = ", ".join(f"{d} {v:.3g} {self.drive_unit[d]}" for d, v in self.drive_rms.items())
        return f"global loop from {self.sensor} ({', '.join(self.laws)}): {self.margins}; rms drive {drives}"


@dataclass(frozen=True)
class BlendComparison:
    """The design with its hand-set blends beside the same design with its blends
    designed: the rms of each target over the band (m or rad) and the margins of every
    loop that reads a blend whose filters differ."""

    designed_model: str
    band_hz: tuple[float, float]
    rms: dict[str, tuple[float, float]]            # target -> (hand-set, designed)
    margins: dict[str, tuple[Margins, Margins]]    # loop -> (hand-set, designed), those the review asks

    def __str__(self) -> str:
        lo, hi = self.band_hz
        lines = [f"blends hand-set and designed ({self.designed_model}), rms {lo:g}-{hi:g} Hz:"]
        lines += [f"  {t}: {a:.3g} hand-set, {b:.3g} designed ({a / b:.3g} x lower)" if b > 0 else
                  f"  {t}: {a:.3g} hand-set, {b:.3g} designed" for t, (a, b) in self.rms.items()]
        worst = lambda i: min(self.margins.values(), key=lambda m: m[i].phase_margin_deg)[i]
        if self.margins:
            lines.append(f"  loops reading the blends ({', '.join(self.margins)}): least phase margin "
                         f"{worst(0).phase_margin_deg:.3g} deg hand-set, {worst(1).phase_margin_deg:.3g} deg designed; "
                         f"all stable: {all(a.stable for a, _ in self.margins.values())} hand-set, "
                         f"{all(b.stable for _, b in self.margins.values())} designed")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"designed_model": self.designed_model, "band_hz": list(self.band_hz),
                "rms": {t: {"hand_set": a, "designed": b} for t, (a, b) in self.rms.items()},
                "margins": {n: {"hand_set": a.to_dict(), "designed": b.to_dict()}
                            for n, (a, b) in self.margins.items()}}


@dataclass(frozen=True)
class DesignReview:
    model: str
    states: int                     # closed loop, filters included
    mechanical_modes: int
    least_damped: tuple[float, float]    # (Hz, damping ratio) of the least damped closed-loop mode
    stable: bool
    ground: str
    target: str
    isolation_hz: float
    isolation: float                # |ground -> target| at isolation_hz, every loop closed
    isolation_open: float           # the same with the platform loops open
    budget: Budget
    global_loop: GlobalLoop | None
    reach: Reachability
    blends: BlendComparison | None = None

    def requirement_sentence(self) -> str:
        return self.budget.requirement_sentence(self.isolation_hz)

    def headline(self) -> str:
        lines = [f"{self.model}: {self.states} states, {self.mechanical_modes} mechanical modes, closed loop "
                 + ("stable" if self.stable else "UNSTABLE")
                 + f" (least damped {self.least_damped[0]:.3g} Hz, damping {self.least_damped[1]:.2g})",
                 f"isolation {self.ground} -> {self.target} at {self.isolation_hz:g} Hz: {self.isolation:.2g} "
                 f"(platform loops open: {self.isolation_open:.2g})",
                 f"rms {self.target} {self.budget.cumulative_rms[0]:.2g} {self.budget.unit} "
                 f"({self.budget.freq_hz[0]:g}-{self.budget.freq_hz[-1]:g} Hz); " + self.requirement_sentence()]
        if self.global_loop is not None:
            lines.append(str(self.global_loop))
        if self.blends is not None:
            lines.append(str(self.blends))
        answer = self.reach.answer().splitlines()
        lines += [answer[0]] + answer[1:4] + ([f"  ... and {len(answer) - 4} more"] if len(answer) > 4 else [])
        return "\n".join(lines)

    def __str__(self) -> str:
        return "\n".join([self.headline(), "", str(self.budget), "", self.reach.answer()])

    def to_dict(self) -> dict:
        g = self.global_loop
        return {"model": self.model, "states": self.states, "mechanical_modes": self.mechanical_modes,
                "stable": self.stable,
                "least_damped": {"frequency_hz": self.least_damped[0], "damping_ratio": self.least_damped[1]},
                "isolation": {"ground": self.ground, "target": self.target, "frequency_hz": self.isolation_hz,
                              "closed": self.isolation, "platform_loops_open": self.isolation_open},
                "budget": self.budget.to_dict(), "requirement": self.requirement_sentence(),
                "global_loop": None if g is None else {"sensor": g.sensor, "laws": g.laws,
                                                       "margins": g.margins.to_dict(), "drive_rms": g.drive_rms,
                                                       "drive_unit": g.drive_unit},
                "reachability": {"all_controllable_and_observable": self.reach.all_controllable_and_observable,
                                 "answer": self.reach.answer()},
                "blends": None if self.blends is None else self.blends.to_dict()}


def review_design(system: System, spec: ReviewSpec) -> DesignReview:
    """The design review of ``system`` (the module docstring)."""
    budget_spec = read_budget_spec(spec.budget, system)
    budget = compute_budget(system, budget_spec)
    loops = list(system.loops)
    platform = [n for n in loops if any(fnmatchcase(n, p) for p in spec.platform_loops)]
    if spec.platform_loops and not platform:
        raise ModelError(f"platform_loops {list(spec.platform_loops)} match no control law", file=spec.source_file,
                         key="platform_loops", expected="names or patterns of the model's loops")
    f = np.array([spec.isolation_hz])
    closed = abs(system.response(spec.ground, budget_spec.target, f)[0])
    opened = abs(system.response(spec.ground, budget_spec.target, f, open=platform)[0])
    modes = system.modes()
    unstable = ~np.asarray(modes.stable)
    physical = np.asarray(modes.frequency_hz) > 0
    least = int(np.argmin(np.where(physical, modes.damping_ratio, np.inf)))
    global_loop = _global_loop(system, spec, budget_spec) if spec.global_sensor else None
    blends = _blend_comparison(system, spec, budget_spec) if spec.designed_blends else None
    return DesignReview(system.model.name, system.closed_loop().nstates, len(system.mechanics.dofs),
                        (float(modes.frequency_hz[least]), float(modes.damping_ratio[least])),
                        not unstable.any(), spec.ground, budget_spec.target, spec.isolation_hz,
                        float(closed), float(opened), budget, global_loop, reachability(system), blends)


def _blend_comparison(system: System, spec: ReviewSpec, budget_spec: BudgetSpec) -> BlendComparison:
    """The design beside ``spec.designed_blends``: each target's rms over the band under
    the same budget's sources, and the margins of the loops of ``spec.blend_loops``
    that read a blend whose filters differ between the two."""
    designed = build(load_model(spec.designed_blends))
    rms = {}
    for target in spec.blend_targets:
        pair = []
        for s in (system, designed):
            b = compute_budget(s, dataclasses.replace(budget_spec, target=target, band_hz=spec.blend_band_hz,
                                                      requirement=None))
            pair.append(float(b.cumulative_rms[0]))
        rms[target] = tuple(pair)
    changed = {n for n, bl in designed.blends.items()
               if n not in system.blends or bl != system.blends[n]}
    margins = {}
    for name, loop in system.loops.items():
        if (loop.input not in changed or name not in designed.loops
                or not any(fnmatchcase(name, p) for p in spec.blend_loops)):
            continue
        margins[name] = tuple(
            loop_margins(drives_to_sensor(s.closed_loop(open=[name]), [loop.output], loop.input),
                         laws_as_controller([s.loops[name]]), (1e-3, 1e3))
            for s in (system, designed))
    return BlendComparison(designed.model.name, spec.blend_band_hz, rms, margins)


def _global_loop(system: System, spec: ReviewSpec, budget_spec: BudgetSpec) -> GlobalLoop:
    """Margins of every law reading the global sensor as one loop, and each drive's rms:
    the drive is the law's filter on the sensor signal, whose spectrum is the budget's
    sources seen at the sensor (its own noise included)."""
    laws = {n: loop for n, loop in system.loops.items() if loop.input == spec.global_sensor}
    if not laws:
        raise ModelError(f"no control law reads {spec.global_sensor!r}", file=spec.source_file,
                         key="global_sensor", expected="the input of the global loops")
    plant = drives_to_sensor(system.closed_loop(open=list(laws)), [loop.output for loop in laws.values()],
                             spec.global_sensor)
    margins = loop_margins(plant, laws_as_controller(list(laws.values())), (1e-3, 1e3))
    at_sensor = compute_budget(system, dataclasses.replace(budget_spec, target=spec.global_sensor, requirement=None))
    f = at_sensor.freq_hz
    drive_rms = {loop.output: float(_rms(f, abs(loop.gain * loop.filter.response(f)) * at_sensor.total)[0])
                 for loop in laws.values()}
    units = {x.name: x.unit for x in system.signals()[0]}
    return GlobalLoop(spec.global_sensor, list(laws), margins, drive_rms, {d: units.get(d, "") for d in drive_rms})
