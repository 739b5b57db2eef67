"""From frequency-response data to modes: one entry point for the whole path.

Identification at one order (:func:`sysid.subspace.identify`), at an order chosen
from the data (the default, :func:`choose_order`) or over a range of orders
(:func:`sysid.subspace.stabilization`), optionally refined (:func:`sysid.refine.refine`),
each mode told physical or spurious and the fit judged channel by channel
(:mod:`sysid.quality`):

- a mode is physical when it is the very pole a recurring cluster of the
  stabilization diagram ended on at the chosen order (in the band, stable, lightly
  damped, recurring with a consistent shape: :func:`sysid.subspace.stabilization`);
- one order given alone cannot show recurrence, so its modes are classified by the
  same diagram over that order and :data:`NEIGHBOURS` orders above it in steps of 2
  (below it, the modes that need every state are missing): a mode is physical when
  it is the nearest, within 1 %, to a physical cluster that the order itself joined
  (one mode a cluster);
- a refined mode is physical when the unrefined mode it came from (within 1 % in
  frequency) was.

Without refinement a physical mode's uncertainty is its spread across the orders of
the diagram; refined, the covariance of the nonlinear fit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import IdentificationError
from .quality import ChannelErrors, channel_errors
from .refine import refine as refine_model
from .subspace import (Identified, Mode, Stabilization, _finite, default_block_rows, identify, modal_parameters,
                       stabilization)

NEIGHBOURS = 2          # orders above a single one that classify its modes (steps of 2)
AUTO_MAX_ORDER = 100    # the highest order the automatic choice looks at (the quads need 52-60)
AUTO_STEP = 4           # orders between the chi2 evaluations above the stable order ...
AUTO_STEPS = 3          # ... and how many of them at most
NOISE_CHI2 = 2.0        # chi2 per point at which a fit has reached the noise
FALLING = 0.1           # a chi2 that falls by less than this fraction per step has levelled off


@dataclass(frozen=True)
class ModalIdentification:
    """An identified model, its modes and which of them are physical."""

    model: Identified
    order: int
    modes: tuple[Mode, ...]
    physical: tuple[bool, ...]
    frf_relative_error: float         # |H_model - H_data| / |H_data| over every point
    points: int
    channel_errors: ChannelErrors
    stabilization: Stabilization | None = None
    refined: bool = False
    note: str = ""                    # e.g. why a refinement was not kept
    order_reason: str = ""            # how the order was chosen
    frequency_hz: np.ndarray | None = None
    inputs: tuple[str, ...] | None = None
    outputs: tuple[str, ...] | None = None

    def to_dict(self) -> dict:
        return {"order": self.order, "order_reason": self.order_reason,
                "frf_relative_error": self.frf_relative_error, "refined": self.refined, "note": self.note,
                "channel_errors": self.channel_errors.to_dict(self.outputs, self.inputs),
                "modes": [{"frequency_hz": m.frequency_hz, "damping_ratio": _finite(m.damping_ratio),
                           "physical": ok, "frequency_sigma_hz": _finite(m.frequency_sigma_hz),
                           "damping_sigma": _finite(m.damping_sigma)}
                          for m, ok in zip(self.modes, self.physical)]}

    def __str__(self) -> str:
        lines = [f"order {self.order}{' (refined)' if self.refined else ''}: relative FRF error "
                 f"{self.frf_relative_error:.3g} over {self.points} points" + (f"; {self.note}" if self.note else "")]
        if self.order_reason:
            lines.append(self.order_reason)
        lines.append(self.channel_errors.summary(self.outputs, self.inputs))
        lines.append(f"{'frequency (Hz)':>15} {'+-':>9} {'damping':>10} {'+-':>9}  physical")
        lines += [f"{m.frequency_hz:>15.5g} {_sigma(m.frequency_sigma_hz):>9} {m.damping_ratio:>10.3g} "
                  f"{_sigma(m.damping_sigma):>9}  {'yes' if ok else 'no'}"
                  for m, ok in zip(self.modes, self.physical)]
        return "\n".join(lines)

    def settled_hz(self) -> np.ndarray:
        """Each mode's frequency (Hz) where its physical cluster of the stabilization
        diagram settled (:attr:`sysid.subspace.StablePole.settled_hz`), the mode's own
        where it has none (an order given alone, a refined model). On the quad (6 top
        drives to 12 stage motions, 300 lines) the chosen order's pole of the test
        mass's x mode sat 5.8e-3 below the truth, pulled by a spurious neighbour; its
        cluster settled within 1e-4."""
        own = np.array([m.frequency_hz for m in self.modes])
        out = own.copy()
        if self.stabilization is None or self.refined:
            return out
        for c in self.stabilization.physical():
            out[np.abs(own / c.frequency_at(self.order) - 1) < 1e-9] = c.settled_hz
        return out

    def plot(self, path=None, band_hz: tuple[float, float] | None = None):
        """The stabilization diagram (an identification over a range of orders, or at an
        order chosen from the data, has one)."""
        if self.stabilization is None:
            raise IdentificationError("one order has no stabilization diagram: identify over a range of orders")
        return self.stabilization.plot(path, band_hz)

    def save(self, path) -> Path:
        """The model as a NumPy ``.npz`` file: A, B, C, D, the input and output names,
        the frequencies (Hz) and the modes (frequency_hz, damping_ratio, their sigmas,
        physical); ``control.ss(*(f[k] for k in "ABCD"))`` loads it into python-control.
        Never overwrites a file."""
        path = Path(path)
        modes = self.modes
        try:
            stream = path.open("xb")
        except FileExistsError:
            raise IdentificationError(f"{path} exists: identified models are never written over") from None
        with stream:
            np.savez(stream, A=self.model.A, B=self.model.B, C=self.model.C, D=self.model.D,
                     inputs=np.array(self.inputs or [f"u{i + 1}" for i in range(self.model.B.shape[1])]),
                     outputs=np.array(self.outputs or [f"y{o + 1}" for o in range(self.model.C.shape[0])]),
                     frequency_hz=np.asarray(self.frequency_hz if self.frequency_hz is not None else []),
                     mode_frequency_hz=np.array([m.frequency_hz for m in modes]),
                     mode_damping_ratio=np.array([m.damping_ratio for m in modes]),
                     mode_frequency_sigma_hz=np.array([m.frequency_sigma_hz for m in modes]),
                     mode_damping_sigma=np.array([m.damping_sigma for m in modes]),
                     mode_physical=np.array(self.physical, bool))
        return path

    def to_statespace(self):
        """The model as a python-control StateSpace with the data's signal names."""
        return self.model.to_statespace(inputs=list(self.inputs) if self.inputs else None,
                                        outputs=list(self.outputs) if self.outputs else None)


def _sigma(x: float) -> str:
    return f"{x:.2g}" if np.isfinite(x) else "-"


def _recurring(modes, stab: Stabilization, order: int, tolerance: float) -> list[bool]:
    """Modes of the model of ``order`` that belong to a physical cluster it joined:
    each cluster's nearest mode within ``tolerance`` (one mode a cluster, so that a
    pole-zero pair of extra states beside a mode is not taken for it)."""
    physical = [False] * len(modes)
    frequencies = np.array([m.frequency_hz for m in modes])
    for c in stab.physical():
        if order in c.orders and len(modes):
            k = int(np.argmin(np.abs(frequencies / c.frequency_at(order) - 1)))
            physical[k] |= bool(abs(frequencies[k] / c.frequency_at(order) - 1) < tolerance)
    return physical


def _with_spread(modes, stab: Stabilization, order: int) -> list[Mode]:
    """The modes of ``order``, the physical ones with their clusters' spread across
    orders as their uncertainty."""
    out = []
    for m in modes:
        near = [c for c in stab.physical() if abs(m.frequency_hz / c.frequency_at(order) - 1) < 1e-9]
        if near:
            m = replace(m, frequency_sigma_hz=near[0].frequency_spread_hz, damping_sigma=near[0].damping_spread)
        out.append(m)
    return out


def _inherited(modes, before, physical_before) -> list[bool]:
    """A refined mode is physical when the unrefined one it came from was."""
    out = []
    for m in modes:
        near = [ok for b, ok in zip(before, physical_before) if abs(m.frequency_hz / b.frequency_hz - 1) < 0.01]
        out.append(bool(near) and any(near))
    return out


def highest_supported_order(frequencies: int, outputs: int, limit: int = AUTO_MAX_ORDER, lowest: int = 2) -> int:
    """The highest order ``limit``, ``limit`` - 2, ... down to ``lowest`` whose default
    block rows the data support (``lowest`` where none is)."""
    top = limit
    while top > lowest and default_block_rows(top, outputs) >= frequencies:
        top -= 2
    return top


def choose_order(stab: Stabilization, chi2) -> tuple[int, str]:
    """The order from the data: the smallest order of the diagram at which every
    physical pole is present (the most of them, where no order has all), then up in
    steps of :data:`AUTO_STEP` while the fit's chi2 per point (``chi2(order)``, NaN
    where the data have no uncertainties: then the first order stands) is above the
    noise (:data:`NOISE_CHI2`) and still falls by :data:`FALLING` a step,
    :data:`AUTO_STEPS` steps at most. Returns the order and why, in words."""
    physical = stab.physical()
    present = [sum(n in c.orders for c in physical) for n in stab.orders]
    best = max(present) if present else 0
    start = stab.orders[present.index(best)] if physical else stab.orders[-1]
    why = (f"order chosen from the stabilization diagram over orders {stab.orders[0]}-{stab.orders[-1]}: "
           + (f"all {len(physical)} physical poles are present from order {start}" if best == len(physical) and physical
              else f"{best} of its {len(physical)} physical poles at most, first at order {start}" if physical
              else "no pole recurs, the highest order is kept"))
    order, value = start, chi2(start)
    if not np.isfinite(value):
        return order, why + "; no uncertainties, so the fit is not judged against the noise"
    for _ in range(AUTO_STEPS):
        following = order + AUTO_STEP
        if value <= NOISE_CHI2 or following not in stab.orders:
            break
        next_value = chi2(following)
        if next_value > (1 - FALLING) * value:
            why += f"; chi2 per point {value:.3g} at order {order}, {next_value:.3g} at {following}: levelled off"
            break
        order, value = following, next_value
    else:
        why += f"; chi2 per point {value:.3g} at order {order}, still falling at the last step taken"
    if value <= NOISE_CHI2:
        why += f"; chi2 per point {value:.3g} at order {order}: at the noise"
    return order, why


def identify_modes(freqs_hz: np.ndarray, response: np.ndarray, uncertainty: np.ndarray | None = None, *,
                   order: int | None = None, orders: range | None = None, refine: bool = False,
                   sample_rate: float | None = None, weighting: str = "covariance",
                   inputs=None, outputs=None, max_order: int = AUTO_MAX_ORDER) -> ModalIdentification:
    """Identify ``response[f, output, input]`` at one ``order``, over ``orders`` (the
    model of the highest), or, with neither, at the order :func:`choose_order` picks
    from a diagram up to :data:`AUTO_MAX_ORDER`; refine it if asked, classify its
    modes and judge its channels. Frequencies at which any channel is non-finite or
    unmeasured (infinite uncertainty) are left out. ``inputs`` / ``outputs``: the
    channels' names, for the result's text, JSON and file. ``max_order``: the top of
    the automatic choice's diagram (a caller that knows how many modes to expect
    spares the orders far above them)."""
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
    if not np.any(h):
        raise IdentificationError("the response is zero at every frequency: nothing to identify")
    reason = ""
    if order is None:
        top = highest_supported_order(len(f), h.shape[1], max_order) if orders is None else max(orders)
        stab = stabilization(f, h, orders if orders is not None else range(2, top + 1, 2), uncertainty=sigma,
                             sample_rate=sample_rate, weighting=weighting)
        models = {}

        def chi2(n: int) -> float:
            models[n] = stab.model(n)
            return channel_errors(models[n].response(f), h, sigma).median_chi2       # NaN without uncertainties

        if orders is not None:
            chosen = stab.orders[-1]
            models[chosen] = stab.model(chosen)
        else:
            chosen, reason = choose_order(stab, chi2)
        model = models[chosen]
        modes = modal_parameters(model)
        physical = _recurring(modes, stab, chosen, 1e-9)          # the very pole of the cluster at that order
        modes = _with_spread(modes, stab, chosen)
    else:
        chosen = order
        model = identify(f, h, chosen, uncertainty=sigma, sample_rate=sample_rate, weighting=weighting)
        modes = modal_parameters(model)
        # the orders above, as far as the data supports them (the order itself it does)
        top = highest_supported_order(len(f), h.shape[1], chosen + 2 * NEIGHBOURS, lowest=chosen)
        stab = stabilization(f, h, range(chosen, top + 1, 2), uncertainty=sigma,
                             sample_rate=sample_rate, weighting=weighting)
        physical = _recurring(modes, stab, chosen, 0.01)
    note = ""
    refined = False
    if refine:
        result = refine_model(model, f, h, sigma)
        note, refined = result.note, result.improved
        if refined:
            physical = _inherited(result.modes, modes, physical)
            model, modes = result.model, result.modes
    prediction = model.response(f)
    error = float(np.linalg.norm(prediction - h) / np.linalg.norm(h))
    return ModalIdentification(model, chosen, tuple(modes), tuple(physical), error, h.size,
                               channel_errors(prediction, h, sigma), stab if order is None else None, refined,
                               note, reason, f, tuple(inputs) if inputs is not None else None,
                               tuple(outputs) if outputs is not None else None)
