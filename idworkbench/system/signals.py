"""Sensors, actuators, banks and control laws around the mechanics (the seed's Simulink layer).

:func:`build` turns a model into a :class:`System`:

- ``system.open_loop``: a python-control StateSpace. Inputs: ground motion
  (``structure_x``), generalized forces (``tst_x_force``), actuator drives
  (``act_v1``) and actuator-bank DOF drives (``top_drive_L``), actuator noises
  (``act_v1_noise``) and sensor noises (``geo_v1_noise``). Outputs: stage motion
  (``tst_x``), forces on the fixed bodies (``structure_z_force``), sensor outputs
  (``geo_v1``), sensor-bank DOFs (``top_osem_L``) and blends.
- ``system.closed_loop()``: the same with the model's control laws closed (or some
  of them opened), plus each law's output (its control signal) as an output.
- ``system.transfer(input, output, freqs)``: any transfer function by name (python-control
  frequency-response data; ``system.response`` gives the bare array), also through the
  model's measurement chains (:mod:`idworkbench.system.chains`), by the chain's name.

The open loop is assembled with numpy (it is rebuilt hundreds of times by
diagnosis), but it is an ordinary named python-control system: users can interconnect
it with their own controllers by signal name (``control.interconnect``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import control
import numpy as np

from ..errors import ModelError, WorkbenchError, require, unknown_name
from ..model.elements import DOF6, DOF_LABELS, VELOCITY_SENSORS, Actuator, Blend, Correction, Loop, Sensor, kind_of
from ..model.filters import Filter, complementary_pair
from ..model.model import Model
from ..physics.mechanics import Mechanics, Signal, linearize
from ..physics.modes import Modes, statespace_modes
from .chains import MeasuredChain, compile_chains
from .freqresp import frequency_response

DEFAULT_NATURAL_FREQUENCY = {"geophone": 1.0, "seismometer": 1 / 120}
DEFAULT_DAMPING_RATIO = 0.7


@dataclass(frozen=True)
class NoiseModel:
    """Amplitude spectral density asd * sqrt(1 + (corner / f)^(2 slope)), units/rtHz."""

    asd: float
    corner_hz: float
    slope: float

    def __call__(self, freq_hz) -> np.ndarray:
        f = np.asarray(freq_hz, dtype=float)
        if self.corner_hz == 0:          # white (0^0 would add a spurious sqrt 2)
            return np.full_like(f, self.asd)
        with np.errstate(divide="ignore"):
            return self.asd * np.sqrt(1 + (self.corner_hz / f) ** (2 * self.slope))


@dataclass(frozen=True)
class Transducer:
    """A compiled sensor or actuator: its geometry pattern and its response."""

    name: str
    kind: str
    unit: str                 # sensors: of the output; actuators: of the drive
    response: Filter          # sensors: from the geometric signal; actuators: from the drive
    velocity: bool            # a sensor whose response acts on velocity, not displacement
    pattern: np.ndarray       # over the free then fixed DOFs of the mechanics
    noise: NoiseModel


@dataclass(frozen=True)
class BankMatrix:
    """A sensor bank's sensing matrix (DOFs x members) or an actuator bank's drive
    matrix (members x DOFs), for the DOFs the bank's geometry resolves."""

    name: str
    kind: str                  # 'sensors' or 'actuators'
    stage: str
    members: list[str]
    dofs: list[str]            # among L, T, V, R, P, Y
    matrix: np.ndarray

    @property
    def signals(self) -> list[str]:
        return [f"{self.name}_{d}" for d in self.dofs]


@dataclass(frozen=True)
class System:
    """The mechanics with its sensors, actuators, banks and control laws."""

    model: Model
    mechanics: Mechanics
    sensors: dict[str, Transducer]
    actuators: dict[str, Transducer]
    banks: dict[str, BankMatrix]
    blends: dict[str, Blend | Correction]     # signals combined from two others
    loops: dict[str, Loop]
    open_loop: control.StateSpace = field(repr=False)
    chains: dict[str, MeasuredChain] = field(default_factory=dict)   # outside the state space

    def input_names(self) -> list[str]:
        """The open loop's inputs, then the inputs that chains make."""
        return list(self.open_loop.input_labels) + [n for n, c in self.chains.items() if c.on_input]

    def output_names(self) -> list[str]:
        """The open loop's outputs, then the outputs that chains make."""
        return list(self.open_loop.output_labels) + [n for n, c in self.chains.items() if not c.on_input]

    def signals(self) -> tuple[list[Signal], list[Signal]]:
        """Named inputs and outputs of the open loop, with units."""
        mech_in, mech_out = self.mechanics.signals()
        inputs = list(mech_in)
        for b in self.banks.values():
            if b.kind == "actuators":
                inputs += [Signal(s, "N m" if d in "RPY" else "N", f"{b.stage} {d} drive through bank {b.name}")
                           for s, d in zip(b.signals, b.dofs)]
        inputs += [Signal(a.name, a.unit, f"{a.kind} drive") for a in self.actuators.values()]
        inputs += [Signal(f"{a.name}_noise", a.unit, "actuator drive noise") for a in self.actuators.values()]
        inputs += [Signal(f"{s.name}_noise", s.unit, "sensor noise") for s in self.sensors.values()]
        outputs = list(mech_out)
        outputs += [Signal(s.name, s.unit, f"{s.kind} sensor") for s in self.sensors.values()]
        for b in self.banks.values():
            if b.kind == "sensors":
                outputs += [Signal(s, "", f"{b.stage} {d} from bank {b.name}") for s, d in zip(b.signals, b.dofs)]
        outputs += [Signal(n, "", bl.describe()) for n, bl in self.blends.items()]
        for n, c in self.chains.items():
            (inputs if c.on_input else outputs).append(Signal(n, "", f"{c.signal} through measurement chain {n}"))
        return inputs, outputs

    def closed_loop(self, open: Iterable[str] = ()) -> control.StateSpace:
        """The plant with its enabled control laws closed, except those in ``open``."""
        opened = set(open)
        unknown = opened - set(self.loops)
        if unknown:
            raise unknown_name("control law", sorted(unknown)[0], self.loops, file=self.model.source.file)
        active = {n: l for n, l in self.loops.items() if l.enabled and n not in opened}
        return close_loops(self.open_loop, active)

    def transfer(self, input: str | Sequence[str], output: str | Sequence[str], freqs_hz,
                 *, closed: bool = True, open: Iterable[str] = ()) -> control.FrequencyResponseData:
        """The transfer functions from the named inputs to the named outputs at
        ``freqs_hz``, as python-control frequency-response data with those names
        (python-control keeps its frequencies in rad/s)."""
        ins = [input] if isinstance(input, str) else list(input)
        outs = [output] if isinstance(output, str) else list(output)
        h = self.response(ins, outs, freqs_hz, closed=closed, open=open)
        return control.FrequencyResponseData(np.moveaxis(h, 0, -1), 2 * np.pi * np.asarray(freqs_hz, dtype=float),
                                             inputs=ins, outputs=outs, name=self.model.name)

    def response(self, input: str | Sequence[str], output: str | Sequence[str], freqs_hz,
                 *, closed: bool = True, open: Iterable[str] = ()) -> np.ndarray:
        """The array form of :meth:`transfer`, for numerical work: the complex response
        [f, output, input] at ``freqs_hz`` (or [f] for one input and one output). A
        chain's signal is its model signal's response times the chain's."""
        sys = self.closed_loop(open) if closed else self.open_loop
        ins = [input] if isinstance(input, str) else list(input)
        outs = [output] if isinstance(output, str) else list(output)
        through_in = [self._chain(n, True) for n in ins]
        through_out = [self._chain(n, False) for n in outs]
        f = _frequencies(freqs_hz)
        base_in, mix_in = _mixing(ins, through_in, f)
        base_out, mix_out = _mixing(outs, through_out, f)
        i = _indices(base_in, list(sys.input_labels), "input")
        o = _indices(base_out, list(sys.output_labels), "output")
        h = frequency_response(sys.A, sys.B[:, i], sys.C[o, :], sys.D[np.ix_(o, i)], f)
        if mix_out is not None:
            h = mix_out @ h
        if mix_in is not None:
            h = h @ np.swapaxes(mix_in, 1, 2)
        for k, c in enumerate(through_in):
            if c:
                h[:, :, k] *= c.response(f)[:, None]
        for k, c in enumerate(through_out):
            if c:
                h[:, k, :] *= c.response(f)[:, None]
        return h[:, 0, 0] if isinstance(input, str) and isinstance(output, str) else h

    def _chain(self, name: str, on_input: bool) -> MeasuredChain | None:
        chain = self.chains.get(name)
        return chain if chain is not None and chain.on_input == on_input else None

    def modes(self, *, closed: bool = True, open: Iterable[str] = ()) -> Modes:
        """Modes of the (closed-loop) system from its eigenvalues, named by the stage DOF
        that dominates each; filter states show up as their own modes."""
        sys = self.closed_loop(open) if closed else self.open_loop
        return statespace_modes(sys.A, self.mechanics.mass, self.mechanics.dofs, list(sys.state_labels))


def _mixing(names: list[str], chains: list[MeasuredChain | None], f: np.ndarray) -> tuple[list[str], np.ndarray | None]:
    """The model signals that ``names`` are made of, and the matrices (frequency x
    names x signals) that make them; None where each is one signal (no chain leaks)."""
    f = np.atleast_1d(f)
    base = [c.signal if c else n for n, c in zip(names, chains)]
    leaks = [(k, c) for k, c in enumerate(chains) if c and c.chain.leak_signal is not None and c.chain.leak_gain != 0]
    if not leaks:
        return base, None
    signals = list(dict.fromkeys(base + [c.chain.leak_signal for _, c in leaks]))
    mix = np.zeros((len(f), len(names), len(signals)), complex)
    mix[:, np.arange(len(names)), [signals.index(b) for b in base]] = 1.0
    for k, c in leaks:
        mix[:, k, signals.index(c.chain.leak_signal)] += c.leak(f)
    return signals, mix


def _indices(names: list[str], labels: list[str], what: str) -> list[int]:
    missing = [n for n in names if n not in labels]
    if missing:
        raise unknown_name(what, missing[0], labels, hint="idwb signals MODEL lists them")
    return [labels.index(n) for n in names]


# ---------------------------------------------------------------------------------------
def build(model: Model, banks: Mapping[str, BankMatrix] | None = None) -> System:
    """Mechanics, sensors, actuators, banks and blends as one open-loop plant.

    A bank's matrix comes from the model's own geometry, unless ``banks`` gives it (by
    bank name): the real-time system applies the matrix of the geometry it believes
    (the nominal model's, ``build(nominal).banks``) to sensors that may be placed,
    tilted or calibrated otherwise; that mismatch is the cross-coupling error."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    numbers = model.evaluate()
    mech = linearize(model, numbers)
    sensors = {n: _compile_sensor(n, s, mech, model) for n, s in numbers.sensors.items()}
    actuators = {n: _compile_actuator(n, a, mech, model) for n, a in numbers.actuators.items()}
    given = banks or {}
    banks = {n: _given_bank(given[n], b, model) if n in given else _bank_matrix(n, b, sensors, actuators, mech, model)
             for n, b in numbers.banks.items()}
    blends = {n: c for n, c in numbers.controls.items() if isinstance(c, (Blend, Correction))}
    loops = {n: c for n, c in numbers.controls.items() if isinstance(c, Loop)}
    plant = _assemble_plant(mech, sensors, actuators, banks, blends, model)
    _check_loops(loops, plant, model)
    chains = compile_chains(numbers.chains, numbers.resonances, list(plant.input_labels), list(plant.output_labels), model)
    return System(model, mech, sensors, actuators, banks, blends, loops, open_loop=plant, chains=chains)


def _frequencies(freqs_hz) -> np.ndarray:
    """Frequencies (Hz) as a float array, or a clear error."""
    try:
        f = np.asarray(freqs_hz, dtype=float)
    except (TypeError, ValueError):
        raise WorkbenchError(f"frequencies {freqs_hz!r} are not numbers", key="freqs_hz",
                             expected="frequencies in Hz (a number or an array of numbers)") from None
    if not np.all(np.isfinite(f)):
        raise WorkbenchError("frequencies must be finite", key="freqs_hz", expected="finite frequencies in Hz")
    return f


def _lag(time_constant: float) -> Filter:
    return Filter(poles_hz=(1 / (2 * np.pi * time_constant),)) if time_constant > 0 else Filter()


def _compile_sensor(name: str, s: Sensor, mech: Mechanics, model: Model) -> Transducer:
    key = f"sensors.{name}"
    rotation = s.measures == "rotation"
    response = Filter(gain=s.gain).times(s.filter or Filter()).times(_lag(s.time_constant))
    velocity = False
    unit = "rad" if rotation else "m"
    if s.kind in VELOCITY_SENSORS:
        f0 = s.natural_frequency if s.natural_frequency is not None else DEFAULT_NATURAL_FREQUENCY[s.kind]
        zeta = s.damping_ratio if s.damping_ratio is not None else DEFAULT_DAMPING_RATIO
        if not (f0 > 0 and zeta > 0):
            raise model.error("natural frequency and damping ratio must be positive", f"{key}.natural_frequency")
        # s^2 / (s^2 + 2 zeta w0 s + w0^2), acting on the velocity
        response = response.times(Filter(gain=1 / f0 ** 2, zeros_hz=(0.0, 0.0),
                                         resonant_poles=((f0, 1 / (2 * zeta)),)))
        unit += "/s"
        velocity = True
    pattern = mech.transducers[name]
    nf = len(mech.dofs)
    if velocity and response.relative_degree >= 1:
        # proper even on displacement: use it (this also lets it sit on a fixed body)
        response = response.times(Filter(gain=2 * np.pi, zeros_hz=(0.0,)))
        velocity = False
    elif velocity and np.any(pattern[nf:]):
        raise model.error(f"a {s.kind} on a fixed body (or referenced to one) would need the "
                          "velocity of an input given as a displacement", f"{key}.stage",
                          "an upper corner in its filter (poles_hz), which makes it proper")
    if response.relative_degree < 0:
        raise model.error("the sensor's response has more zeros than poles", f"{key}.filter",
                          "a proper response")
    return Transducer(name, s.kind, s.unit or unit, response, velocity, pattern,
                      NoiseModel(s.noise_asd, s.noise_corner_hz, s.noise_slope))


def _compile_actuator(name: str, a: Actuator, mech: Mechanics, model: Model) -> Transducer:
    response = Filter(gain=a.gain).times(a.filter or Filter()).times(_lag(a.time_constant))
    if response.relative_degree < 0:
        raise model.error("the actuator's response has more zeros than poles", f"actuators.{name}.filter",
                          "a proper response")
    unit = a.unit or ("N m" if a.kind == "torque" else "N")
    return Transducer(name, a.kind, unit, response, False, mech.transducers[name],
                      NoiseModel(a.noise_asd, a.noise_corner_hz, a.noise_slope))


def _bank_matrix(name, bank, sensors, actuators, mech: Mechanics, model: Model) -> BankMatrix:
    key = f"banks.{name}"
    stage_dofs = [mech.dofs.index(f"{bank.stage}.{d}") for d in DOF6
                  if f"{bank.stage}.{d}" in mech.dofs]
    if len(stage_dofs) != 6:
        raise model.error(f"stage '{bank.stage}' is fixed; a bank senses or drives a free stage", f"{key}.stage")
    kind = "sensors" if bank.members[0] in sensors else "actuators"
    table = sensors if kind == "sensors" else actuators
    # each member's flat gain times its geometry on the stage's six DOFs
    geometry = np.array([table[m].pattern[stage_dofs] * table[m].response.gain for m in bank.members])
    if kind == "actuators":
        geometry = geometry.T                                     # DOF wrench per unit drive
    u, sv, vt = np.linalg.svd(geometry if kind == "sensors" else geometry.T, full_matrices=False)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    if rank == 0:
        raise model.error("the members do not sense or drive any DOF of the stage", f"{key}.members")
    # a DOF is resolved if its unit vector lies in the span the members reach
    span = vt[:rank]
    resolved = [i for i in range(6) if np.linalg.norm(span @ np.eye(6)[i]) > 1 - 1e-9]
    matrix = np.linalg.pinv(geometry)
    matrix = matrix[resolved] if kind == "sensors" else matrix[:, resolved]
    return BankMatrix(name, kind, bank.stage, list(bank.members), [DOF_LABELS[i] for i in resolved], matrix)


# ---------------------------------------------------------------------------------------
def _given_bank(given: BankMatrix, bank, model: Model) -> BankMatrix:
    if list(given.members) != list(bank.members) or given.stage != bank.stage:
        raise model.error(f"the given matrix of bank '{given.name}' is for {given.stage}: "
                          f"{', '.join(given.members)}", f"banks.{given.name}.members",
                          f"{bank.stage}: {', '.join(bank.members)}")
    return given


def _assemble_plant(mech, sensors, actuators, banks, blends, model) -> control.StateSpace:
    mechanical = mech.statespace()
    am, bm, cm, dm = mechanical.A, mechanical.B, mechanical.C, mechanical.D
    nf, ng = len(mech.dofs), len(mech.ground_dofs)
    nm = am.shape[0]
    e = np.linalg.solve(mech.mass, mech.coupling_damping[:nf])     # v = v' - E g

    # Actuators: drive (+ noise) -> filter -> force along their pattern.
    act = [actuators[n] for n in actuators]
    act_blocks = [a.response.matrices() for a in act]
    aa, ba, ca, da = _block_diagonal(act_blocks)
    p_free = np.array([a.pattern[:nf] for a in act]).reshape(-1, nf).T      # nf x na
    p_ground = np.array([a.pattern[nf:] for a in act]).reshape(-1, ng).T   # ng x na
    na, nxa = len(act), aa.shape[0]

    # Sensors: geometric signal z = Z_x x_m + Z_g g, then filter.
    sen = [sensors[n] for n in sensors]
    sen_blocks = [s.response.matrices() for s in sen]
    as_, bs, cs, ds = _block_diagonal(sen_blocks)
    ns, nxs = len(sen), as_.shape[0]
    zx = np.zeros((ns, nm))
    zg = np.zeros((ns, ng))
    for i, s in enumerate(sen):
        if s.velocity:
            zx[i, nf:] = s.pattern[:nf]
            zg[i] = -s.pattern[:nf] @ e
        else:
            zx[i, :nf] = s.pattern[:nf]
            zg[i] = s.pattern[nf:]

    # Inputs: g, F, drives, drive noises, sensor noises.
    n_in = ng + nf + 2 * na + ns
    n_x = nm + nxa + nxs
    a = np.zeros((n_x, n_x))
    b = np.zeros((n_x, n_in))
    xm, xa, xs = slice(0, nm), slice(nm, nm + nxa), slice(nm + nxa, n_x)
    ig, iforce = slice(0, ng), slice(ng, ng + nf)
    idrive, inoise = slice(ng + nf, ng + nf + na), slice(ng + nf + na, ng + nf + 2 * na)
    isn = slice(ng + nf + 2 * na, n_in)
    b_force = bm[:, ng:]                                   # mechanics: force input columns
    a[xm, xm] = am
    a[xm, xa] = b_force @ p_free @ ca
    b[xm, ig] = bm[:, :ng]
    b[xm, iforce] = b_force
    b[xm, idrive] = b[xm, inoise] = b_force @ p_free @ da
    a[xa, xa] = aa
    b[xa, idrive] = b[xa, inoise] = ba
    # z = zx x_m + zg g, so the sensor states follow the mechanics
    a[xs, xm] = bs @ zx
    a[xs, xs] = as_
    b[xs, ig] = bs @ zg

    # Outputs: stage motion, ground forces, sensors.
    c = np.zeros((nf + ng + ns, n_x))
    d = np.zeros((nf + ng + ns, n_in))
    c[:nf + ng, xm] = cm
    d[:nf + ng, ig] = dm[:, :ng]
    d[:nf + ng, iforce] = dm[:, ng:]
    c[nf:nf + ng, xa] = p_ground @ ca                        # the actuators' reactions
    d[nf:nf + ng, idrive] = d[nf:nf + ng, inoise] = p_ground @ da
    c[nf + ng:, xm] = ds @ zx
    c[nf + ng:, xs] = cs
    d[nf + ng:, ig] = ds @ zg
    d[nf + ng:, isn] = np.eye(ns)

    mech_in, mech_out = (list(x) for x in (mechanical.input_labels, mechanical.output_labels))
    inputs = (mech_in + [x.name for x in act] + [f"{x.name}_noise" for x in act]
              + [f"{x.name}_noise" for x in sen])
    outputs = mech_out + [x.name for x in sen]
    states = list(mechanical.state_labels) + [f"{x.name}_state{i}" for x, blk in zip(act, act_blocks)
                                              for i in range(blk[0].shape[0])] + \
        [f"{x.name}_state{i}" for x, blk in zip(sen, sen_blocks) for i in range(blk[0].shape[0])]

    # Banks: extra drive inputs through the drive matrix, extra outputs through sensing.
    for bank in banks.values():
        members = [outputs.index(m) if bank.kind == "sensors" else inputs.index(m) for m in bank.members]
        if bank.kind == "sensors":
            c = np.vstack([c, bank.matrix @ c[members]])
            d = np.vstack([d, bank.matrix @ d[members]])
            outputs += bank.signals
        else:
            b = np.hstack([b, b[:, members] @ bank.matrix])
            d = np.hstack([d, d[:, members] @ bank.matrix])
            inputs += bank.signals

    # Blends: L(s) low + H(s) high, as extra states and one output each (a sensor
    # correction is one too: the sensor + H(s) the seismometer); a blend of blends
    # (position, seismometer and geophone) comes after the blends it takes.
    designed: dict = {}        # optimal pairs by their noises: one design for the sensors alike
    for name, blend in _blend_order(blends):
        for what, signal in blend.inputs.items():
            if signal not in outputs:
                raise model.error(f"{kind_of(blend)} input '{signal}' is not a sensor, sensor-bank output or blend",
                                  f"controls.{name}.{what}", "one of " + ", ".join(outputs[nf + ng:]))
        pair = _blend_pair(name, blend, model, designed)
        rows = [outputs.index(signal) for signal in blend.inputs.values()]
        nb = pair.nstates
        a = np.block([[a, np.zeros((a.shape[0], nb))], [pair.B @ c[rows], pair.A]])
        b = np.vstack([b, pair.B @ d[rows]])
        c = np.block([[c, np.zeros((c.shape[0], nb))],
                      [np.sum(pair.D @ c[rows], axis=0, keepdims=True), np.sum(pair.C, axis=0, keepdims=True)]])
        d = np.vstack([d, np.sum(pair.D @ d[rows], axis=0, keepdims=True)])
        outputs.append(name)
        states += [f"{name}_state{i}" for i in range(nb)]

    return control.ss(a, b, c, d, inputs=inputs, outputs=outputs, states=states, name=model.name)


def _blend_pair(name: str, blend: Blend | Correction, model, designed: dict) -> control.StateSpace:
    """The blend's two filters side by side (two inputs, two outputs): the classical
    pair, or the optimal pair for its noises; a correction's 1 and H (hand-set, or
    designed for its noises). The synthesis (and cvxpy, 0.2 s) is imported only for the
    models that design."""
    if isinstance(blend, Correction):
        if blend.design == "hand-set":
            h = blend.filter.statespace()
        else:
            from .blends import sensor_correction
            h = _designed(name, model, designed, (blend.ground_motion, blend.seismometer_noise, blend.tilt),
                          lambda: sensor_correction(blend.ground_motion, blend.seismometer_noise,
                                                    tilt=blend.tilt).filters[1])
        return control.append(control.ss([], [], [], 1.0), h)
    if blend.design == "classical":
        return control.append(*complementary_pair(blend.crossover_hz, blend.order))
    from .blends import optimal_blend
    band = tuple(float(f) for f in np.ravel(blend.band_hz)) if np.any(blend.band_hz) else None
    return _designed(name, model, designed, (blend.low_noise, blend.high_noise, blend.objective, band),
                     lambda: control.append(*optimal_blend({"low": blend.low_noise, "high": blend.high_noise},
                                                           objective=blend.objective, band_hz=band).filters))


def _designed(name: str, model, designed: dict, asked: tuple, design) -> control.StateSpace:
    """``design()``, made once for each set of noises and objective ``asked`` (the six
    sensors alike share one), its objections located at the law ``name``."""
    key = tuple(map(repr, asked))
    if key not in designed:
        try:
            designed[key] = design()
        except ModelError as err:
            raise model.error(err.message, f"controls.{name}",
                              err.expected or "noise models that are stable and proper") from None
    return designed[key]


def _blend_order(blends: dict[str, Blend | Correction]) -> list[tuple[str, Blend | Correction]]:
    """Blends ordered so that each comes after the blends it takes as inputs (a cycle,
    or an input that is no blend, is left for the caller's check to report)."""
    done: list[tuple[str, Blend | Correction]] = []
    left = dict(blends)
    while left:
        ready = [n for n, bl in left.items() if not (set(bl.inputs.values()) & set(left))]
        for n in ready or list(left):
            done.append((n, left.pop(n)))
    return done


def _block_diagonal(blocks: list[tuple]):
    """SISO blocks (A, B, C, D) side by side, one input and one output per block."""
    sizes = [blk[0].shape[0] for blk in blocks]
    total, count = sum(sizes), len(blocks)
    a, b = np.zeros((total, total)), np.zeros((total, count))
    c, d = np.zeros((count, total)), np.zeros((count, count))
    start = 0
    for i, ((ab, bb, cb, db), k) in enumerate(zip(blocks, sizes)):
        part = slice(start, start + k)
        a[part, part] = ab
        b[part, i] = np.ravel(bb)
        c[i, part] = np.ravel(cb)
        d[i, i] = db[0, 0]
        start += k
    return a, b, c, d


def _check_loops(loops: dict[str, Loop], plant: control.StateSpace, model: Model) -> None:
    outputs, inputs = list(plant.output_labels), list(plant.input_labels)
    for name, loop in loops.items():
        if loop.input not in outputs:
            raise model.error(f"loop input '{loop.input}' is not a signal of the model",
                              f"controls.{name}.input", "a sensor, sensor-bank DOF or blend")
        if loop.output not in inputs:
            raise model.error(f"loop output '{loop.output}' is not a drive of the model",
                              f"controls.{name}.output", "an actuator or actuator-bank DOF")
        if (loop.filter or Filter()).relative_degree < 0:
            raise model.error("the loop filter has more zeros than poles", f"controls.{name}.filter",
                              "a proper filter")


def loop_block(loop: Loop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A control law as SISO matrices (A, B, C, D): gain times its filter."""
    a, b, c, d = (loop.filter or Filter()).matrices()
    return a, b, loop.gain * c, loop.gain * d


def laws_matrices(loops: dict[str, Loop], inputs: Sequence[str], outputs: Sequence[str]):
    """The laws that read one of ``inputs`` and drive one of ``outputs`` as one
    controller (A, B, C, D) from those signals to those (block diagonal in the laws'
    states), the others left out; None when no law does."""
    chosen = [l for l in loops.values() if l.input in inputs and l.output in outputs]
    if not chosen:
        return None
    ak, bk, ck, dk = _block_diagonal([loop_block(l) for l in chosen])
    sy = np.zeros((len(chosen), len(inputs)))
    su = np.zeros((len(outputs), len(chosen)))
    for i, l in enumerate(chosen):
        sy[i, list(inputs).index(l.input)] = 1.0
        su[list(outputs).index(l.output), i] = 1.0
    return ak, bk @ sy, su @ ck, su @ dk @ sy


def close_loops(plant: control.StateSpace, loops: dict[str, Loop]) -> control.StateSpace:
    """Close SISO control laws around a plant: ``u[loop.output] += gain filter y[loop.input]``.

    Exact linear-fractional closure: with the laws' block-diagonal controller K
    (Ak, Bk, Ck, Dk) reading y through a selection Sy and writing u through Su,
    y = Q (C x + D Su Ck xk + D u_ext) with Q = (I - D Su Dk Sy)^-1. The result keeps
    every plant input (as an external input adding to the control) and output, and
    adds each law's output under the law's name."""
    if not loops:
        return plant
    outputs, inputs = list(plant.output_labels), list(plant.input_labels)
    blocks = [loop_block(l) for l in loops.values()]
    ak, bk, ck, dk = _block_diagonal(blocks)
    nl = len(blocks)
    sy = np.zeros((nl, len(outputs)))
    su = np.zeros((len(inputs), nl))
    for i, l in enumerate(loops.values()):
        sy[i, outputs.index(l.input)] = 1.0
        su[inputs.index(l.output), i] = 1.0
    a, b, c, d = plant.A, plant.B, plant.C, plant.D
    dc = su @ dk @ sy
    q = np.linalg.inv(np.eye(len(outputs)) - d @ dc)
    # y = Y_x x + Y_k xk + Y_u u_ext ; u = U_x x + U_k xk + U_u u_ext
    y_x, y_k, y_u = q @ c, q @ d @ su @ ck, q @ d
    u_x, u_k, u_u = dc @ y_x, su @ ck + dc @ y_k, np.eye(len(inputs)) + dc @ y_u
    bky = bk @ sy
    a_cl = np.block([[a + b @ u_x, b @ u_k], [bky @ y_x, ak + bky @ y_k]])
    b_cl = np.vstack([b @ u_u, bky @ y_u])
    w_x, w_k, w_u = dk @ sy @ y_x, ck + dk @ sy @ y_k, dk @ sy @ y_u
    c_cl = np.block([[y_x, y_k], [w_x, w_k]])
    d_cl = np.vstack([y_u, w_u])
    states = list(plant.state_labels) + [f"{name}_state{i}" for name, blk in zip(loops, blocks)
                                         for i in range(blk[0].shape[0])]
    return control.ss(a_cl, b_cl, c_cl, d_cl, inputs=inputs, outputs=outputs + list(loops),
                      states=states, name=f"{plant.name}_closed")
