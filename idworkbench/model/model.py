"""A model: named parameters and the seed's structures, with dotted addresses.

A :class:`Model` is an immutable value. Every number in it has an address::

    parameters.fmass            stages.top.com.z           springs.top_wire_1.stiffness
    model.gravity               stages.uim.inertia.yy      springs.mount.stiffness.z.z

``model.get(address)`` reads the evaluated value, ``model.with_values({address: v})``
returns a changed copy (only the touched element is copied, so perturbing a parameter
and rebuilding is cheap), and ``model.evaluate()`` turns every expression into a number.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ModelError, unknown_name
from . import expressions
from .elements import (
    DESIGN,
    INERTIAL_SENSORS,
    Actuator,
    Bank,
    Blade,
    Blend,
    Chain,
    Correction,
    GeneralSpring,
    Loop,
    Resonance,
    Sensor,
    Spring,
    Stage,
    Value,
    Wire,
    kind_of,
    value_fields,
)
from .filters import Filter, StateSpaceFilter

KEY_PARTS = 6           # parts of the deepest key a model file has (stages.top.inertia_axes.roll, ...)
SECTIONS = ("stages", "springs", "sensors", "actuators", "banks", "controls", "chains", "resonances")


@dataclass(frozen=True)
class Source:
    """Where a model came from: its file, the line of each key path in it, and the
    source of the model it extends (for keys it inherits)."""

    file: str | None = None
    lines: Mapping[str, int] = field(default_factory=dict)
    base: Source | None = None

    def locate(self, key: str) -> tuple[str | None, int | None]:
        """File and line of a key path: an error in stages.top.com.z is reported at the
        line of the nearest key written, in the file that wrote it."""
        parts = key.split(".", KEY_PARTS)[:KEY_PARTS]      # a longer key is no key of a model file: its
        for n in range(len(parts), 0, -1):                  # first parts locate it (3000 had taken minutes)
            line = self.lines.get(".".join(parts[:n]))
            if line:
                return self.file, line
            if self.base is not None and n >= 2:
                file, line = self.base.locate(".".join(parts[:n]))
                if line and ".".join(parts[:2]) not in self.lines:
                    return file, line
        return self.file, None


@dataclass(frozen=True)
class Model:
    """Parameters, stages and springs of a mechanical system (SI units throughout)."""

    name: str = "model"
    description: str = ""
    gravity: Value = 9.81
    parameters: Mapping[str, Value] = field(default_factory=dict)
    stages: Mapping[str, Stage] = field(default_factory=dict)
    springs: Mapping[str, Spring] = field(default_factory=dict)
    sensors: Mapping[str, Sensor] = field(default_factory=dict)
    actuators: Mapping[str, Actuator] = field(default_factory=dict)
    banks: Mapping[str, Bank] = field(default_factory=dict)
    controls: Mapping[str, Loop | Blend | Correction] = field(default_factory=dict)
    chains: Mapping[str, Chain] = field(default_factory=dict)
    resonances: Mapping[str, Resonance] = field(default_factory=dict)
    history: tuple[Mapping, ...] = ()   # fits that made this model: step, effects, chi2, error
    source: Source = field(default_factory=Source, compare=False, repr=False)

    # --- errors --------------------------------------------------------------------
    def error(self, message: str, key: str | None = None, expected: str | None = None) -> ModelError:
        """A ModelError located in this model's file (or the one it extends), at ``key``."""
        file, line = self.source.locate(key) if key else (self.source.file, None)
        return ModelError(message, key=key, file=file, line=line, expected=expected)

    def _locate(self, exc: ModelError, key: str | None = None) -> ModelError:
        key = exc.key or key
        file, line = self.source.locate(key) if key else (self.source.file, None)
        return exc.located(file=file, key=key, line=line)

    # --- addresses -----------------------------------------------------------------
    def raw(self, address: str) -> Any:
        """The value written at ``address``: a number, an expression or 'design'."""
        section, rest = self._split(address)
        if section == "parameters":
            if rest not in self.parameters:
                raise self.error(f"no parameter '{rest}'", address, "one of " + ", ".join(self.parameters))
            return self.parameters[rest]
        if section == "model":
            if rest != "gravity":
                raise self.error(f"no model quantity '{rest}'", address, "model.gravity")
            return self.gravity
        element, fname, comps = self._field(address)
        value = getattr(element, fname.name)
        for index in comps:
            value = value[index]
        return value

    def get(self, address: str) -> float | np.ndarray:
        """The evaluated value at ``address`` (a float, or an array for a vector field)."""
        raw = self.raw(address)
        try:
            return _evaluate_value(raw, self._scope)
        except ModelError as exc:
            raise self._locate(exc, address) from None

    def with_values(self, changes: Mapping[str, Value], *, recut: bool = False) -> Model:
        """A copy with the values at the given addresses replaced (numbers or expressions).

        On a model with "design" zero-force lengths or preloads, a change is either to
        the design, and then the wires are re-cut and the blades re-loaded so that the
        stages stay at their design positions (``recut=True``), or to the built
        hardware, whose wires keep the lengths cut for the nominal design, so that a
        heavier stage sags: ``freeze_design(model).with_values(changes)``. The caller
        says which; a change that leaves "design" values in place without
        ``recut=True`` is refused."""
        if not isinstance(changes, Mapping):
            raise self.error(f"changes are {type(changes).__name__}, not a mapping", None,
                             "a dict of address -> value, e.g. {'stages.top.mass': 20.0}")
        if not changes:
            return self
        model = self
        for address, value in changes.items():
            model = model._with_value(address, value)
        left = model.design_addresses()
        if left and not recut:
            raise self.error(f"this model's {', '.join(left[:3])}{' ...' if len(left) > 3 else ''} "
                             "are 'design' values: say whether the change is to the design or to the "
                             "built hardware", left[0],
                             "with_values(changes, recut=True) to re-cut them for the changed design, or "
                             "freeze_design(model).with_values(changes) for the built hardware")
        return model

    def design_addresses(self) -> list[str]:
        """The addresses still written "design" (found at equilibrium)."""
        return [f"{section}.{name}.{f.name}" for section in SECTIONS
                for name, element in getattr(self, section).items()
                for f in value_fields(type(element))
                if f.metadata.get("design") and isinstance(getattr(element, f.name), str)
                and getattr(element, f.name) == DESIGN]

    def _with_value(self, address: str, value: Value) -> Model:
        section, rest = self._split(address)
        if section in ("parameters", "model"):
            _check_value(value, address, self)
        if section == "parameters":
            if rest not in self.parameters:
                raise self.error(f"no parameter '{rest}'", address)
            return dataclasses.replace(self, parameters={**self.parameters, rest: value})
        if section == "model":
            self.raw(address)
            return dataclasses.replace(self, gravity=value)
        element, fname, comps = self._field(address)
        if fname.metadata["kind"] == "filter":
            if not isinstance(value, (Filter, StateSpaceFilter)):
                raise self.error(f"cannot set {value!r}", address, "a Filter or StateSpaceFilter")
            new_field = value
        else:
            _check_value(value, address, self)
            new_field = _replace_in(getattr(element, fname.name), comps, value, self, address)
        new_element = dataclasses.replace(element, **{fname.name: new_field})
        name = address.split(".")[1]
        table = dict(getattr(self, section))
        table[name] = new_element
        changed = dataclasses.replace(self, **{section: table})
        if "_scope" in self.__dict__:          # the parameters are the same: so are their values
            changed.__dict__["_scope"] = self.__dict__["_scope"]
        return changed

    def addresses(self) -> list[str]:
        """Every numeric address of the model, scalars and vector components."""
        out = [f"parameters.{p}" for p in self.parameters] + ["model.gravity"]
        for section in SECTIONS:
            for name, element in getattr(self, section).items():
                for f in value_fields(type(element)):
                    value = getattr(element, f.name)
                    base = f"{section}.{name}.{f.name}"
                    out.extend(_component_addresses(base, value, f.metadata))
        return out

    def _split(self, address: str) -> tuple[str, str]:
        section, _, rest = address.partition(".")
        if section not in ("parameters", "model", *SECTIONS) or not rest:
            raise self.error(f"'{address}' is not an address", address,
                             "parameters.NAME, model.gravity, stages.NAME.FIELD or springs.NAME.FIELD")
        return section, rest

    def _field(self, address: str) -> tuple[Any, dataclasses.Field, list[int]]:
        parts = address.split(".")
        section = parts[0]
        if len(parts) < 3:
            raise self.error(f"'{address}' names no field", address, f"{section}.NAME.FIELD")
        table = getattr(self, section)
        if parts[1] not in table:
            raise self.error(f"no {section[:-1]} named '{parts[1]}'", address,
                             "one of " + ", ".join(table))
        element = table[parts[1]]
        fields = {f.name: f for f in dataclasses.fields(element)
                  if f.metadata.get("kind") in ("value", "filter")}
        if parts[2] not in fields:
            raise self.error(f"{type(element).__name__} has no numeric field '{parts[2]}'", address,
                             "one of " + ", ".join(fields))
        f = fields[parts[2]]
        names = f.metadata.get("components", ())
        comps = []
        for part in parts[3:]:
            if part not in names:
                raise self.error(f"'{part}' is not a component of {parts[2]}", address,
                                 "one of " + ", ".join(names))
            comps.append(names.index(part))
        if len(comps) > len(f.metadata.get("shape", ())):
            raise self.error(f"too many components in '{address}'", address)
        return element, f, comps

    # --- evaluation ----------------------------------------------------------------
    def parameter_values(self) -> dict[str, float]:
        """Every parameter's value (a copy: the caller may change it)."""
        return dict(self._scope)

    @functools.cached_property
    def _scope(self) -> dict[str, float]:
        """The parameters evaluated once per model (a model never changes; a fit reads
        its values tens of thousands of times, and evaluating them all took 60 % of a
        block update of the quad)."""
        try:
            return expressions.evaluate_parameters(self.parameters)
        except ModelError as exc:
            raise self._locate(exc) from None

    def evaluate(self) -> Numbers:
        """Every value as a number, checked: references resolve, masses and inertias are
        physical. Raises ModelError naming the file, key path and line."""
        scope = self._scope

        def numeric(element, section: str, name: str):
            changes = {}
            for f in dataclasses.fields(element):
                kind = f.metadata.get("kind")
                if kind not in ("value", "filter", "loop"):
                    continue
                key = f"{section}.{name}.{f.name}"
                raw = getattr(element, f.name)
                try:
                    changes[f.name] = (_evaluate_filter(raw, scope) if kind in ("filter", "loop")
                                       else _evaluate_value(raw, scope))
                    if isinstance(changes[f.name], Filter):
                        changes[f.name].polynomials()       # its roots are checked here, located
                except (ModelError, ValueError) as exc:
                    if not isinstance(exc, ModelError):
                        exc = ModelError(str(exc))
                    raise self._locate(exc, key) from None
            return dataclasses.replace(element, **changes)

        try:
            gravity = _evaluate_value(self.gravity, scope)
        except ModelError as exc:
            raise self._locate(exc, "model.gravity") from None
        tables = {section: {n: numeric(e, section, n) for n, e in getattr(self, section).items()}
                  for section in SECTIONS}
        numbers = Numbers(self, gravity, scope, **tables)
        numbers.check()
        return numbers

    def summary(self) -> str:
        free = [n for n, s in self.stages.items() if not s.fixed]
        fixed = [n for n, s in self.stages.items() if s.fixed]
        kinds: dict[str, int] = {}
        for s in self.springs.values():
            kinds[kind_of(s)] = kinds.get(kind_of(s), 0) + 1
        label = {"wire": "wire", "blade": "blade", "general": "general spring"}
        springs = ", ".join(f"{v} {label[k]}{'s' if v > 1 else ''}" for k, v in kinds.items())
        return (f"{self.name}: {len(free)} stages ({', '.join(free)}), fixed: {', '.join(fixed) or 'none'}; "
                f"springs: {springs or 'none'}; {len(self.sensors)} sensors, {len(self.actuators)} "
                f"actuators, {len(self.banks)} banks, {len(self.controls)} control laws"
                + (f", {len(self.chains)} measurement chains ({', '.join(self.chains)})" if self.chains else "")
                + (f", {len(self.resonances)} chain resonances" if self.resonances else ""))


# The largest magnitude a number of each unit may have in a model of a real system.
MAGNITUDE_LIMITS = {"m": 1e4, "kg": 1e8, "kg m^2": 1e8, "N/m": 1e13, "Pa": 1e13, "N s/m": 1e13, "N": 1e10,
                    "N, N m": 1e10, "rad": 1e3, "Hz": 1e8, "s": 1e6, "m/s^2": 1e3}


@dataclass(frozen=True)
class Numbers:
    """A model with every value evaluated: floats, numpy arrays, or 'design'."""

    model: Model
    gravity: float
    parameters: dict[str, float]
    stages: dict[str, Stage]
    springs: dict[str, Spring]
    sensors: dict[str, Sensor]
    actuators: dict[str, Actuator]
    banks: dict[str, Bank]
    controls: dict[str, Loop | Blend | Correction]
    chains: dict[str, Chain]
    resonances: dict[str, Resonance]

    def check(self) -> None:
        err = self.model.error
        if not (np.isfinite(self.gravity) and 0 <= self.gravity <= MAGNITUDE_LIMITS["m/s^2"]):
            raise err(f"gravity {self.gravity} m/s^2", "model.gravity", "a finite value in [0, 1e3] m/s^2")
        for section in SECTIONS:
            for name, element in getattr(self, section).items():
                self._check_magnitudes(section, name, element)
        if not any(not s.fixed for s in self.stages.values()):
            raise err("the model has no free stage", "stages", "at least one stage with fixed = false")
        for name, stage in self.stages.items():
            key = f"stages.{name}"
            if stage.fixed:
                continue
            if not stage.mass > 0:
                raise err(f"mass {stage.mass} kg is not positive", f"{key}.mass", "a mass > 0 kg")
            moments = np.asarray(stage.inertia)
            if not np.all(moments > 0):
                raise err(f"inertia {moments.tolist()} is not positive definite", f"{key}.inertia",
                          "three principal moments > 0 kg m^2")
            a, b, c = moments
            if a + b < c * (1 - 1e-9) or b + c < a * (1 - 1e-9) or a + c < b * (1 - 1e-9):
                raise err(f"principal moments {moments.tolist()} break the triangle inequality, "
                          "so no rigid body has them", f"{key}.inertia",
                          "each moment at most the sum of the other two")
        for name, spring in self.springs.items():
            self._check_spring(name, spring)
        for section in ("sensors", "actuators"):
            for name, element in getattr(self, section).items():
                self._check_transducer(section, name, element)
        for name, bank in self.banks.items():
            self._check_bank(name, bank)
        for name, chain in self.chains.items():
            self._check_chain(name, chain)
        for name, resonance in self.resonances.items():
            self._check_resonance(name, resonance)
        for name, law in self.controls.items():
            if isinstance(law, Correction):
                needed = ("filter",) if law.design == "hand-set" else ("ground_motion", "seismometer_noise")
                for what in needed:
                    if getattr(law, what) is None:
                        raise err(f"{'a hand-set' if law.design == 'hand-set' else 'an optimal'} correction "
                                  f"needs {what}", f"controls.{name}.{what}",
                                  "{ gain = ..., zeros_hz = [...], poles_hz = [...] }")
                continue
            if not isinstance(law, Blend):
                continue
            if law.design == "classical" and not law.crossover_hz > 0:
                raise err(f"crossover {law.crossover_hz} Hz is not positive", f"controls.{name}.crossover_hz",
                          "a crossover frequency > 0 Hz")
            for what in ("low_noise", "high_noise"):
                if law.design == "optimal" and getattr(law, what) is None:
                    raise err(f"an optimal blend needs {what}", f"controls.{name}.{what}",
                              "{ gain = ..., zeros_hz = [...], poles_hz = [...] } (signal unit/rtHz)")

    def _check_magnitudes(self, section: str, name: str, element) -> None:
        """Every number finite, and within what its unit allows a real suspension (a
        stage 1e40 m away, or a wire of radius 1e300 m, is a typing error)."""
        for f in value_fields(type(element)):
            value = getattr(element, f.name)
            if value is None or (isinstance(value, str) and value == DESIGN):
                continue
            numbers = np.asarray(value, dtype=float)
            key = f"{section}.{name}.{f.name}"
            if not np.all(np.isfinite(numbers)):
                raise self.model.error(f"{f.name} is not finite: {numbers.tolist()}", key, "finite numbers")
            limit = MAGNITUDE_LIMITS.get(f.metadata.get("unit"))
            if limit is not None and np.max(np.abs(numbers), initial=0.0) > limit:
                raise self.model.error(f"{f.name} {np.max(np.abs(numbers)):.3g} {f.metadata['unit']} is out of range",
                                       key, f"magnitudes up to {limit:g} {f.metadata['unit']}")

    def _check_transducer(self, section: str, name: str, e: Sensor | Actuator) -> None:
        key = f"{section}.{name}"
        err = self.model.error
        for ref in ("stage", "reference"):
            value = getattr(e, ref)
            if value is not None and value not in self.stages:
                raise err(f"names unknown stage '{value}'", f"{key}.{ref}", "one of " + ", ".join(self.stages))
        if e.reference == e.stage:
            raise err("is its own reference", f"{key}.reference", "another stage, or none")
        if not np.linalg.norm(e.direction) > 0:
            raise err("direction is the zero vector", f"{key}.direction", "a non-zero vector")
        if isinstance(e, Sensor):
            inertial = e.kind in INERTIAL_SENSORS
            if inertial and e.reference is not None:
                raise err(f"a {e.kind} senses against inertial space and takes no reference",
                          f"{key}.reference", "no reference")
            if not inertial and e.reference is None:
                raise err(f"a {e.kind} sensor needs a reference stage", f"{key}.reference",
                          "reference = a stage name")
        for f in ("time_constant", "noise_asd", "noise_corner_hz"):
            if getattr(e, f) < 0:
                raise err(f"{f} is negative", f"{key}.{f}", ">= 0")
        if isinstance(e, Sensor):
            if e.natural_frequency is not None and not e.natural_frequency >= 1e-6:
                raise err(f"natural frequency {e.natural_frequency} Hz", f"{key}.natural_frequency",
                          "at least 1e-6 Hz")
            if e.damping_ratio is not None and not e.damping_ratio >= 0:
                raise err(f"damping ratio {e.damping_ratio} is negative", f"{key}.damping_ratio", ">= 0")

    def _check_chain(self, name: str, chain: Chain) -> None:
        """Its numbers physical; its signal is checked when the model is built (the
        signals are the built system's)."""
        key = f"chains.{name}"
        err = self.model.error
        for f in ("gain_uncertainty", "counts_per_volt", "delay", "delay_samples", "sample_rate_hz",
                  "time_constant", "loop_delay"):
            if getattr(chain, f) < 0:
                raise err(f"{f} is negative", f"{key}.{f}", ">= 0")
        for f in ("delay", "loop_delay", "time_constant"):
            if getattr(chain, f) > 1:
                raise err(f"{f} {getattr(chain, f):g} s is over a second", f"{key}.{f}",
                          "a measurement chain's delay or lag in s (a millisecond is 1e-3)")
        if chain.gain == 0:
            raise err("gain is zero: nothing passes the chain", f"{key}.gain", "a nonzero gain")
        if (chain.stage_zero_hz > 0) != (chain.stage_pole_hz > 0) or min(chain.stage_zero_hz, chain.stage_pole_hz) < 0:
            raise err(f"stage zero {chain.stage_zero_hz:g} Hz and pole {chain.stage_pole_hz:g} Hz", f"{key}.stage_zero_hz",
                      "both > 0 Hz (a stage of one zero and one pole), or both 0 (none)")
        if chain.calibration_actuation_error <= -1:
            raise err(f"calibration_actuation_error {chain.calibration_actuation_error:g}: no actuation",
                      f"{key}.calibration_actuation_error", "> -1 (true / model - 1)")
        if chain.loop_calibrated and chain.loop is None:
            raise err("a calibrated readout needs the loop it is calibrated for", f"{key}.loop_calibrated",
                      "loop = a filter or { file = ..., sign = ... }")
        if chain.leak_corner_hz < 0:
            raise err("leak_corner_hz is negative", f"{key}.leak_corner_hz", ">= 0 Hz")
        if chain.delay_samples > 0 and not chain.sample_rate_hz > 0:
            raise err("delay_samples needs the sample rate", f"{key}.sample_rate_hz", "the rate in Hz, > 0")

    def _check_resonance(self, name: str, resonance: Resonance) -> None:
        key = f"resonances.{name}"
        if resonance.chain not in self.chains:
            err = unknown_name("measurement chain", resonance.chain, list(self.chains))
            raise self.model.error(err.message, f"{key}.chain", err.expected)
        for f in ("frequency_hz", "q", "antiresonance_hz", "antiresonance_q"):
            if not getattr(resonance, f) > 0:
                raise self.model.error(f"{f} {getattr(resonance, f):g} is not positive", f"{key}.{f}", "> 0")

    def _check_bank(self, name: str, bank: Bank) -> None:
        key = f"banks.{name}"
        err = self.model.error
        if bank.stage not in self.stages:
            raise err(f"names unknown stage '{bank.stage}'", f"{key}.stage")
        kinds = {"sensors" if m in self.sensors else "actuators" if m in self.actuators else None
                 for m in bank.members}
        if None in kinds or len(kinds) != 1:
            unknown = [m for m in bank.members if m not in self.sensors and m not in self.actuators]
            raise err("members must all be sensors or all actuators"
                      + (f"; unknown: {', '.join(unknown)}" if unknown else ""), f"{key}.members",
                      "names of sensors, or of actuators")

    def _check_spring(self, name: str, spring: Spring) -> None:
        key = f"springs.{name}"
        err = self.model.error
        # a negative loss or damping feeds energy into the modes: negatively damped
        # modes that nothing had marked unstable
        loss = np.asarray(getattr(spring, "loss_angle", 0.0), dtype=float)
        if np.any(loss < 0):
            raise err(f"loss angle {loss.tolist()} rad is negative", f"{key}.loss_angle", "a loss angle >= 0 rad")
        damping = np.asarray(getattr(spring, "damping", 0.0), dtype=float)
        diagonal = np.diag(damping.reshape(6, 6)) if damping.size == 36 else damping
        if np.any(diagonal < 0):
            raise err(f"negative damping {diagonal.tolist()}", f"{key}.damping", "damping >= 0 (on the diagonal)")

        def stage_ref(field_name: str, value: str | None):
            if value is not None and value not in self.stages:
                raise err(f"names unknown stage '{value}'", f"{key}.{field_name}",
                          "one of " + ", ".join(self.stages))

        def blade_ref(field_name: str, value: str | None):
            if value is not None and not isinstance(self.springs.get(value), Blade):
                blades = [n for n, s in self.springs.items() if isinstance(s, Blade)]
                raise err(f"names unknown blade '{value}'", f"{key}.{field_name}",
                          "one of " + (", ".join(blades) or "(no blades defined)"))

        if isinstance(spring, Wire):
            for end in ("upper", "lower"):
                stage, blade = getattr(spring, f"{end}_stage"), getattr(spring, f"{end}_blade")
                stage_ref(f"{end}_stage", stage)
                blade_ref(f"{end}_blade", blade)
                if stage is None and blade is None:
                    raise err(f"the {end} end is attached to nothing", f"{key}.{end}_stage",
                              f"{end}_stage or {end}_blade")
                if stage is not None and blade is not None and self.springs[blade].stage != stage:
                    raise err(f"{end}_blade '{blade}' is clamped to '{self.springs[blade].stage}', "
                              f"not to {end}_stage '{stage}'", f"{key}.{end}_stage")
            if spring.stiffness is None and (spring.youngs_modulus is None or spring.radius is None):
                raise err("the axial stiffness is not given", f"{key}.stiffness",
                          "stiffness, or youngs_modulus and radius")
            k = spring.stiffness if spring.stiffness is not None else spring.youngs_modulus
            if not k > 0:
                raise err("the axial stiffness is not positive", f"{key}.stiffness", "> 0")
            if spring.stiffness is None and not spring.radius > 0:
                raise err(f"radius {spring.radius} m is not positive", f"{key}.radius", "> 0 m")
            if spring.length != DESIGN and not spring.length > 0:
                raise err(f"zero-force length {spring.length} m is not positive", f"{key}.length")
        elif isinstance(spring, Blade):
            stage_ref("stage", spring.stage)
            if not np.linalg.norm(spring.direction) > 0:
                raise err("direction is the zero vector", f"{key}.direction", "a non-zero vector")
            if not spring.stiffness > 0:
                raise err("the stiffness is not positive", f"{key}.stiffness", "> 0 N/m")
        elif isinstance(spring, GeneralSpring):
            stage_ref("upper_stage", spring.upper_stage)
            stage_ref("lower_stage", spring.lower_stage)
            if spring.upper_stage == spring.lower_stage:
                raise err("connects a stage to itself", f"{key}.lower_stage", "two different stages")
            diagonal = np.diag(np.asarray(spring.stiffness, dtype=float).reshape(6, 6) if np.size(spring.stiffness) == 36
                               else np.diag(np.asarray(spring.stiffness, dtype=float)))
            if np.any(diagonal < 0):
                raise err(f"negative stiffness on the diagonal: {diagonal.tolist()}", f"{key}.stiffness",
                          "a stiffness matrix with a non-negative diagonal")


def _evaluate_value(raw: Any, scope: Mapping[str, float]) -> Any:
    if raw is None or (isinstance(raw, str) and raw == DESIGN):
        return raw
    if isinstance(raw, str):
        return expressions.evaluate(raw, scope)
    if isinstance(raw, (tuple, list)):
        return np.array([_evaluate_value(v, scope) for v in raw], dtype=float)
    return float(raw)


def _evaluate_filter(raw, scope: Mapping[str, float]):
    if not isinstance(raw, Filter):          # none, a state-space filter or a measured response: numbers already
        return raw
    value = lambda v: _evaluate_value(v, scope)
    return Filter(value(raw.gain), tuple(value(f) for f in raw.zeros_hz),
                  tuple(value(f) for f in raw.poles_hz),
                  tuple((value(f), value(q)) for f, q in raw.resonant_zeros),
                  tuple((value(f), value(q)) for f, q in raw.resonant_poles))


def _check_value(value: Any, address: str, model: Model) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, str, tuple, list)):
        raise model.error(f"cannot set {value!r}", address, "a number or an expression string")
    if isinstance(value, float) and not math.isfinite(value):
        raise model.error(f"cannot set {value!r}", address, "a finite number")


def _replace_in(current: Any, comps: list[int], value: Any, model: Model, address: str) -> Any:
    if not comps:
        return tuple(value) if isinstance(value, list) else value
    if not isinstance(current, tuple):
        raise model.error(f"'{address}' is {current!r}, which has no components", address)
    items = list(current)
    items[comps[0]] = _replace_in(items[comps[0]], comps[1:], value, model, address)
    return tuple(items)


def _component_addresses(base: str, value: Any, meta: Mapping) -> Iterable[str]:
    if value is None or (isinstance(value, str) and value == DESIGN):
        return []
    shape, names = meta["shape"], meta["components"]
    if not shape:
        return [base]
    if len(shape) == 1:
        return [f"{base}.{n}" for n in names]
    return [f"{base}.{a}.{b}" for a in names for b in names]
