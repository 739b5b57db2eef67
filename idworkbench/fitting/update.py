"""Update physical parameters from identified modal frequencies (the seed's plan).

The paired modes' frequencies f_i(theta) depend on the chosen addresses theta; their
log-sensitivities S = d ln f / d ln theta (one rebuild per parameter) say which
parameters the data can identify at all: the rank and the condition of S, and per
parameter whether it lies in the span the data sees. Gauss-Newton on ln f then moves
the identifiable ones (a minimum-norm step leaves the others alone), with standard
uncertainties from the identified frequencies' own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sysid.subspace import Mode

from ..errors import WorkbenchError
from ..model.model import Model
from ..physics.assembly import freeze_design
from ..system.signals import build
from .pairing import pair_modes


@dataclass(frozen=True)
class Update:
    addresses: list[str]
    before: np.ndarray
    after: np.ndarray
    sigma: np.ndarray               # standard uncertainty of each updated value (inf: not identifiable)
    identifiable: list[bool]
    rank: int
    condition: float
    frequency_error_before: float   # RMS relative error of the paired frequencies
    frequency_error_after: float

    def to_dict(self) -> dict:
        return {"rank": self.rank, "condition": self.condition,
                "frequency_error_before": self.frequency_error_before,
                "frequency_error_after": self.frequency_error_after,
                "parameters": [{"address": a, "before": float(b), "after": float(v),
                                "sigma": float(s) if ok else None, "identifiable": ok}
                               for a, b, v, s, ok in zip(self.addresses, self.before, self.after, self.sigma,
                                                         self.identifiable)]}

    def __str__(self) -> str:
        lines = [f"sensitivity rank {self.rank} of {len(self.addresses)}, condition {self.condition:.3g}; "
                 f"paired frequencies RMS error {self.frequency_error_before:.3g} -> {self.frequency_error_after:.3g}"]
        for a, b, v, s, ok in zip(self.addresses, self.before, self.after, self.sigma, self.identifiable):
            lines.append(f"  {a:<40} {b:12.6g} -> {v:12.6g} +- {s:.3g}" if ok else
                         f"  {a:<40} {b:12.6g}    not identifiable from these modes")
        return "\n".join(lines)


def update_parameters(model: Model, identified: Sequence[Mode], outputs: Sequence[str], addresses: Sequence[str], *,
                      closed: bool = False, band_hz: tuple[float, float] | None = None,
                      frequency_sigma: float = 1e-3, iterations: int = 4, step: float = 1e-4) -> tuple[Model, Update]:
    """The model with ``addresses`` updated so its paired modal frequencies match the
    identified ones (relative uncertainty ``frequency_sigma`` each)."""
    base = freeze_design(model)
    system = build(base)
    pairs = [p for p in pair_modes(system, identified, outputs, band_hz=band_hz, closed=closed)
             if p.identified_hz is not None]
    if not pairs:
        raise WorkbenchError("no physical mode pairs with an identified one: nothing to update from")
    target = np.log([p.identified_hz for p in pairs])
    keys = [p.model_hz for p in pairs]
    nominal = np.array([float(base.get(a)) for a in addresses])
    scale = np.where(nominal != 0, np.abs(nominal), 1.0)

    def log_frequencies(values: np.ndarray) -> np.ndarray:
        m = base.with_values(dict(zip(addresses, map(float, values))))
        modes = build(m).modes(closed=closed) if closed else build(m).mechanics.modes()
        # follow each paired mode to its nearest frequency in the changed model
        return np.log([modes.frequency_hz[np.argmin(np.abs(modes.frequency_hz - k))] for k in keys])

    values = nominal.copy()
    current = log_frequencies(values)
    start = current.copy()
    for _ in range(iterations):
        sens = np.array([(log_frequencies(values + step * scale * (np.arange(len(values)) == j)) - current)
                         / step for j in range(len(values))]).T             # d ln f / d (theta / scale)
        u, sv, vt = np.linalg.svd(sens, full_matrices=False)
        seen = sv > 1e-6 * (sv[0] if len(sv) and sv[0] > 0 else 1.0)
        delta = vt[seen].T @ ((u[:, seen].T @ (target - current)) / sv[seen])
        values = values + delta * scale
        current = log_frequencies(values)
        keys = list(np.exp(current))
    identifiable = [bool(np.linalg.norm(vt[seen][:, j]) > 1 - 1e-3) for j in range(len(values))]
    variance = np.sum((vt[seen].T / sv[seen]) ** 2, axis=1) * frequency_sigma ** 2
    sigma = np.where(identifiable, np.sqrt(variance) * scale, np.inf)
    rms = lambda x: float(np.sqrt(np.mean((np.exp(x - target) - 1) ** 2)))
    update = Update(list(addresses), nominal, values, sigma, identifiable, int(np.sum(seen)),
                    float(sv[0] / sv[seen][-1]) if np.any(seen) else np.inf, rms(start), rms(current))
    return base.with_values(dict(zip(addresses, map(float, values)))), update
