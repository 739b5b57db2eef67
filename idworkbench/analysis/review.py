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
    designed_blends = ["bsc_optimal", "bsc_corrected"]   # optional: the same design with its
                                          # blends designed (and its sensors corrected)
    blend_targets = ["stage1_x", "quad_tst_x"]   # whose rms they are compared by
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
from ..errors import ModelError
from ..limits import read_toml
from ..model.modelfile import load_model
from ..system.margins import Margins, drives_to_sensor, laws_as_controller, loop_margins
from ..system.signals import System, build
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
    designed_blends: tuple[str, ...] = ()    # models: built-in names or paths relative to the review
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
    designed = tuple(str(path.parent / d) if "/" in d else d for d in _names(
        data, "designed_blends", source, "model names", '["bsc_optimal", "bsc_corrected"]'))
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
    designed (one or more models): the rms of each target over the band (m or rad) and
    the margins of the loops the review asks that read a blend whose filters differ."""

    designed_models: tuple[str, ...]
    band_hz: tuple[float, float]
    rms: dict[str, tuple[float, ...]]            # target -> (hand-set, each designed model)
    margins: dict[str, tuple[Margins, ...]]      # loop -> (hand-set, each designed model)
    budgets: dict[str, tuple[Budget, ...]] = dataclasses.field(default_factory=dict)   # target -> the same

    def plot(self, path: str | Path | None = None):
        """Each target's total ASD over the band, hand-set and designed, on shared axes
        (log-log, the rms in the legend)."""
        from ..plots import figure
        fig, axes = figure(len(self.budgets), height=2.8)
        for ax, (target, budgets) in zip(axes, self.budgets.items()):
            for k, (name, budget) in enumerate(zip(("hand-set",) + self.designed_models, budgets)):
                ax.loglog(budget.freq_hz, budget.total, "k" if k == 0 else f"C{k - 1}",
                          label=f"{name}: {budget.cumulative_rms[0]:.3g} {budget.unit} rms")
            ax.set_ylabel(f"{target} ASD ({budgets[0].unit}/rtHz)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize="small")
        axes[-1].set_xlabel("frequency (Hz)")
        axes[0].set_title("blends hand-set and designed: the same budget's sources")
        if path is not None:
            fig.savefig(path, dpi=130)
        return fig

    def __str__(self) -> str:
        lo, hi = self.band_hz
        lines = [f"blends hand-set and designed ({', '.join(self.designed_models)}), rms {lo:g}-{hi:g} Hz:"]
        for target, (hand_set, *designed) in self.rms.items():
            lines.append(f"  {target}: {hand_set:.3g} hand-set; " + "; ".join(
                f"{value:.3g} {model} ({hand_set / value:.3g} x lower)" if value > 0 else f"{value:.3g} {model}"
                for model, value in zip(self.designed_models, designed)))
        if self.margins:
            columns = list(zip(*self.margins.values()))
            least = [min(m.phase_margin_deg for m in column) for column in columns]
            stable = [all(m.stable for m in column) for column in columns]
            lines.append(f"  loops reading the blends ({', '.join(self.margins)}): least phase margin "
                         + ", ".join(f"{p:.3g} deg {name}" for p, name in zip(least, ("hand-set",) + self.designed_models))
                         + "; all stable: " + ", ".join(f"{ok} {name}" for ok, name in
                                                        zip(stable, ("hand-set",) + self.designed_models)))
        return "\n".join(lines)

    def to_dict(self) -> dict:
        names = ("hand_set",) + self.designed_models
        return {"designed_models": list(self.designed_models), "band_hz": list(self.band_hz),
                "rms": {t: dict(zip(names, values)) for t, values in self.rms.items()},
                "margins": {n: dict(zip(names, (m.to_dict() for m in ms))) for n, ms in self.margins.items()}}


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
    blends = _blend_comparison(system, spec) if spec.designed_blends else None
    return DesignReview(system.model.name, system.closed_loop().nstates, len(system.mechanics.dofs),
                        (float(modes.frequency_hz[least]), float(modes.damping_ratio[least])),
                        not unstable.any(), spec.ground, budget_spec.target, spec.isolation_hz,
                        float(closed), float(opened), budget, global_loop, reachability(system), blends)


def _blend_comparison(system: System, spec: ReviewSpec) -> BlendComparison:
    """The design beside each of ``spec.designed_blends``: each target's rms over the
    band under the budget's sources (read anew for each model, which may have sensors
    of its own: a sensor correction's ground seismometers), and the margins of the loops
    of ``spec.blend_loops`` that read a blend whose filters differ from the design's."""
    systems = [system] + [build(load_model(name)) for name in spec.designed_blends]
    read = [read_budget_spec(spec.budget, s) for s in systems]
    budgets = {target: tuple(compute_budget(s, dataclasses.replace(b, target=target, band_hz=spec.blend_band_hz,
                                                                   requirement=None))
                             for s, b in zip(systems, read)) for target in spec.blend_targets}
    rms = {target: tuple(float(b.cumulative_rms[0]) for b in pair) for target, pair in budgets.items()}
    # by their text: evaluated vector fields are arrays, which == does not compare
    changed = {n for s in systems[1:] for n, bl in s.blends.items()
               if n not in system.blends or repr(bl) != repr(system.blends[n])}
    margins = {}
    for name, loop in system.loops.items():
        if (loop.input not in changed or not all(name in s.loops for s in systems)
                or not any(fnmatchcase(name, p) for p in spec.blend_loops)):
            continue
        margins[name] = tuple(
            loop_margins(drives_to_sensor(s.closed_loop(open=[name]), [s.loops[name].output], s.loops[name].input),
                         laws_as_controller([s.loops[name]]), (1e-3, 1e3))
            for s in systems)
    return BlendComparison(tuple(s.model.name for s in systems[1:]), spec.blend_band_hz, rms, margins, budgets)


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
