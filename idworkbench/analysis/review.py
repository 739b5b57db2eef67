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
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np

from .. import builtin
from ..errors import ModelError, read_toml
from ..system.signals import System
from ..system.margins import Margins, drives_to_sensor, laws_as_controller, loop_margins
from .budget import Budget, BudgetSpec, _rms, builtin_budget, compute_budget, read_budget_spec
from .observability import Reachability, reachability

REVIEW_KEYS = {"budget", "ground", "isolation_hz", "platform_loops", "global_sensor"}


@dataclass(frozen=True)
class ReviewSpec:
    budget: Path
    ground: str
    isolation_hz: float
    platform_loops: tuple[str, ...]
    global_sensor: str | None = None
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
    loops = data.get("platform_loops", [])
    if not (isinstance(loops, list) and all(isinstance(p, str) for p in loops)):
        raise ModelError("not a list of loop names or patterns", file=source, key="platform_loops",
                         expected='["loop1_*", ...]')
    hz = data.get("isolation_hz", 10.0)
    if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not hz > 0:
        raise ModelError(f"{hz!r} is not a frequency", file=source, key="isolation_hz", expected="Hz > 0")
    sensor = data.get("global_sensor")
    if sensor is not None and not isinstance(sensor, str):
        raise ModelError("not a name", file=source, key="global_sensor", expected='"tm_length"')
    return ReviewSpec(budget, data["ground"], float(hz), tuple(loops), sensor, source)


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
                                 "answer": self.reach.answer()}}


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
    return DesignReview(system.model.name, system.closed_loop().nstates, len(system.mechanics.dofs),
                        (float(modes.frequency_hz[least]), float(modes.damping_ratio[least])),
                        not unstable.any(), spec.ground, budget_spec.target, spec.isolation_hz,
                        float(closed), float(opened), budget, global_loop, reachability(system))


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
