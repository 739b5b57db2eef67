"""Synthesis specifications as TOML files: which signals of a model are disturbances,
performance outputs, measurements and controls, with their weights.

::

    open = ["damp_L", "damp_P"]          # the model's control laws left open (default: all)
    measurements = ["m0_osem_L", "m0_osem_P"]
    controls = ["m0_drive_L", "m0_drive_P"]

    [disturbances]                       # name = gain, or a zpk filter (roots in Hz)
    structure_x = 1.0
    osem_F1_noise = { gain = 0.01 }

    [performance]
    tst_x = { gain = 1.0 }
    m0_drive_L = { gain = 0.01, zeros_hz = [10.0], poles_hz = [1000.0] }

    [synthesis]
    objective = "hinf"                   # hinf, h2 or mixed
    gamma_max = 2.0                      # for mixed
    max_states = 30                      # reduce larger parts first

    [robust]                             # optional: one controller for the nominal model
    "sensors.osem_LF.gain" = { relative = 0.2 }          # and each value moved by -+ delta
    "parameters.k_axial" = { absolute = 3e3 }            # (SI units of the value)
    "parameters.m_tst" = { relative = 0.05, rebalanced = true }   # the hardware balanced for it

A robust specification makes 2 p + 1 plants from p changes; their banks keep the
nominal model's matrices (the real-time system's), so a sensor's gain, position or
tilt error becomes a cross-coupling error, as in the seed's robust controllers.
A change is to the built hardware (wires cut and blades shaped for the nominal
design) unless it says ``rebalanced = true``: then the wires are re-cut and the
blades re-shaped for the changed value, as a suspension is balanced when it is hung.
That matters: the quad's test mass 5 % light, as built, leaves the PUM pitch with a
negative stiffness (a real pole at +1.7 1/s; the lowest pitch mode falls from 0.33 Hz
to zero at -3.5 %, in an independent model too), which no damping loop at the top
mass can be expected to hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from synthesis.design import MAX_STATES
from synthesis.errors import PlantError
from synthesis.plant import GeneralizedPlant, from_system

from .. import builtin
from ..errors import ModelError
from ..limits import FILTER_ORDER, read_toml
from ..model.filters import Filter
from ..model.model import Model
from ..physics.assembly import freeze_design
from ..system.signals import System, build

WEIGHT_KEYS = {"gain", "zeros_hz", "poles_hz", "resonant_zeros", "resonant_poles"}
SYNTHESIS_KEYS = {"objective", "gamma_max", "max_states"}


@dataclass(frozen=True)
class Change:
    """One uncertain model value: moved by -delta and +delta, relative to the nominal
    value (``relative``) or in its own SI units (``absolute``)."""

    address: str
    delta: float
    relative: bool
    rebalanced: bool = False

    def values(self, nominal: float) -> tuple[float, float]:
        step = self.delta * abs(nominal) if self.relative else self.delta
        return nominal - step, nominal + step


@dataclass(frozen=True)
class Spec:
    disturbances: dict[str, Filter]
    performance: dict[str, Filter]
    measurements: list[str]
    controls: list[str]
    open: list[str] | None = None           # None: every law of the model open
    objective: str = "hinf"
    gamma_max: float | None = None
    max_states: int = MAX_STATES
    robust: tuple[Change, ...] = ()
    source: str = field(default="<spec>", compare=False)

    def plant(self, system: System, name: str = "plant") -> GeneralizedPlant:
        """The weighted generalized plant around the model's (partly) closed loop."""
        laws = list(system.loops)
        opened = laws if self.open is None else self.open
        unknown = [n for n in opened if n not in laws]
        if unknown:
            raise ModelError(f"no control law named {', '.join(unknown)} in the model",
                             file=self.source, key="open", expected=f"among {', '.join(laws) or 'none'}")
        sys = system.closed_loop(open=opened)
        try:
            return from_system(sys, disturbances={k: w.statespace() for k, w in self.disturbances.items()},
                               performance={k: w.statespace() for k, w in self.performance.items()},
                               measurements=self.measurements, controls=self.controls, name=name)
        except PlantError as err:
            raise ModelError(str(err), file=self.source) from err

    def plants(self, model: Model) -> list[GeneralizedPlant]:
        """The nominal plant, then each change's plants at -delta and +delta (the banks
        keep the nominal matrices). The changes are to the built hardware (wires keep
        the lengths cut for the nominal design, so a heavier stage sags), except those
        that say rebalanced (the wires re-cut and the blades re-shaped for the value)."""
        box = self.box(model)
        plants = [box.plant(np.zeros(len(self.robust)))]
        for k in range(len(self.robust)):
            for side in (-1.0, 1.0):
                plants.append(box.plant(np.eye(len(self.robust))[k] * side))
        return plants

    def box(self, model: Model) -> Box:
        """The set of plants the robust changes span, every change anywhere in its range
        at once (:class:`Box`)."""
        built = freeze_design(model)
        nominal = build(built)
        values = []
        for change in self.robust:
            try:
                value = built.get(change.address)
            except ModelError as err:
                raise ModelError(f"{err}", file=self.source, key=f"robust.{change.address}",
                                 expected="an address of the model (idwb model MODEL lists them)") from None
            if not np.isscalar(value):
                raise ModelError("names a vector", file=self.source, key=f"robust.{change.address}",
                                 expected="one component, e.g. sensors.NAME.position.z")
            values.append(float(value))
        return Box(self, model, built, nominal, tuple(values))


@dataclass(frozen=True)
class Box:
    """The plants of a robust specification's box: a point is one fraction per change
    in [-1, 1] (-1: the value moved by -delta, 1: by +delta, 0: nominal), every change
    at once. The rebalanced changes re-cut the design for their values, then the others
    change the hardware so built; the banks keep the nominal matrices."""

    spec: Spec
    model: Model
    built: Model
    nominal: System
    values: tuple[float, ...]

    def changed(self, fractions: np.ndarray) -> dict[str, float]:
        """The changed values (SI) at ``fractions``, by address."""
        out = {}
        for change, value, x in zip(self.spec.robust, self.values, fractions):
            low, high = change.values(value)
            out[change.address] = value + float(x) * (high - value if x >= 0 else value - low)
        return out

    def plant(self, fractions: np.ndarray) -> GeneralizedPlant:
        changed = self.changed(fractions)
        moved = [(c, changed[c.address]) for c, x in zip(self.spec.robust, fractions) if x != 0]
        balanced = {c.address: v for c, v in moved if c.rebalanced}
        hardware = {c.address: v for c, v in moved if not c.rebalanced}
        model = freeze_design(self.model.with_values(balanced, recut=True)) if balanced else self.built
        if hardware:
            model = model.with_values(hardware)
        name = self.model.name + "".join(f" {c.address} = {v:.6g}" + (" rebalanced" if c.rebalanced else "")
                                         for c, v in moved)
        return self.spec.plant(build(model, banks=self.nominal.banks), name=name)


def filter_table(value, where: str, source: str, what: str = "weight") -> Filter:
    """A filter written as a number (a gain) or a table of gain, zeros_hz, poles_hz,
    resonant_zeros and resonant_poles (Hz, [f, Q] pairs): a weight, or a noise ASD model;
    finite, with a positive gain."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = {"gain": value}
    if not isinstance(value, dict):
        raise ModelError(f"a {what} must be a number or a table, not {type(value).__name__}",
                         file=source, key=where, expected="gain or { gain, zeros_hz, poles_hz }")
    extra = set(value) - WEIGHT_KEYS
    if extra:
        raise ModelError(f"unknown {what} key(s) {', '.join(sorted(extra))}", file=source,
                         key=where, expected=", ".join(sorted(WEIGHT_KEYS)))
    flat = [value.get("gain")] + [x for k in ("zeros_hz", "poles_hz", "resonant_zeros", "resonant_poles")
                                  for v in (value.get(k) if isinstance(value.get(k), list) else [])
                                  for x in (v if isinstance(v, list) else [v])]
    if any(isinstance(x, bool) for x in flat):        # Python counts true as 1: a spec must not
        raise ModelError(f"the {what} holds true or false", file=source, key=where,
                         expected="numbers: a gain, frequencies (Hz), [f, Q] pairs")
    for kind in ("zeros", "poles"):        # before any polynomial is formed (2,000 poles had overflowed)
        roots = value.get(f"{kind}_hz", ())
        pairs = value.get(f"resonant_{kind}", ())
        order = (len(roots) if isinstance(roots, list) else 0) + 2 * (len(pairs) if isinstance(pairs, list) else 0)
        if order > FILTER_ORDER:
            raise ModelError(f"the {what} has {order} {kind}, over the limit of {FILTER_ORDER} "
                             "(idworkbench.limits.FILTER_ORDER)", file=source, key=where,
                             expected=f"a {what} of lower order")
    try:
        fil = Filter(float(value.get("gain", 1.0)), tuple(float(f) for f in value.get("zeros_hz", ())),
                     tuple(float(f) for f in value.get("poles_hz", ())),
                     tuple((float(f), float(q)) for f, q in value.get("resonant_zeros", ())),
                     tuple((float(f), float(q)) for f, q in value.get("resonant_poles", ())))
        num, den = fil.polynomials()
    except (TypeError, ValueError, OverflowError, ModelError) as err:
        message = err.message if isinstance(err, ModelError) else str(err)
        raise ModelError(f"bad {what}: {message}", file=source, key=where,
                         expected="finite frequencies (Hz), and [f, Q] pairs for resonant roots") from None
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den)) and fil.gain > 0):
        raise ModelError("the filter is not finite, or its gain is not positive", file=source, key=where,
                         expected="a positive gain and finite roots")
    return fil


def read_spec(path: str | Path) -> Spec:
    path = Path(path)
    source = str(path)
    data = read_toml(path, "specification")
    known = {"open", "measurements", "controls", "disturbances", "performance", "synthesis", "robust"}
    extra = set(data) - known
    if extra:
        raise ModelError(f"unknown section(s) {', '.join(sorted(extra))}", file=source,
                         expected=", ".join(sorted(known)))
    for key in ("measurements", "controls", "disturbances", "performance"):
        if not data.get(key):
            raise ModelError("missing or empty", file=source, key=key,
                             expected="a list of signal names" if key in ("measurements", "controls")
                             else "a table of signal = weight")
    for key in ("measurements", "controls"):
        if not (isinstance(data[key], list) and all(isinstance(x, str) for x in data[key])):
            raise ModelError("must be a list of signal names", file=source, key=key)
    syn = data.get("synthesis", {})
    if not isinstance(syn, dict):
        raise ModelError("is not a table", file=source, key="synthesis", expected="[synthesis] objective, ...")
    unknown = set(syn) - SYNTHESIS_KEYS
    if unknown:
        raise ModelError(f"unknown key(s) {', '.join(sorted(unknown))}", file=source, key="synthesis",
                         expected=", ".join(sorted(SYNTHESIS_KEYS)))
    objective = syn.get("objective", "hinf")
    if objective not in ("hinf", "h2", "mixed"):
        raise ModelError(f"unknown objective {objective!r}", file=source, key="synthesis.objective",
                         expected="hinf, h2 or mixed")
    for key in ("disturbances", "performance"):
        if not isinstance(data[key], dict):
            raise ModelError("is not a table", file=source, key=key, expected="a table of signal = weight")
    max_states = syn.get("max_states", MAX_STATES)
    if isinstance(max_states, bool) or not isinstance(max_states, int) or max_states < 1:
        raise ModelError(f"max_states = {str(max_states)[:40]}", file=source, key="synthesis.max_states",
                         expected="a whole number of states, at least 1")
    gamma_max = syn.get("gamma_max")
    if gamma_max is not None and (isinstance(gamma_max, bool) or not isinstance(gamma_max, (int, float))
                                  or not 0 < gamma_max < np.inf):
        raise ModelError(f"gamma_max = {str(gamma_max)[:40]}", file=source, key="synthesis.gamma_max",
                         expected="a positive number")
    return Spec({k: filter_table(v, f"disturbances.{k}", source) for k, v in data["disturbances"].items()},
                {k: filter_table(v, f"performance.{k}", source) for k, v in data["performance"].items()},
                list(data["measurements"]), list(data["controls"]), data.get("open"), objective,
                gamma_max, max_states,
                tuple(_change(a, v, source) for a, v in data.get("robust", {}).items()), source)


def _change(address: str, value, source: str) -> Change:
    where = f"robust.{address}"
    sizes = set(value) & {"relative", "absolute"} if isinstance(value, dict) else set()
    if not (len(sizes) == 1 and set(value) - sizes <= {"rebalanced"}):
        raise ModelError("expected one of relative or absolute (and optionally rebalanced)", file=source,
                         key=where, expected='{ relative = 0.1 } or { absolute = 1e-3, rebalanced = true }')
    kind, = sizes
    delta, rebalanced = value[kind], value.get("rebalanced", False)
    if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not delta > 0:
        raise ModelError(f"{kind} must be a positive number, not {delta!r}", file=source, key=where)
    if not isinstance(rebalanced, bool):
        raise ModelError(f"rebalanced must be true or false, not {rebalanced!r}", file=source, key=where)
    return Change(address, float(delta), kind == "relative", rebalanced)


def builtin_spec(model_name: str) -> Path | None:
    """The specification shipped for a built-in model, if there is one."""
    return builtin.path("specs", model_name)
