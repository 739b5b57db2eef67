"""The seed's structures as typed elements: stages and springs (wires, blades, general).

Each numeric field holds a *value*: a number or an expression string in the model's
parameters. Vectors are tuples of values. The metadata on each field (its shape, the
names of its components, its unit) is the schema that the file reader, the writer and
the dotted addresses (``stages.top.com.z``) all use, so they cannot disagree.

Frames: every stage has a body frame whose axes are the world axes at the design
position (x longitudinal, y transverse, z up) and whose origin is at ``position``.
Attachment points are given in that body frame (the seed's ``uPosition``/``lPosition``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

Value = float | str
"""A number or an arithmetic expression in the model's parameters."""

DESIGN = "design"
"""For a preload or zero-force length: choose it so the design position is in equilibrium."""

XYZ = ("x", "y", "z")
RPY = ("roll", "pitch", "yaw")
DOF6 = XYZ + RPY
INERTIA = ("xx", "yy", "zz")


def _q(unit: str, doc: str, *, shape: tuple[int, ...] = (), components: tuple[str, ...] = (),
       default: Any = dataclasses.MISSING, design: bool = False):
    """A numeric field: ``shape`` () scalar, (3,) vector, (6,) or (6, 6) spring quantities."""
    meta = {"kind": "value", "unit": unit, "doc": doc, "shape": shape,
            "components": components, "design": design}
    return field(default=default, metadata=meta)


def _ref(doc: str, *, default: Any = dataclasses.MISSING, target: str = "stage"):
    """A reference to another element by name (a stage or a blade)."""
    return field(default=default, metadata={"kind": "ref", "target": target, "doc": doc})


def _flag(doc: str, default: bool = False):
    return field(default=default, metadata={"kind": "bool", "doc": doc})


def _choice(doc: str, choices: tuple[str, ...], default: Any = dataclasses.MISSING):
    return field(default=default, metadata={"kind": "choice", "choices": choices, "doc": doc})


def _text(doc: str, default: Any = None):
    return field(default=default, metadata={"kind": "text", "doc": doc})


def _names(doc: str):
    return field(metadata={"kind": "names", "doc": doc})


def _filter(doc: str):
    """A Filter (zero-pole-gain, whose numbers may be expressions) or a StateSpaceFilter
    (numbers), from idworkbench.model.filters; set as a whole."""
    return field(default=None, metadata={"kind": "filter", "doc": doc})


ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Stage:
    """A rigid body with 6 small-motion DOFs, or a fixed body whose motion is an input."""

    fixed: bool = _flag("a fixed body (ground, structure): its motion is an input")
    mass: Value = _q("kg", "mass", default=0.0)
    inertia: tuple[Value, ...] = _q("kg m^2", "principal moments of inertia about the centre of mass",
                                    shape=(3,), components=INERTIA, default=ZERO3)
    inertia_axes: tuple[Value, ...] = _q("rad", "rotation vector from the body axes to the principal axes",
                                         shape=(3,), components=RPY, default=ZERO3)
    position: tuple[Value, ...] = _q("m", "design position of the body-frame origin in the world",
                                     shape=(3,), components=XYZ, default=ZERO3)
    com: tuple[Value, ...] = _q("m", "centre of mass in the body frame", shape=(3,),
                                components=XYZ, default=ZERO3)


@dataclass(frozen=True)
class Wire:
    """An extensible wire (tension only) between two attachment points.

    Either end may hang from a blade tip instead of a stage point (``upper_blade``).
    The tension is ``stiffness`` times the stretch, or, given E and r, E A ln(L / L0)
    (Hooke's law in true strain, A = pi r^2): its axial stiffness E A / L is that of the
    reference suspension models at the loaded length L, and it follows the wire's own
    zero-force length L0, so a wire cut shorter is stiffer wherever its ends are.
    """

    upper_position: tuple[Value, ...] = _q("m", "attachment point on the upper body, its body frame",
                                           shape=(3,), components=XYZ)
    lower_position: tuple[Value, ...] = _q("m", "attachment point on the lower body, its body frame",
                                           shape=(3,), components=XYZ)
    upper_stage: str | None = _ref("stage holding the upper end", default=None)
    lower_stage: str | None = _ref("stage holding the lower end", default=None)
    upper_blade: str | None = _ref("blade whose tip holds the upper end", default=None, target="blade")
    lower_blade: str | None = _ref("blade whose tip holds the lower end", default=None, target="blade")
    stiffness: Value | None = _q("N/m", "axial stiffness", default=None)
    youngs_modulus: Value | None = _q("Pa", "Young's modulus of the wire material", default=None)
    radius: Value | None = _q("m", "wire radius", default=None)
    length: Value = _q("m", "zero-force length; 'design' makes the design position the equilibrium",
                       default=DESIGN, design=True)
    damping: Value = _q("N s/m", "axial viscous damping", default=0.0)
    loss_angle: Value = _q("rad", "structural loss angle of the axial stiffness", default=0.0)


@dataclass(frozen=True)
class Blade:
    """A blade spring: a massless tip that moves only along ``direction`` of its stage.

    Wires name the blade as their ``upper_blade``; the tip is rigid in every other
    direction, so each wire keeps its own attachment point on the tip.
    """

    stage: str = _ref("stage the blade is clamped to")
    stiffness: Value = _q("N/m", "stiffness of the tip along its direction")
    direction: tuple[Value, ...] = _q("1", "direction the tip moves along, stage body frame",
                                      shape=(3,), components=XYZ, default=(0.0, 0.0, 1.0))
    preload: Value = _q("N", "force on the tip along direction at the design tip position",
                        default=DESIGN, design=True)
    damping: Value = _q("N s/m", "viscous damping of the tip along its direction", default=0.0)
    loss_angle: Value = _q("rad", "structural loss angle of the blade", default=0.0)


@dataclass(frozen=True)
class GeneralSpring:
    """A linear spring with a 6x6 stiffness between two stage points, in a local frame.

    The local frame is fixed to the upper stage (``axes`` rotates it from the body axes).
    The wrench on the lower stage is ``preload - stiffness @ d``, where d is the motion of
    the lower point relative to the upper one (translation, then rotation) in that frame.
    """

    upper_stage: str = _ref("upper (reference) stage")
    lower_stage: str = _ref("lower stage")
    stiffness: tuple[tuple[Value, ...], ...] = _q(
        "N/m, N/rad, N m/m, N m/rad", "6x6 stiffness (or its diagonal) in the local frame",
        shape=(6, 6), components=DOF6)
    upper_position: tuple[Value, ...] = _q("m", "spring point on the upper stage", shape=(3,),
                                           components=XYZ, default=ZERO3)
    lower_position: tuple[Value, ...] = _q("m", "spring point on the lower stage", shape=(3,),
                                           components=XYZ, default=ZERO3)
    axes: tuple[Value, ...] = _q("rad", "rotation vector from the upper body axes to the local frame",
                                 shape=(3,), components=RPY, default=ZERO3)
    damping: tuple[tuple[Value, ...], ...] = _q(
        "N s/m, N m s/rad", "6x6 viscous damping (or its diagonal) in the local frame",
        shape=(6, 6), components=DOF6, default=((0.0,) * 6,) * 6)
    preload: tuple[Value, ...] | str = _q("N, N m", "wrench on the lower stage at the design position",
                                          shape=(6,), components=DOF6, default=DESIGN, design=True)
    loss_angle: Value = _q("rad", "structural loss angle of the stiffness", default=0.0)


SENSOR_KINDS = ("relative", "position", "inertial", "geophone", "seismometer")
INERTIAL_SENSORS = ("inertial", "geophone", "seismometer")
VELOCITY_SENSORS = ("geophone", "seismometer")


@dataclass(frozen=True)
class Sensor:
    """A sensor on a stage (the seed's sensor structure).

    The output is the motion of ``position`` on ``stage`` relative to
    ``reference_position`` on ``reference`` (or to inertial space, for inertial kinds),
    projected on ``direction`` (the stage's body frame), then shaped by the kind's
    response, ``gain``, ``filter`` and a first-order lag ``time_constant``:

    - relative, position: flat response (ideal relative sensor, OSEM, capacitive), m
    - inertial: ideal absolute displacement, m
    - geophone, seismometer: velocity sensors with the inertial response of a proof
      mass, s^2 / (s^2 + 2 zeta w0 s + w0^2), output in m/s times gain; a seismometer
      is a broadband one (default natural frequency 1/120 Hz)

    ``measures = "rotation"`` senses rotation about ``direction`` (rad) instead.
    The noise input ``<name>_noise`` adds to the output; its amplitude spectral density
    is noise_asd * sqrt(1 + (noise_corner_hz / f)^(2 noise_slope)) (output units/rtHz).
    """

    kind: str = _choice("kind of sensor", SENSOR_KINDS)
    stage: str = _ref("stage that holds the sensor")
    direction: tuple[Value, ...] = _q("1", "sensitive direction, stage body frame", shape=(3,),
                                      components=XYZ)
    position: tuple[Value, ...] = _q("m", "sensor point on the stage, body frame", shape=(3,),
                                     components=XYZ, default=ZERO3)
    reference: str | None = _ref("reference stage (relative kinds)", default=None)
    reference_position: tuple[Value, ...] | None = _q(
        "m", "reference point on the reference stage (default: the sensor point at design)",
        shape=(3,), components=XYZ, default=None)
    measures: str = _choice("translation along, or rotation about, direction",
                            ("translation", "rotation"), default="translation")
    gain: Value = _q("output unit per m (or m/s, rad)", "gain", default=1.0)
    unit: str | None = _text("unit of the output (default m, m/s or rad: right for gain 1)")
    natural_frequency: Value | None = _q("Hz", "proof-mass resonance (geophone 1, seismometer 1/120)",
                                         default=None)
    damping_ratio: Value | None = _q("1", "proof-mass damping ratio (default 0.7)", default=None)
    filter: Any = _filter("extra response (readout electronics, anti-aliasing)")
    time_constant: Value = _q("s", "first-order lag of the readout chain", default=0.0)
    noise_asd: Value = _q("output unit/rtHz", "white noise level of the readout", default=0.0)
    noise_corner_hz: Value = _q("Hz", "corner below which the noise rises", default=0.0)
    noise_slope: Value = _q("1", "power of 1/f of the ASD below the corner", default=1.0)


ACTUATOR_KINDS = ("force", "voice_coil", "torque")


@dataclass(frozen=True)
class Actuator:
    """A force (or, for kind 'torque', a moment) along ``direction`` at ``position`` of
    ``stage``, with the reaction on ``reference`` (none: the reaction goes nowhere
    modelled). The drive input ``<name>`` (and its noise ``<name>_noise``) passes
    through ``gain`` (N per drive unit), ``filter`` (a coil driver, say) and
    ``time_constant``; ``damping`` is the actuator's own velocity damping between its
    two points along direction (N s/m), e.g. a voice coil's eddy currents."""

    kind: str = _choice("kind of actuator", ACTUATOR_KINDS)
    stage: str = _ref("stage the actuator pushes")
    direction: tuple[Value, ...] = _q("1", "force direction, stage body frame", shape=(3,),
                                      components=XYZ)
    position: tuple[Value, ...] = _q("m", "point of action on the stage, body frame", shape=(3,),
                                     components=XYZ, default=ZERO3)
    reference: str | None = _ref("stage taking the reaction", default=None)
    reference_position: tuple[Value, ...] | None = _q(
        "m", "reaction point on the reference (default: the point of action at design)",
        shape=(3,), components=XYZ, default=None)
    gain: Value = _q("N per drive unit", "gain", default=1.0)
    unit: str | None = _text("unit of the drive (default N, or N m for a torque: right for gain 1)")
    damping: Value = _q("N s/m", "velocity damping of the actuator", default=0.0)
    filter: Any = _filter("drive electronics response")
    time_constant: Value = _q("s", "first-order lag of the drive chain", default=0.0)
    noise_asd: Value = _q("drive unit/rtHz", "white noise of the drive", default=0.0)
    noise_corner_hz: Value = _q("Hz", "corner below which the noise rises", default=0.0)
    noise_slope: Value = _q("1", "power of 1/f of the ASD below the corner", default=1.0)


DOF_LABELS = ("L", "T", "V", "R", "P", "Y")


@dataclass(frozen=True)
class Bank:
    """A named group of sensors (or actuators) of one stage, with the matrix from the
    geometry that maps them to the stage's Cartesian DOFs L, T, V, R, P, Y (or the
    DOF drives to them): outputs (or inputs) ``<bank>_L`` ... ``<bank>_Y``."""

    stage: str = _ref("stage whose DOFs the bank senses or drives")
    members: tuple[str, ...] = _names("sensors, or actuators, of the bank")


@dataclass(frozen=True)
class Loop:
    """A control law: ``output`` (an actuator drive or an actuator-bank DOF input) is
    driven by ``gain * filter`` of ``input`` (a sensor, sensor-bank DOF or blend).
    Feedback sign is in the gain: a damping loop on a velocity sensor has gain < 0."""

    input: str = field(metadata={"kind": "signal", "doc": "signal fed back"})
    output: str = field(metadata={"kind": "signal", "doc": "drive it feeds"})
    gain: Value = _q("drive unit per signal unit", "loop gain", default=1.0)
    filter: Any = _filter("loop filter")
    enabled: bool = _flag("closed (true) or open (false)", default=True)


@dataclass(frozen=True)
class Blend:
    """A blended signal ``<name> = L(s) low + H(s) high`` with complementary filters
    (L + H = 1): a low-frequency sensor (position) and a high-frequency one (inertial)
    of the same motion in the same units. ``design = "classical"``: the pair of
    ``order`` crossing at ``crossover_hz``; ``"optimal"``: the pair optimal in
    ``objective`` ('mixed', the default: the least rms with the peak within 1.05 x the
    least; 'hinf'; or 'h2' in ``band_hz``, [0, 0] for every frequency) for the
    two signals' noise, ``low_noise`` and ``high_noise`` (ASDs as the blend sees them,
    in the signals' units per rtHz: a position sensor's includes the ground motion it
    reads), designed when the model is built
    (:func:`idworkbench.system.blends.optimal_blend`)."""

    low: str = field(metadata={"kind": "signal", "doc": "low-frequency signal"})
    high: str = field(metadata={"kind": "signal", "doc": "high-frequency signal"})
    crossover_hz: Value = _q("Hz", "blending frequency (classical)", default=0.0)
    order: int = field(default=2, metadata={"kind": "int", "doc": "order of the blend (classical)"})
    design: str = _choice("how the filters are made", ("classical", "optimal"), default="classical")
    low_noise: Any = _filter("ASD of the low signal's noise (optimal), signal unit/rtHz")
    high_noise: Any = _filter("ASD of the high signal's noise (optimal), signal unit/rtHz")
    objective: str = _choice("what the optimal pair minimizes", ("mixed", "hinf", "h2"), default="mixed")
    band_hz: tuple[Value, Value] = _q("Hz", "band of an h2 pair ([0, 0]: every frequency)", shape=(2,),
                                      components=("low", "high"), default=(0.0, 0.0))

    @property
    def inputs(self) -> dict[str, str]:
        """The two signals it combines, by field."""
        return {"low": self.low, "high": self.high}

    def describe(self) -> str:
        return (f"blend of {self.low} and {self.high} at {self.crossover_hz:g} Hz" if self.design == "classical"
                else f"optimal blend of {self.low} and {self.high}")


@dataclass(frozen=True)
class Correction:
    """Sensor correction: ``<name> = sensor + H(s) seismometer``, a ground seismometer's
    reading fed forward into a position sensor that reads the stage minus the ground
    (the seed's "feed-forward from the low-frequency sensors"), both in m along the same
    direction. The corrected signal reads the stage minus (1 - H) times the ground, plus
    H times the seismometer's noise and the tilt it reads. ``design = "hand-set"``: H is
    ``filter``; ``"optimal"``: the H2 optimal H for ``ground_motion``,
    ``seismometer_noise`` and, for a horizontal seismometer, the ground ``tilt``,
    designed when the model is built (:func:`idworkbench.system.blends.sensor_correction`)."""

    sensor: str = field(metadata={"kind": "signal", "doc": "position sensor (stage minus ground, m)"})
    seismometer: str = field(metadata={"kind": "signal", "doc": "ground seismometer along it (m)"})
    design: str = _choice("how the filter is made", ("hand-set", "optimal"), default="hand-set")
    filter: Any = _filter("correction filter H (hand-set)")
    ground_motion: Any = _filter("ASD of the ground along the sensor (optimal), m/rtHz")
    seismometer_noise: Any = _filter("ASD of the seismometer's self-noise (optimal), m/rtHz")
    tilt: Any = _filter("ASD of the ground tilt a horizontal seismometer reads (optimal), rad/rtHz")

    @property
    def inputs(self) -> dict[str, str]:
        """The two signals it combines, by field."""
        return {"sensor": self.sensor, "seismometer": self.seismometer}

    def describe(self) -> str:
        return f"{self.sensor} corrected by {self.seismometer} ({self.design})"


@dataclass(frozen=True)
class Chain:
    """A measurement chain: what lies between a model signal and the channel that
    records it (the seed's "units chain" made explicit). A chain on a drive (an
    actuator or a force input) makes a new input ``<name>`` in the units the data's
    excitation is in: EXC counts -> digital filters -> DAC -> coil driver -> the
    drive. A chain on an output makes a new output ``<name>``: the signal ->
    whitening -> ADC -> digital filters, or a readout taken through a loop.

    Every transfer function through the chain is multiplied by::

        gain * converter * exp(-s (delay + delay_samples / sample_rate_hz))
             * filter(s) * foton(z) * readout(s) / (1 + s time_constant)
             * (1 + s / (2 pi stage_zero_hz)) / (1 + s / (2 pi stage_pole_hz))
             * each of the chain's resonances ([resonances.NAME], :class:`Resonance`)

    and on a drive reaches ``signal + leak_gain * leak_signal`` (on an output: reads it):
    a coil driver's crosstalk into another stage's drive, say.

    with converter = 1 / counts_per_volt on a drive (a DAC: counts in, volts out) and
    counts_per_volt on an output (an ADC), 1 where it is 0. A readout taken through a
    loop of open-loop gain G = loop(s) exp(-s loop_delay) has readout = 1 / (1 + G); a
    calibrated one (``loop_calibrated``: the loop's effect taken out with a model of
    its actuation, as a calibrated interferometer readout is) has readout = 1 + e G / (1 + G),
    where the true actuation is (1 + calibration_actuation_error)
    exp(-s calibration_actuation_delay) times the calibration's model of it and
    e = exp(s calibration_actuation_delay) / (1 + calibration_actuation_error) - 1: 1
    when the model is exact. A chain is outside the
    model's states and control laws: its delays and digital filters are exact at
    every frequency. A signal is taken through it by the chain's name (as a channel
    map names it, for compare, diagnose, fit and measure); the model's own signal
    names, which budgets and reviews use, are the physics without it."""

    signal: str = field(metadata={"kind": "signal", "doc": "model input or output the chain is on"})
    gain: Value = _q("1", "gain of the chain's analog parts (e.g. a coil driver's A/V times N/A)", default=1.0)
    gain_uncertainty: Value = _q("1", "relative 1-sigma uncertainty of gain (0: known; > 0: a diagnosis may "
                                      "fit it within that)", default=0.0)
    counts_per_volt: Value = _q("1", "a DAC on a drive or an ADC on an output (0: none)", default=0.0)
    delay: Value = _q("s", "pure delay", default=0.0)
    delay_samples: Value = _q("1", "delay in samples of sample_rate_hz", default=0.0)
    sample_rate_hz: Value = _q("Hz", "rate of delay_samples", default=0.0)
    time_constant: Value = _q("s", "first-order lag", default=0.0)
    filter: Any = _filter("analog filter, roots in Hz (coil driver, whitening, anti-aliasing)")
    stage_zero_hz: Value = _q("Hz", "a stage of one real zero and one real pole, as a diagnosis adds it "
                                    "(0: none)", default=0.0)
    stage_pole_hz: Value = _q("Hz", "its pole", default=0.0)
    foton: Any = field(default=None, metadata={
        "kind": "foton", "doc": "digital filter: { file = Foton file, module = NAME, filters = [FM numbers on] }"})
    loop: Any = field(default=None, metadata={
        "kind": "loop", "doc": "open-loop gain G of a loop the readout is taken through: a filter, or a measured "
                               "one, { file = DTT text export (Hz, real, imaginary), sign = -1 where it holds -G }"})
    loop_delay: Value = _q("s", "delay inside the loop's open-loop gain", default=0.0)
    loop_calibrated: bool = _flag("the readout is calibrated: the loop's effect is taken out, to within the "
                                  "calibration's actuation error")
    calibration_actuation_error: Value = _q("1", "relative error of the calibration's actuation model (true / "
                                                 "model - 1)", default=0.0)
    calibration_actuation_delay: Value = _q("s", "delay of the true actuation behind the calibration's model",
                                            default=0.0)
    leak_signal: str | None = field(default=None, metadata={
        "kind": "signal", "doc": "another model input (or output) that the chain's signal also reaches: crosstalk"})
    leak_gain: Value = _q("1", "how much of it: the chain carries signal + leak_gain * leak_signal", default=0.0)
    leak_corner_hz: Value = _q("Hz", "0: a flat leak; > 0: an inductive one (mutual inductance into a circuit "
                                     "of this L/R corner), leak_gain * (s / w) / (1 + s / w)", default=0.0)


@dataclass(frozen=True)
class Resonance:
    """A narrow resonance in a measurement chain (a resonant mount, a cable, a coil's
    own mode): a pole pair and the zero pair beside it, a factor on the chain's
    response of::

        (1 + s / (w_a antiresonance_q) + (s / w_a)^2) / (1 + s / (w_r q) + (s / w_r)^2)

    with w_r = 2 pi frequency_hz and w_a = 2 pi antiresonance_hz. A chain has as many
    as its model gives it."""

    chain: str = field(metadata={"kind": "ref", "target": "chain", "doc": "the measurement chain it is in"})
    frequency_hz: Value = _q("Hz", "the resonance")
    q: Value = _q("1", "its quality factor")
    antiresonance_hz: Value = _q("Hz", "the zero pair beside it")
    antiresonance_q: Value = _q("1", "its quality factor")


CONTROL_KINDS: dict[str, type] = {"loop": Loop, "blend": Blend, "correction": Correction}
SPRING_KINDS: dict[str, type] = {"wire": Wire, "blade": Blade, "general": GeneralSpring}
Spring = Wire | Blade | GeneralSpring


def kind_of(element) -> str:
    """The ``kind`` key a spring or control law is written with."""
    return next(k for k, cls in {**SPRING_KINDS, **CONTROL_KINDS}.items() if isinstance(element, cls))


def value_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("kind") == "value"]
