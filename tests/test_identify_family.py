"""Identification of suspensions the workbench did not ship (issue 40): quads and
triples of other designs drawn widely (tests/suspension_family.py), every top-mass
drive to every stage motion, 800 lines, 1 % noise, each output in its own unit, on
log-spaced lines (0.2-10 Hz) and on evenly spaced ones (0.05-10 Hz, as a DTT
broadband measurement has), identified with no order given.

Judged against the noiseless truth, per draw:
- every true mode in the band with damping below 0.1 whose own term stands above the
  noise (:meth:`Measured.visible`) is a physical mode within 0.1 %;
- the model is at the noise: chi2 per point over every judged channel at most 3;
- the median per-channel error against the truth at most 5 %, on the channels whose
  peak is at least 1e-3 of the largest channel of the same output (those below are
  cross terms the model need not carry);
- the model is stable or its verdict says so, and every drive's column is fitted.
One draw runs by default, 20 of each spacing in make test-slow (with the share of
draws that find every mode: at least 95 %)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import suspension_family as family
from sysid.modal import identify_modes

SPACINGS = {"log": np.geomspace(0.2, 10, 800), "even": np.linspace(0.05, 10, 800)}


@dataclass(frozen=True)
class Outcome:
    seed: int
    kind: str
    spacing: str
    order: int
    missed: tuple[tuple[float, float], ...]      # (frequency Hz, damping) of visible modes not found
    chi2: float
    median_error: float
    unstable: int
    said_unstable: bool
    unfitted: tuple[str, ...]
    summary: str

    def __str__(self) -> str:
        return (f"draw {self.seed} ({self.kind}, {self.spacing}): order {self.order}, missed {list(self.missed)}, "
                f"chi2 {self.chi2:.3g}, median error {self.median_error:.3g}, unstable {self.unstable}")


def outcome(seed: int, spacing: str) -> Outcome:
    design = family.draw(seed)
    f = SPACINGS[spacing]
    measured = family.measure(design, f, seed=seed + 1000)
    result = identify_modes(f, measured.response, measured.uncertainty, inputs=design.drives,
                            outputs=design.motions)
    found = np.array([m.frequency_hz for m, ok in zip(result.modes, result.physical) if ok])
    missed = tuple((float(ft), float(zt)) for ft, zt in zip(*measured.modes())
                   if measured.visible(ft) and not (len(found) and np.min(np.abs(found / ft - 1)) < 1e-3))
    peak = np.abs(measured.truth).max(axis=0)
    carried = peak >= 1e-3 * peak.max(axis=1, keepdims=True)
    error = np.abs(result.model.response(f) - measured.truth).max(axis=0) / np.where(peak > 0, peak, 1.0)
    return Outcome(seed, design.kind, spacing, result.order, missed, result.verdict.chi2,
                   float(np.median(error[carried])), int(np.sum(result.model.poles().real > 0)),
                   "UNSTABLE" in str(result), result.verdict.unfitted_inputs, str(result).splitlines()[0])


def check(o: Outcome) -> None:
    print(o)
    assert o.chi2 <= 3.0, o
    assert o.median_error <= 0.05, o
    assert not o.unfitted, o
    assert o.unstable == 0 or o.said_unstable, o


@pytest.mark.parametrize("seed, spacing", [pytest.param(0, "log", marks=pytest.mark.slow), (3, "even")])   # 16-19 s each
def test_a_suspension_of_another_design_is_identified_to_the_noise(seed, spacing):
    o = outcome(seed, spacing)
    check(o)
    assert not o.missed, o


@pytest.mark.slow
@pytest.mark.parametrize("spacing", ["log", "even"])
def test_twenty_draws_of_the_family(spacing):
    outcomes = [outcome(seed, spacing) for seed in range(20)]
    for o in outcomes:
        check(o)
    complete = sum(not o.missed for o in outcomes)
    print(f"{spacing}: every visible mode found in {complete} of {len(outcomes)} draws")
    assert complete >= 0.95 * len(outcomes)


def test_the_verdict_says_when_a_model_is_not_at_the_noise():
    """An order given far too low for a quad of another design: the summary line and
    the JSON say it is not at the noise, and where (channels and bands)."""
    design = family.draw(0)
    f = SPACINGS["log"]
    measured = family.measure(design, f, seed=7)
    result = identify_modes(f, measured.response, measured.uncertainty, order=12, inputs=design.drives,
                            outputs=design.motions)
    out = result.to_dict()
    assert out["consistent"] is False and out["chi2"] > 3
    assert out["bands"] and out["poor_channels"]
    assert "NOT at the noise" in str(result).splitlines()[0]


def test_a_drive_whose_responses_are_not_fitted_is_named():
    """A model that carries nothing of one drive's column (fitted to data whose second
    column was 1e3 times smaller, then judged on the data) is reported by the drive's
    name, and is not at the noise; the drive it fits is not named."""
    from sysid.modal import verdict
    from sysid.quality import channel_errors
    rng = np.random.default_rng(4)
    f = np.geomspace(1, 30, 300)
    s = 2j * np.pi * f[:, None, None]
    h = 0
    for l in 2 * np.pi * np.array([3.0, 7.0, 15.0]) * (-0.02 + 1j):
        r = np.outer(rng.standard_normal(3), rng.standard_normal(2))
        h = h + r[None] / (s - l) + r[None] / (s - np.conj(l))           # [f, 3 outputs, 2 drives]
    sigma = np.full(h.shape, 0.01)
    small = h * np.array([1.0, 1e-3])
    result = identify_modes(f, small, sigma, order=6)
    errors = channel_errors(result.model.response(f), h, sigma)
    said = verdict(result.model, f, h, sigma, errors, ["drive_a", "drive_b"], ["y1", "y2", "y3"])
    assert said.unfitted_inputs == ("drive_b",) and said.consistent is False
    assert "the responses to drive_b are not fitted" in said.words()
