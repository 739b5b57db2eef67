"""From frequency-response data to modes: one entry point for the whole path.

Identification at one order (:func:`sysid.subspace.identify`) or over a range of
orders (:func:`sysid.subspace.stabilization`), optionally refined
(:func:`sysid.refine.refine`), and each mode told physical or spurious:

- over a range of orders, a mode is physical when it is the very pole a recurring
  cluster of the stabilization diagram ended on at the highest order;
- at a single order recurrence cannot be seen, so the test is the one part of the
  diagram's that one order allows: stable and lightly damped
  (:data:`sysid.subspace.PHYSICAL_DAMPING`);
- either way, a pole outside the band of the data is not physical: the data cannot
  tell it from a term that fits the band's edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import IdentificationError
from .refine import refine as refine_model
from .subspace import PHYSICAL_DAMPING, Identified, Mode, Stabilization, identify, modal_parameters, stabilization

DEFAULT_ORDER = 20


@dataclass(frozen=True)
class ModalIdentification:
    """An identified model, its modes and which of them are physical."""

    model: Identified
    order: int
    modes: tuple[Mode, ...]
    physical: tuple[bool, ...]
    frf_relative_error: float         # |H_model - H_data| / |H_data| over every point
    points: int
    stabilization: Stabilization | None = None
    refined: bool = False
    note: str = ""                    # e.g. why a refinement was not kept

    def to_dict(self) -> dict:
        return {"order": self.order, "frf_relative_error": self.frf_relative_error, "refined": self.refined,
                "note": self.note,
                "modes": [{"frequency_hz": m.frequency_hz, "damping_ratio": _finite(m.damping_ratio),
                           "physical": ok, "frequency_sigma_hz": _finite(m.frequency_sigma_hz),
                           "damping_sigma": _finite(m.damping_sigma)}
                          for m, ok in zip(self.modes, self.physical)]}

    def __str__(self) -> str:
        lines = [f"order {self.order}{' (refined)' if self.refined else ''}: relative FRF error "
                 f"{self.frf_relative_error:.3g} over {self.points} points" + (f"; {self.note}" if self.note else ""),
                 f"{'frequency (Hz)':>15} {'damping':>10}  physical"]
        lines += [f"{m.frequency_hz:>15.5g} {m.damping_ratio:>10.3g}  {'yes' if ok else 'no'}"
                  for m, ok in zip(self.modes, self.physical)]
        return "\n".join(lines)

    def plot(self, path=None, band_hz: tuple[float, float] | None = None):
        """The stabilization diagram (an identification over a range of orders has one)."""
        if self.stabilization is None:
            raise IdentificationError("one order has no stabilization diagram: identify over a range of orders")
        return self.stabilization.plot(path, band_hz)


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _lightly_damped(mode: Mode, band: tuple[float, float]) -> bool:
    return bool(0 < mode.damping_ratio < PHYSICAL_DAMPING and band[0] <= mode.frequency_hz <= band[1])


def identify_modes(freqs_hz: np.ndarray, response: np.ndarray, uncertainty: np.ndarray | None = None, *,
                   order: int | None = None, orders: range | None = None, refine: bool = False,
                   sample_rate: float | None = None) -> ModalIdentification:
    """Identify ``response[f, output, input]`` at one ``order`` (default
    :data:`DEFAULT_ORDER`) or over ``orders`` (the model of the highest), refine it if
    asked, and classify its modes. Frequencies at which any channel is non-finite or
    unmeasured (infinite uncertainty) are left out."""
    if order is not None and orders is not None:
        raise IdentificationError("give an order or a range of orders, not both")
    f = np.asarray(freqs_hz, dtype=float)
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.diff(f) > 0)):
        raise IdentificationError("identification needs finite, positive, increasing frequencies (Hz)")
    h = np.asarray(response, dtype=complex)
    measured = np.all(np.isfinite(h), axis=(1, 2))
    if uncertainty is not None:
        measured &= np.all(np.isfinite(uncertainty), axis=(1, 2))
    f, h = f[measured], h[measured]
    sigma = None if uncertainty is None else np.asarray(uncertainty, dtype=float)[measured]
    band = (float(f.min()), float(f.max()))
    stab = None
    if orders is not None:
        stab = stabilization(f, h, orders, uncertainty=sigma, sample_rate=sample_rate)
        chosen = stab.orders[-1]
        model = stab.model(chosen)
        ends = [c.frequency_hz for c in stab.physical() if c.orders[-1] == chosen]
        modes = modal_parameters(model)
        physical = [any(abs(m.frequency_hz / e - 1) < 1e-12 for e in ends) and band[0] <= m.frequency_hz <= band[1]
                    for m in modes]
    else:
        chosen = order if order is not None else DEFAULT_ORDER
        model = identify(f, h, chosen, uncertainty=sigma, sample_rate=sample_rate)
        modes = modal_parameters(model)
        physical = [_lightly_damped(m, band) for m in modes]
    note = ""
    if refine:
        refined = refine_model(model, f, h, sigma)
        note = refined.note
        if refined.improved:
            model, modes = refined.model, refined.modes
            physical = [_lightly_damped(m, band) for m in modes]
    error = float(np.linalg.norm(model.response(f) - h) / np.linalg.norm(h))
    return ModalIdentification(model, chosen, tuple(modes), tuple(physical), error, h.size, stab,
                               refine and refined.improved, note)
