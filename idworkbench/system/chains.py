"""Measurement chains as frequency responses on a built system's signals.

A chain (:class:`idworkbench.model.elements.Chain`) is outside the model's states: a
pure delay or a digital filter has no finite state-space form, and a chain is what
the measurement passes through, not part of the physics that feedback acts on. So
each is a factor on the transfer functions through its signal, exact at every
frequency: the system's ``response`` applies it to the chain's own signal name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import unknown_name
from ..model.elements import Chain, Resonance
from ..model.model import Model

TWO_PI = 2 * np.pi


@dataclass(frozen=True)
class MeasuredChain:
    """A compiled chain: the model signal it is on, on which side, and its numbers."""

    name: str
    signal: str
    on_input: bool           # a drive's chain (data excitation -> model input), else an output's
    chain: Chain             # evaluated: numbers, filters and the Foton module read
    resonances: tuple[Resonance, ...] = field(default=())     # the model's resonances in it, evaluated

    def leak(self, freq_hz: np.ndarray) -> np.ndarray:
        """The leak's share at ``freq_hz``: flat, or inductive above its corner."""
        c = self.chain
        if not c.leak_corner_hz:
            return np.full(np.shape(freq_hz), float(c.leak_gain), complex)
        x = 1j * np.asarray(freq_hz, dtype=float) / c.leak_corner_hz
        return c.leak_gain * x / (1 + x)

    @property
    def delay_s(self) -> float:
        """The chain's whole pure delay (s)."""
        c = self.chain
        return c.delay + (c.delay_samples / c.sample_rate_hz if c.delay_samples else 0.0)

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        """The chain's factor at ``freq_hz`` (Hz), as the formula of Chain says."""
        c = self.chain
        f = np.asarray(freq_hz, dtype=float)
        s = 1j * TWO_PI * f
        converter = 1.0 if not c.counts_per_volt else (1 / c.counts_per_volt if self.on_input else c.counts_per_volt)
        h = c.gain * converter * np.exp(-s * self.delay_s) / (1 + s * c.time_constant)
        if c.filter is not None:
            h = h * c.filter.response(f)
        if c.foton is not None:
            h = h * c.foton.response(f)
        if c.stage_zero_hz > 0:
            h = h * (1 + s / (TWO_PI * c.stage_zero_hz)) / (1 + s / (TWO_PI * c.stage_pole_hz))
        for r in self.resonances:
            h = h * _resonant(s, r.antiresonance_hz, r.antiresonance_q) / _resonant(s, r.frequency_hz, r.q)
        if c.loop is not None:
            h = h * self._readout(f, s)
        return h

    def _readout(self, f: np.ndarray, s: np.ndarray) -> np.ndarray:
        """What the loop does to the readout: 1 / (1 + G), or, calibrated, 1 + e G / (1 + G)."""
        c = self.chain
        g = c.loop.response(f) * np.exp(-s * c.loop_delay)
        if not c.loop_calibrated:
            return 1 / (1 + g)
        error = np.exp(s * c.calibration_actuation_delay) / (1 + c.calibration_actuation_error) - 1
        return 1 + error * g / (1 + g)


def _resonant(s: np.ndarray, f_hz: float, q: float) -> np.ndarray:
    w = TWO_PI * f_hz
    return 1 + s / (w * q) + (s / w) ** 2


def compile_chains(chains: Mapping[str, Chain], resonances: Mapping[str, Resonance], inputs: Sequence[str],
                   outputs: Sequence[str], model: Model) -> dict[str, MeasuredChain]:
    """The model's chains (with their resonances) on the plant's ``inputs`` and
    ``outputs`` (their labels); a chain on no signal of the plant, or named like one,
    is an error at its key."""
    out = {}
    for name, chain in chains.items():
        key = f"chains.{name}"
        if name in inputs or name in outputs:
            raise model.error(f"chain '{name}' has the name of a model signal", key,
                              "a name of its own: it becomes the signal that the data's channel maps to")
        if chain.signal not in inputs and chain.signal not in outputs:
            err = unknown_name("model signal for the chain", chain.signal, [*inputs, *outputs])
            raise model.error(err.message, f"{key}.signal", err.expected)
        on_input = chain.signal in inputs
        side = inputs if on_input else outputs
        if chain.leak_signal is not None and (chain.leak_signal not in side or chain.leak_signal == chain.signal):
            err = unknown_name(f"model {'input' if on_input else 'output'} for the chain's leak", chain.leak_signal,
                               [n for n in side if n != chain.signal])
            raise model.error(err.message, f"{key}.leak_signal", err.expected)
        out[name] = MeasuredChain(name, chain.signal, on_input, chain,
                                  tuple(r for r in resonances.values() if r.chain == name))
    return out
