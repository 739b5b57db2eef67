"""From frequency-response data to modes: one entry point for the whole path.

Identification at one order (:func:`sysid.subspace.identify`) or over a range of
orders (:func:`sysid.subspace.stabilization`), optionally refined
(:func:`sysid.refine.refine`), and each mode told physical or spurious:

- a mode is physical when it is the very pole a recurring cluster of the
  stabilization diagram ended on at the highest order (in the band, stable, lightly
  damped, recurring with a consistent shape: :func:`sysid.subspace.stabilization`);
- one order alone cannot show recurrence, so the modes of a single-order model are
  classified by the same diagram over that order and :data:`NEIGHBOURS` orders above it
  in steps of 2 (below it, the modes that need every state are missing): a mode is
  physical when it lies within 1 % of a physical cluster that the order itself joined;
- a refined mode is physical when the unrefined mode it came from (within 1 % in
  frequency) was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import IdentificationError
from .refine import refine as refine_model
from .subspace import (Identified, Mode, Stabilization, default_block_rows, identify, modal_parameters,
                       stabilization)

DEFAULT_ORDER = 20
NEIGHBOURS = 2          # orders above a single one that classify its modes (steps of 2)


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


def _recurring(modes, stab: Stabilization, order: int, tolerance: float) -> list[bool]:
    """Modes of the model of ``order`` that belong to a physical cluster it joined."""
    seen = [c.frequency_hz for c in stab.physical() if order in c.orders]
    return [any(abs(m.frequency_hz / e - 1) < tolerance for e in seen) for m in modes]


def _inherited(modes, before, physical_before) -> list[bool]:
    """A refined mode is physical when the unrefined one it came from was."""
    out = []
    for m in modes:
        near = [ok for b, ok in zip(before, physical_before) if abs(m.frequency_hz / b.frequency_hz - 1) < 0.01]
        out.append(bool(near) and any(near))
    return out


def identify_modes(freqs_hz: np.ndarray, response: np.ndarray, uncertainty: np.ndarray | None = None, *,
                   order: int | None = None, orders: range | None = None, refine: bool = False,
                   sample_rate: float | None = None, weighting: str = "covariance") -> ModalIdentification:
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
    explicit = orders is not None
    if explicit:
        stab = stabilization(f, h, orders, uncertainty=sigma, sample_rate=sample_rate, weighting=weighting)
        chosen = stab.orders[-1]
        model = stab.model(chosen)
        modes = modal_parameters(model)
        physical = _recurring(modes, stab, chosen, 1e-12)          # the very pole the cluster ended on
    else:
        chosen = order or DEFAULT_ORDER
        model = identify(f, h, chosen, uncertainty=sigma, sample_rate=sample_rate, weighting=weighting)
        modes = modal_parameters(model)
        # the orders above, as far as the data supports them (the order itself it does)
        top = chosen + 2 * NEIGHBOURS
        while top > chosen and default_block_rows(top, h.shape[1]) >= len(f):
            top -= 2
        around = stabilization(f, h, range(chosen, top + 1, 2), uncertainty=sigma,
                               sample_rate=sample_rate, weighting=weighting)
        physical = _recurring(modes, around, chosen, 0.01)
    note = ""
    if refine:
        refined = refine_model(model, f, h, sigma)
        note = refined.note
        if refined.improved:
            physical = _inherited(refined.modes, modes, physical)
            model, modes = refined.model, refined.modes
    error = float(np.linalg.norm(model.response(f) - h) / np.linalg.norm(h))
    return ModalIdentification(model, chosen, tuple(modes), tuple(physical), error, h.size,
                               stab if explicit else None, refine and refined.improved, note)
