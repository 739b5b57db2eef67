"""The modal start: a refit that begins where the measured modes put a parameter.

Along a parameter that moves the quad's lightly damped resonances, chi2 is spiky, and
a refit from the first-order step stalls in a false minimum; an unmodelled resonance
then fits better than the right effect. Identifying the measured modes and fitting the
candidates to their frequencies first finds the right basin."""

import numpy as np
import pytest

import idworkbench as iw
import idworkbench.fitting.diagnose as diagnosis
from idworkbench.data.measurement import TransferData
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import Problem, diagnose, fit
from idworkbench.fitting.effects import candidate_effects
from idworkbench.fitting.modal_start import modal_fit, modal_targets

DRIVES = [f"top_{d}_force" for d in ("x", "y", "z", "roll", "pitch", "yaw")]
MOTIONS = [f"{b}_{d}" for b in ("top", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]


@pytest.fixture(scope="module")
def quad():
    return iw.freeze_design(iw.load_model("quad2005"))


def measured(truth, seed=0, outputs=MOTIONS):
    """6 top-mass drives to the top and test-mass motions (or ``outputs``), 300 lines
    0.1-20 Hz, 1 % noise above a floor of 1e-4 of each channel's peak."""
    f = np.geomspace(0.1, 20, 300)
    h = iw.build(truth).response(DRIVES, outputs, f)
    peak = np.max(np.abs(h), axis=0)
    sigma = 0.01 * np.abs(h) + 1e-4 * peak[None]
    rng = np.random.default_rng(seed)
    noisy = h + sigma * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = sigma / np.abs(noisy)
    relative[:, peak < 1e-6 * np.max(peak, axis=0, keepdims=True)] = np.inf     # channels the quad does not couple
    return TransferData(f, noisy, list(outputs), DRIVES, relative)


def test_identified_modes_pair_with_the_models_and_fit_a_mass_error(quad):
    truth = quad.with_values({"stages.tst.mass": quad.get("stages.tst.mass") * 1.02})
    data = measured(truth)
    targets = modal_targets(quad, data)
    assert targets is not None and len(targets.model_hz) >= 18
    modes = iw.build(truth).mechanics.modes().frequency_hz
    truth_hz = np.array([modes[np.argmin(np.abs(modes - f))] for f in targets.measured_hz])
    assert np.median(np.abs(np.array(targets.measured_hz) / truth_hz - 1)) < 1e-4
    mass = next(e for e in candidate_effects(quad, data) if e.name == "mass error of tst")
    theta, _ = modal_fit(targets, quad, mass, np.array([0.05]), np.array([-1.0]))
    assert theta[0] == pytest.approx(0.02, abs=5e-4)
    # the transfer functions' chi2 along that parameter: the false minima the fit avoids
    problem = Problem(quad, data)
    chi2 = [float(r @ r) / len(r) for r in (problem.residual(mass, [v]) for v in (0.01, 0.0175, 0.02, 0.0225))]
    assert chi2[2] < 1.5 and chi2[0] > 1e3 and chi2[3] > 1e3 and chi2[1] > 10


def test_a_refit_from_the_first_order_step_stalls_and_from_the_modes_does_not(quad):
    truth = quad.with_values({"stages.tst.mass": quad.get("stages.tst.mass") * 1.02})
    data = measured(truth)
    mass = next(e for e in candidate_effects(quad, data) if e.name == "mass error of tst")
    plain = Problem(quad, data)
    r0 = plain.residual()
    stalled = diagnosis._fit_jointly(plain, [mass], r0)
    assert stalled.chi2_after / len(r0) > 10
    started = diagnosis._fit_jointly(Problem(quad, data, modes=modal_targets(quad, data)), [mass], r0)
    assert started.chi2_after / len(r0) < 1.1 and started.theta[0] == pytest.approx(0.02, rel=1e-3)


@pytest.mark.slow          # the independent quad's masses run in the default run
@pytest.mark.parametrize("address, factor", [("stages.uim.mass", 1.03), ("stages.tst.mass", 1.02)])
def test_a_mass_error_of_the_quad_is_named_where_a_resonance_fitted_better(quad, address, factor):
    """Without the modal start (modal_targets giving None) the same diagnosis names "an
    unmodelled resonance near 6.8 Hz on uim" for the UIM's +3 % (chi2 per point 13.3,
    where the truth gives 0.98), and one near 10.6 Hz on tst for the test mass's +2 %
    (chi2 1318); measured, not asserted here."""
    truth = quad.with_values({address: quad.get(address) * factor})
    data = measured(truth)
    stage = address.split(".")[1]
    effects = [e for e in candidate_effects(quad, data)
               if e.kind in ("mass", "inertia") or (e.kind == "resonance" and e.name.endswith(f"on {stage}"))]
    best = diagnose(quad, data, effects=effects).candidates[0]
    assert best.effect.name == f"mass error of {stage}" and best.chi2_after < 1.1
    assert best.theta[0] == pytest.approx(factor - 1, rel=1e-3)


# A quad built to another design: three masses, both upper blades, the UIM-PUM wires
# and the test mass's break-off, each one to one and a half prior widths off
FAR_AWAY = {"stages.top.mass": 1.06, "stages.uim.mass": 0.95, "stages.pum.mass": 1.04,
            **{f"springs.blade1_{s}.stiffness": 0.94 for s in ("py", "ny")},
            **{f"springs.blade2_{s}.stiffness": 1.05 for s in ("py", "ny")}}
FAR_AWAY_SHIFT = {**{f"springs.wire2_{c}.length": 4e-3 for c in ("px_py", "px_ny", "nx_py", "nx_ny")},
                  **{f"springs.wire4_{c}.lower_position.z": 2e-3 for c in ("px_py", "px_ny", "nx_py", "nx_ny")}}


@pytest.mark.slow          # the stalled loop's block update runs in the default run
def test_a_quad_far_away_is_updated_as_a_block_from_its_modes(quad):
    """Seven parameters off at once (chi2 per point 4e4, the lowest modes 1-7 % away):
    the block of every mass, stiffness, length and break-off (23 parameters) is fitted
    to the identified modes first, then to the transfer functions. The error falls to
    the noise, every change is found, every other parameter stays at zero, and the
    updated model matches the data's resonances as the truth does. From the
    first-order start the same fit stopped at chi2 1444 (28x) after 598 s; measured,
    not run here."""
    changes = {a: quad.get(a) * f for a, f in FAR_AWAY.items()}
    changes.update({a: quad.get(a) + d for a, d in FAR_AWAY_SHIFT.items()})
    truth = quad.with_values(changes)
    data = measured(truth)
    fitted, candidates = fit(quad, data, kinds=["mass", "stiffness", "length", "breakoff"])
    step = fitted.history[-1]
    true_fit = compare(iw.build(truth), data)
    assert step["chi2_before"] / step["chi2_after"] >= 100 and step["chi2_after"] <= 1.1 * true_fit.chi2_per_point
    for c in candidates:
        for p, theta, sigma in zip(c.effect.parameters, c.theta, c.sigma):
            address = p.targets[0][0]
            nominal = float(quad.get(address))
            true = 0.0
            if address in changes:
                true = changes[address] / nominal - 1 if p.relative else changes[address] - nominal
            assert abs(theta - true) <= max(0.02 * abs(true), 3 * sigma, 1e-3 * p.prior), (c.effect.name, theta, true)
            assert abs(theta) <= p.prior * 1.5
    after = compare(iw.build(fitted), data)

    def unmatched(comparison):      # the data's peaks the model misses (noise makes a few, truth or not)
        return [(r.status, round(r.data_hz, 3)) for r in comparison.resonances if r.status != "matched" and r.data_hz]
    assert after.consistent and unmatched(after) == unmatched(true_fit)


def test_the_whole_quad_pairs_its_modes_on_all_24_outputs(quad):
    """Every stage motion measured (24 outputs, channels decades apart in metres and
    radians): the modes are identified at the order the data choose and paired one to
    one, 22 of the 24 in the band (the PUM bounce and roll, undamped at 8.7 and
    12.5 Hz, leave no identifiable trace in 300 lines), each within 5e-4 of the truth
    (half the modal fit's assumed uncertainty; measured: 2.4e-4 at worst), with at
    most one measured mode left unpartnered (measured: none); the test mass's +2 % is then fitted
    from the modes alone. Pairing needs the outputs on one scale: in metres and radians
    the top mass's x mode (3.40 Hz) agrees with its model by MAC 0.37, below the
    pairing's 0.5; scaled, above 0.9."""
    from idworkbench.fitting.pairing import pair_modes
    from sysid.modal import identify_modes
    from sysid.scaling import channel_scaling
    every = [f"{b}_{d}" for b in ("top", "uim", "pum", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]
    truth = quad.with_values({"stages.tst.mass": quad.get("stages.tst.mass") * 1.02})
    data = measured(truth, outputs=every)
    targets = modal_targets(quad, data)
    true_hz = iw.build(truth).mechanics.modes().frequency_hz
    in_band = true_hz[(true_hz > 0.1) & (true_hz < 20)]
    assert len(in_band) == 24 and len(targets.model_hz) >= 22
    assert len(set(targets.measured_hz)) == len(targets.measured_hz)             # one to one
    nearest = np.array([true_hz[np.argmin(np.abs(true_hz - f))] for f in targets.measured_hz])
    assert np.max(np.abs(np.array(targets.measured_hz) / nearest - 1)) < 5e-4
    assert len(targets.unpartnered_hz) <= 1
    mass = next(e for e in candidate_effects(quad, data) if e.name == "mass error of tst")
    theta, _ = modal_fit(targets, quad, mass, np.array([0.05]), np.array([-1.0]))
    assert theta[0] == pytest.approx(0.02, abs=5e-4)
    # the same pairing in the data's units and with the outputs on one scale
    usable = data.usable
    response = np.where(usable, data.response, 0.0)
    found = identify_modes(data.frequency_hz, response, np.where(usable, data.uncertainty, 1e6))
    physical = [m for m, ok in zip(found.modes, found.physical) if ok]
    top_x = lambda pairs: next(p for p in pairs if p.dominant == "top.x" and 3 < p.model_hz < 4)
    raw = top_x(pair_modes(iw.build(quad), physical, every, band_hz=(0.1, 20)))
    scaled = top_x(pair_modes(iw.build(quad), physical, every, band_hz=(0.1, 20),
                              output_scale=channel_scaling(response).output))
    assert raw.identified_hz is None and scaled.identified_hz is not None and scaled.mac > 0.9


def test_a_parameter_pinned_finer_than_the_difference_step_is_polished_again(quad):
    """The undamped quad's resonances pin the PUM mass to 2e-8 (its posterior width),
    a thousandth of the fit's difference step (1e-5): from its modal start the fit of
    a -2 % error had stopped at chi2 per point 7.5, at -1.99972 %. Polished again with
    steps of a tenth of the width it reaches the truth's chi2, at -2.0000 %. (On
    another noise draw it ends in a neighbouring basin 6e-5 away, chi2 8.2: the basins
    of a parameter this sharp are narrower than the modal start's precision.)"""
    from idworkbench.fitting.diagnose import fit_effects
    from idworkbench.fitting.effects import find_effects
    truth = quad.with_values({"stages.pum.mass": quad.get("stages.pum.mass") * 0.98})
    data = measured(truth, 0)
    _, (mass,) = fit_effects(quad, data, find_effects(candidate_effects(quad, data), ["mass error of pum"]))
    assert mass.theta[0] == pytest.approx(-0.02, abs=1e-6) and mass.sigma[0] < 1e-6
    assert mass.chi2_after <= 1.01 * compare(iw.build(truth), data).chi2_per_point
