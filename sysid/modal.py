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

Where the chosen model's rank-one realization of its poles (one shape and one
participation a pole) misses the noise, the same poles are realized from their free
residues, each at the rank the data ask for (:func:`sysid.realization.residue_realization`),
and that model is kept where it fits better. Every result carries its
:class:`Verdict`: at the noise or not (chi2 per point over every judged channel), the
channels and bands that miss it, unstable poles, and drives whose responses the model
does not carry.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import IdentificationError
from .quality import ChannelErrors, channel_errors
from .refine import refine as refine_model
from .scaling import channel_scaling
from .subspace import Identified, Mode, Stabilization, _finite, default_block_rows, identify, modal_parameters, stabilization

NEIGHBOURS = 2          # orders above a single one that classify its modes (steps of 2)
AUTO_MAX_ORDER = 100    # the highest order the automatic choice looks at (the quads need 52-60)
AUTO_STEP = 4           # orders between the chi2 evaluations above the stable order ...
AUTO_STEPS = 3          # ... and how many of them at most
NOISE_CHI2 = 2.0        # chi2 per point at which a fit has reached the noise
CONSISTENT_CHI2 = 3.0   # a model above this chi2 per point (every judged channel) is not at the noise
UNFITTED = 0.5          # a drive whose every judged channel misses by more than this (relative) is not fitted
BANDS = 8               # log-spaced bands in which a model's misfit is located
FALLING = 0.1           # a chi2 that falls by less than this fraction per step has levelled off


@dataclass(frozen=True)
class Verdict:
    """Whether an identified model can be trusted, in the data's own terms."""

    chi2: float                            # per point, over every judged channel (NaN: no uncertainties)
    consistent: bool | None                # at the noise (None: no uncertainties to judge by)
    poor_channels: tuple[str, ...]         # output/input of the channels far from their noise
    bands: tuple[tuple[float, float, float], ...]   # (low Hz, high Hz, chi2 per point) above the noise
    unstable_hz: tuple[float, ...]         # frequencies of the poles in the right half-plane
    unfitted_inputs: tuple[str, ...]       # drives whose every judged channel misses by more than UNFITTED

    @property
    def stable(self) -> bool:
        return not self.unstable_hz

    def words(self) -> str:
        """The verdict in one phrase, for the summary line."""
        if self.consistent is None:
            parts = ["not judged against the noise (no uncertainties)"]
        elif self.consistent:
            parts = [f"at the noise (chi2 per point {self.chi2:.3g})"]
        else:
            where = ", ".join(f"{lo:.3g}-{hi:.3g} Hz ({c:.3g})" for lo, hi, c in self.bands[:3])
            parts = [f"NOT at the noise (chi2 per point {self.chi2:.3g} > {CONSISTENT_CHI2:g}"
                     + (f"; worst bands {where}" if where else "")
                     + (f"; worst channels {', '.join(self.poor_channels[:3])}" if self.poor_channels else "") + ")"]
        if self.unfitted_inputs:
            parts.append(f"ERROR: the responses to {', '.join(self.unfitted_inputs)} are not fitted")
        if self.unstable_hz:
            parts.append(f"UNSTABLE: poles in the right half-plane at {len(self.unstable_hz)} frequencies ("
                         + ", ".join(f"{f:.4g}" for f in self.unstable_hz[:4]) + " Hz)")
        return "; ".join(parts)

    def to_dict(self) -> dict:
        return {"consistent": self.consistent, "chi2": _finite(self.chi2), "consistent_chi2": CONSISTENT_CHI2,
                "poor_channels": list(self.poor_channels),
                "bands": [{"low_hz": lo, "high_hz": hi, "chi2": c} for lo, hi, c in self.bands],
                "stable": self.stable, "unstable_hz": list(self.unstable_hz),
                "unfitted_inputs": list(self.unfitted_inputs)}


def verdict(model: Identified, f: np.ndarray, h: np.ndarray, sigma: np.ndarray | None, errors: ChannelErrors,
            inputs=None, outputs=None) -> Verdict:
    """The :class:`Verdict` of ``model`` on the data ``h[f, o, i]`` it was fitted to."""
    poles = model.poles()          # continuous (a sampled model's zero-order-hold equivalent)
    unstable = poles[poles.real > 0]
    unstable_hz = tuple(sorted({round(float(abs(p) / (2 * np.pi)), 12) for p in unstable}))
    name_out = (lambda o: outputs[o]) if outputs is not None else (lambda o: f"y{o + 1}")
    name_in = (lambda i: inputs[i]) if inputs is not None else (lambda i: f"u{i + 1}")
    unfitted = tuple(name_in(i) for i in range(h.shape[2])
                     if errors.judged[:, i].any() and np.all(errors.error[errors.judged[:, i], i] > UNFITTED))
    if sigma is None or not errors.judged.any():
        return Verdict(float("nan"), None, (), (), unstable_hz, unfitted)
    chi2 = errors.mean_chi2
    poor = tuple(f"{name_out(o)}/{name_in(i)}" for o, i in sorted(errors.poor(), key=lambda k: -errors.chi2[k]))
    bands = ()
    if chi2 > CONSISTENT_CHI2:
        misfit = _point_chi2(model.response(f), h, sigma, errors.judged)
        edges = np.geomspace(f[0], f[-1] * (1 + 1e-12), BANDS + 1)
        found = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            inside = (f >= lo) & (f < hi)
            if inside.any() and misfit[inside].mean() > CONSISTENT_CHI2:
                found.append((float(lo), float(hi), float(misfit[inside].mean())))
        bands = tuple(sorted(found, key=lambda b: -b[2]))
    return Verdict(chi2, bool(chi2 <= CONSISTENT_CHI2 and not unfitted), poor, bands, unstable_hz, unfitted)


def _point_chi2(prediction, h, sigma, judged) -> np.ndarray:
    """Each frequency's chi2 per point over the judged channels, each point's noise
    taken as identification takes it (:mod:`sysid.scaling`)."""
    scaling = channel_scaling(h)
    noise = scaling.noise(scaling.scale(h), sigma)
    misfit = np.abs(scaling.scale(prediction - h)) ** 2 / np.maximum(noise, 1e-300) ** 2
    return misfit[:, judged].mean(axis=1)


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
    verdict: Verdict | None = None

    def to_dict(self) -> dict:
        return {"order": self.order, "states": self.model.order, "order_reason": self.order_reason,
                **(self.verdict.to_dict() if self.verdict is not None else {}),
                "frf_relative_error": self.frf_relative_error, "refined": self.refined, "note": self.note,
                "channel_errors": self.channel_errors.to_dict(self.outputs, self.inputs),
                "modes": [{"frequency_hz": m.frequency_hz, "damping_ratio": _finite(m.damping_ratio),
                           "physical": ok, "frequency_sigma_hz": _finite(m.frequency_sigma_hz),
                           "damping_sigma": _finite(m.damping_sigma)}
                          for m, ok in zip(self.modes, self.physical)]}

    def __str__(self) -> str:
        states = f" ({self.model.order} states)" if self.model.order != self.order else ""
        lines = [f"order {self.order}{states}{' (refined)' if self.refined else ''}: "
                 + (f"{self.verdict.words()}; " if self.verdict is not None else "")
                 + f"relative FRF error {self.frf_relative_error:.3g} over {self.points} points; "
                 + f"{sum(self.physical)} of {len(self.modes)} modes physical"
                 + (" (none: what was fitted may be noise)" if self.modes and not any(self.physical) else "")
                 + (f"; {self.note}" if self.note else "")]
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
                   inputs=None, outputs=None, max_order: int = AUTO_MAX_ORDER,
                   residue_ranks: bool = True) -> ModalIdentification:
    """Identify ``response[f, output, input]`` at one ``order``, over ``orders`` (the
    model of the highest), or, with neither, at the order :func:`choose_order` picks
    from a diagram up to :data:`AUTO_MAX_ORDER`; refine it if asked, classify its
    modes and judge its channels. Frequencies at which any channel is non-finite or
    unmeasured (infinite uncertainty) are left out. ``inputs`` / ``outputs``: the
    channels' names, for the result's text, JSON and file. ``max_order``: the top of
    the automatic choice's diagram (a caller that knows how many modes to expect
    spares the orders far above them). ``residue_ranks``: where the rank-one model
    misses the noise, try its poles at their residues' ranks (False: the rank-one
    realization only, one state a pole)."""
    if order is not None and orders is not None:
        raise IdentificationError("give an order or a range of orders, not both")
    f = np.asarray(freqs_hz, dtype=float)
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.diff(f) > 0)):
        raise IdentificationError("identification needs finite, positive, increasing frequencies (Hz)")
    h = np.asarray(response, dtype=complex)
    measured = np.all(np.isfinite(h), axis=(1, 2))
    if uncertainty is not None:
        uncertainty = np.asarray(uncertainty, dtype=float)
        bad = np.argwhere(uncertainty <= 0)              # NaN or infinite: a point not measured
        if len(bad):
            k, o, i = bad[0]
            raise IdentificationError(f"uncertainty[{k}, {o}, {i}] (at {f[k]:.6g} Hz) is {uncertainty[k, o, i]:g}: "
                                      "a relative standard uncertainty is above zero "
                                      "(NaN or infinite for a point not measured)")
        measured &= np.all(np.isfinite(uncertainty), axis=(1, 2))
    if not np.any(measured):
        raise IdentificationError("nothing to judge: no frequency has a finite response and a finite uncertainty "
                                  "in every channel")
    f, h = f[measured], h[measured]
    sigma = None if uncertainty is None else uncertainty[measured]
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
            return channel_errors(models[n].response(f), h, sigma).mean_chi2       # NaN without uncertainties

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
    if sigma is not None:
        model, modes, physical, note = _realized(model, modes, physical, f, h, sigma, order is None and stab,
                                                 (chosen, sample_rate, weighting), residue_ranks)
    refined = False
    if refine:
        result = refine_model(model, f, h, sigma)
        note, refined = "; ".join(filter(None, (note, result.note))), result.improved
        if refined:
            physical = _inherited(result.modes, modes, physical)
            model, modes = result.model, result.modes
    prediction = model.response(f)
    error = float(np.linalg.norm(prediction - h) / np.linalg.norm(h))
    errors = channel_errors(prediction, h, sigma)
    return ModalIdentification(model, chosen, tuple(modes), tuple(physical), error, h.size, errors,
                               stab if order is None else None, refined, note, reason, f,
                               tuple(inputs) if inputs is not None else None,
                               tuple(outputs) if outputs is not None else None,
                               verdict(model, f, h, sigma, errors, inputs, outputs))


def _realized(model, modes, physical, f, h, sigma, stab, identify_args, residue_ranks: bool):
    """The best realization of the chosen order's poles: as identified (rank one a
    pole; poles in the right half-plane stay, and the verdict says so), or, where that
    misses the noise (chi2 per point above :data:`NOISE_CHI2` over every judged
    channel), the same poles, unstable ones reflected, at their residues' ranks, kept
    where the misfit falls by more than the parameters the extra states add. (Reflected
    in a rank-one model that is at the noise, two spare poles of the lossless quad
    beside true modes had looked like two more lightly damped modes.) Returns the
    model, its modes and which are physical, and a note."""
    order, sample_rate, weighting = identify_args

    def realize(ranks: bool, stable: bool):
        if stab:
            return stab.model(order, residue_ranks=ranks, stable=stable)
        return identify(f, h, order, uncertainty=sigma, sample_rate=sample_rate, weighting=weighting,
                        residue_ranks=ranks, stable=stable)

    before = channel_errors(model.response(f), h, sigma)
    notes = []
    unstable = int(np.sum(model.poles().real > 0))
    if residue_ranks and before.mean_chi2 > NOISE_CHI2:
        ranked = realize(True, True)
        after = channel_errors(ranked.response(f), h, sigma)
        # Akaike's criterion: the misfit (sum over points of |misfit / noise|^2) must fall
        # by more than the real parameters the extra states add, a B row and a C column each
        added = (ranked.order - model.order) * sum(h.shape[1:])
        if (before.mean_chi2 - after.mean_chi2) * before.judged.sum() * len(f) > added:
            notes.append(f"the poles realized at their residues' ranks ({ranked.order} states for {order}"
                         + (", unstable ones reflected" if unstable else "")
                         + f"): chi2 per point {before.mean_chi2:.3g} -> {after.mean_chi2:.3g}")
            model = ranked
    if not notes:
        return model, modes, physical, ""
    new_modes = [_as_before(m, modes) for m in modal_parameters(model)]
    return model, new_modes, _inherited(new_modes, modes, physical), "; ".join(notes)


def _as_before(mode: Mode, before) -> Mode:
    """A mode of a new realization: where its pole is one of the rank-one model's, or
    that pole reflected, that model's mode (its shape is the best single shape of the
    pole; a residue of higher rank mixes in what the pole's neighbours leave, and its
    dominant direction paired two of the whole quad's modes wrongly), with the
    uncertainty the pole had and the new damping."""
    for b in before:
        if abs(b.frequency_hz / mode.frequency_hz - 1) < 1e-9 and (
                abs(b.damping_ratio - mode.damping_ratio) < 1e-9 or abs(b.damping_ratio + mode.damping_ratio) < 1e-9):
            return replace(b, damping_ratio=mode.damping_ratio)
    return mode
