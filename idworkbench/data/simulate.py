"""The measurement simulator: make transfer-function data the way a real one is made.

Each drive (an input signal) is excited in turn with periodic broadband noise: one
period of a random-phase multisine covering the band, repeated, as a DTT periodic
injection does. The records are the model's steady-state response at the sample
times, exact for the continuous-time model (each excited line is H(j w) times the
excitation; nothing is excited above the band, so nothing aliases and no hold
distorts the response), plus each sensor's modelled noise (its noise input, shaped by
its ASD model, carried through the model) and optional white readout noise, in the
time domain. The transfer functions and coherence are then estimated from the records
by H1 over one-period rectangular segments (no leakage), one average per period.
Hidden-effect test data is made by changing the built hardware first
(:func:`measure_model`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ..limits import check_allocation
from ..model.elements import Value
from ..model.model import Model
from ..physics.assembly import freeze_design
from ..system.signals import System, build
from .measurement import TransferData, h1_estimate


def measure_model(model: Model, changes: Mapping[str, Value] | None = None, *,
                  inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                  **options) -> TransferData:
    """A simulated measurement of hardware built to ``model``'s design and then
    differing from it by ``changes`` (the hidden effect: wires keep their nominal cut,
    so a heavier stage sags), driving ``inputs`` (default: every actuator) and
    recording ``outputs`` (default: every sensor). ``options`` are those of
    :func:`simulate_measurement`; the changes are recorded in the metadata."""
    changes = dict(changes or {})
    if changes:
        model = freeze_design(model).with_values(changes)
    system = build(model)
    data = simulate_measurement(system, list(inputs or system.actuators), list(outputs or system.sensors), **options)
    return dataclasses.replace(data, metadata={**data.metadata, "set": {k: str(v) for k, v in changes.items()}})


def simulate_measurement(system: System, inputs: Sequence[str], outputs: Sequence[str], *,
                         band_hz: tuple[float, float] = (0.1, 100.0), resolution_hz: float | None = None,
                         averages: int = 20, readout_noise: float = 0.0, sensor_noise: float = 1.0,
                         drive_rms: float = 1.0, closed: bool = False, seed: int = 0) -> TransferData:
    """Simulated measurement of ``inputs`` -> ``outputs``.

    ``band_hz``: the band the data should cover (sets the sample rate to 4x the top and
    the resolution to the bottom unless ``resolution_hz`` is given). ``averages``:
    Welch segments per record. ``readout_noise``: extra white noise at each output,
    as a fraction of that output's RMS in the record. ``sensor_noise`` scales the
    sensors' own noise models (0 turns them off). ``drive_rms``: excitation RMS in
    drive units."""
    rng = np.random.default_rng(seed)
    df = resolution_hz or band_hz[0]
    fs = 2 ** int(np.ceil(np.log2(4 * band_hz[1])))
    period = 2 ** int(np.ceil(np.log2(fs / df)))           # samples per period (and segment)
    check_allocation("the simulated records", len(inputs) * period * averages * (len(inputs) + len(outputs)), 8,
                     expected="fewer averages, a coarser resolution or a narrower band")
    lines = np.fft.rfftfreq(period, 1 / fs)
    excited = (lines >= band_hz[0] * 0.999) & (lines <= band_hz[1] * 1.001)
    noise_inputs = [f"{o}_noise" for o in outputs if o in system.sensors]
    response = system.response(list(inputs), list(outputs), lines[excited], closed=closed)

    samples = period * averages
    drive_records = np.zeros((len(inputs), samples, len(inputs)))
    output_records = np.zeros((len(inputs), samples, len(outputs)))
    for k in range(len(inputs)):
        # one period of flat-spectrum random-phase excitation with the requested RMS
        spectrum = np.zeros(len(lines), complex)
        spectrum[excited] = np.exp(2j * np.pi * rng.random(excited.sum()))
        one_period = np.fft.irfft(spectrum, n=period)
        scale = drive_rms / np.std(one_period)
        spectrum *= scale
        drive = np.tile(one_period * scale, averages)
        y_spectrum = np.zeros((len(lines), len(outputs)), complex)
        y_spectrum[excited] = response[:, :, k] * spectrum[excited, None]
        y = np.tile(np.fft.irfft(y_spectrum, n=period, axis=0), (averages, 1))
        y += _sensor_noise(system, noise_inputs, list(outputs), samples, fs, sensor_noise, closed, rng)
        if readout_noise > 0:
            y += readout_noise * np.std(y, axis=0) * rng.standard_normal(y.shape)
        drive_records[k, :, k] = drive
        output_records[k] = y
    data = h1_estimate(drive_records, output_records, fs, nperseg=period, window="boxcar", overlap=0.0,
                       input_names=inputs, output_names=outputs, excited=range(len(inputs)),
                       metadata={"simulated_from": system.model.name, "closed_loop": closed, "seed": seed,
                                 "readout_noise": readout_noise, "sensor_noise": sensor_noise,
                                 "excitation": "periodic random-phase multisine"})
    band = data.select(band_hz=(band_hz[0] * 0.999, band_hz[1] * 1.001))
    signals_in, signals_out = system.signals()
    units_out = {s.name: s.unit for s in signals_out}
    units_in = {s.name: s.unit for s in signals_in}
    return TransferData(band.frequency_hz, band.response, band.outputs, band.inputs, band.uncertainty,
                        band.coherence, band.averages, [units_out.get(o, "") for o in outputs],
                        [units_in.get(i, "") for i in inputs], band.metadata)


def _sensor_noise(system: System, noise_inputs: list[str], outputs: list[str], samples: int,
                  fs: float, level: float, closed: bool, rng) -> np.ndarray:
    """Each sensor's own noise, shaped by its ASD model and carried through the model
    (through the loops, when they are closed), as time series (samples x outputs)."""
    total = np.zeros((samples, len(outputs)))
    active = [n for n in noise_inputs if system.sensors[n[: -len("_noise")]].noise.asd > 0]
    if not active or level == 0:
        return total
    f = np.fft.rfftfreq(samples, 1 / fs)[1:]
    paths = system.response(active, outputs, f, closed=closed)          # lines x outputs x noises
    for j, name in enumerate(active):
        asd = system.sensors[name[: -len("_noise")]].noise(f)
        # white unit-variance noise has ASD sqrt(2 / fs); shape it by the ASD model
        spectrum = np.fft.rfft(rng.standard_normal(samples))[1:] * asd / np.sqrt(2 / fs)
        full = np.zeros((len(f) + 1, len(outputs)), complex)
        full[1:] = spectrum[:, None] * paths[:, :, j]
        total += level * np.fft.irfft(full, n=samples, axis=0)
    return total
