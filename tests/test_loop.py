"""The loop to the end (issue 29): compare, diagnose, add, refit until the noise; a model
written after any step diagnoses and fits again; a candidate that cannot be built is a
penalty, never the end of a diagnosis."""

import json

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.data.measurement import TransferData
from idworkbench.data.simulate import simulate_measurement
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import PENALTY, Problem, fit_effects
from idworkbench.fitting.effects import candidate_effects, earlier_effects, effect_targets, find_effects, joint
from idworkbench.fitting.loop import BLOCK, DIAGNOSIS, run_loop
from idworkbench.model.modelfile import read_model, write_model

MEASUREMENT = dict(band_hz=(2, 50), resolution_hz=0.25, averages=10, readout_noise=0.01)


@pytest.fixture(scope="module")
def platform():
    return iw.freeze_design(iw.load_model("stanford_platform"))


def measure(model, seed, **measurement):
    system = iw.build(model)
    return simulate_measurement(system, list(system.actuators), list(system.sensors), seed=seed,
                                **(MEASUREMENT | measurement))


@pytest.mark.slow       # 14 s: a second loop round on a written model
def test_a_model_written_after_an_asymmetry_fit_diagnoses_and_fits_again(platform):
    """An asymmetry splits its group of identical springs: the name the history kept
    ("asymmetry: spring1 stiffer than its 2 siblings") is no longer in the library of
    the fitted model, which calls the same parameter "stiffness error of spring1".
    The history keeps the addresses too, through the model file, so the next step
    refits it beside the new effect; every name the new library gives is found by it."""
    asymmetry = find_effects(candidate_effects(platform), ["asymmetry: spring1 stiffer"])[0]
    truth = asymmetry.apply(platform, [0.04]).with_values({"stages.platform.com.y": 0.005}, recut=True)
    data = measure(truth, 11)
    fitted, _ = fit_effects(platform, data, [asymmetry])
    assert fitted.history[-1]["targets"] == [effect_targets(asymmetry)]
    reread = read_model(write_model(fitted))
    library = candidate_effects(reread, data)
    assert asymmetry.name not in {e.name for e in library}
    assert all(find_effects(library, [e.name]) == [e] for e in library)
    earlier = earlier_effects(reread, library)
    assert [e.name for e in earlier] == ["stiffness error of spring1"]
    assert effect_targets(earlier[0]) == effect_targets(asymmetry)
    offset = find_effects(library, ["centre-of-mass offset of platform"])
    following, candidates = fit_effects(reread, data, offset)
    assert {c.effect.name for c in candidates} == {"stiffness error of spring1", "centre-of-mass offset of platform"}
    chi2_true = compare(iw.build(truth), data).chi2_per_point
    assert following.history[-1]["chi2_after"] <= 1.1 * chi2_true


def test_a_candidate_that_cannot_be_built_is_a_penalty():
    """A combined effect that makes a stage no rigid body can be (the UIM's two smaller
    moments shrunk below the third) and then re-balances the stages (which builds and
    checks the model as the effect is applied): the residual is the penalty, no
    exception ends the diagnosis."""
    quad = iw.freeze_design(iw.load_model("quad2005"))
    drives = [f"top_{d}_force" for d in ("x", "y", "z", "roll", "pitch", "yaw")]
    motions = [f"{b}_{d}" for b in ("top", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]
    f = np.geomspace(0.3, 10, 40)
    h = iw.build(quad).response(drives, motions, f)
    data = TransferData(f, h, motions, drives, np.full(h.shape, 0.01))
    library = candidate_effects(quad, data)
    inertia = find_effects(library, ["inertia errors of uim"])[0]
    rebalanced = next(e for e in library if e.kind == "breakoff_rebalanced")
    combined = joint([inertia, rebalanced])
    moments = np.array(quad.get("stages.uim.inertia"), float)
    big = int(np.argmax(moments))
    shrink = np.where(np.arange(3) == big, 0.0, -0.9)          # the two smaller moments to a tenth
    theta = np.concatenate([shrink, np.zeros(len(rebalanced.parameters))])
    with pytest.raises(iw.ModelError):
        combined.apply(quad, theta)
    residual = Problem(quad, data).residual(combined, theta)
    assert residual.shape == (2 * h.size,) and np.all(residual == PENALTY)


@pytest.mark.slow          # the hidden-effect notebook runs the loop to the noise in the default run
def test_the_loop_runs_to_the_noise_and_says_so(platform, pool):
    """Two effects hidden in the platform: the loop names and adds one per step, each
    step refitting the earlier ones, and stops at the noise, at the truth's chi2 with
    both values found."""
    truth = platform.with_values({"stages.platform.com.y": 0.006, "actuators.vc_h2.gain": 20.0 * 1.04}, recut=True)
    data = measure(truth, 101, band_hz=(3, 30), resolution_hz=0.5)          # 55 lines: a quicker loop
    told = []
    result = run_loop(platform, data, executor=pool, on_model=told.append)
    print(result)
    assert result.consistent and result.stopped.startswith("at the noise")
    assert [s.how for s in result.steps] == [DIAGNOSIS, DIAGNOSIS]
    # each step's model as the step ends (what the command line writes), the last the result
    assert len(told) == 2 and told[-1] is result.model and len(told[0].history) < len(told[1].history)
    assert {s.effects[0] for s in result.steps} == {"centre-of-mass offset of platform", "actuator gain error of vc_h2"}
    assert result.chi2_after <= 1.1 * compare(iw.build(truth), data).chi2_per_point
    history = [h["chi2_after"] for h in result.model.history]
    assert history == sorted(history, reverse=True) and "steps" in json.dumps(result.to_dict())
    assert result.model.get("actuators.vc_h2.gain") == pytest.approx(20.8, rel=1e-3)
    assert result.model.get("stages.platform.com.y") == pytest.approx(0.006, abs=2e-5)


@pytest.mark.slow       # 41-49 s; the block update itself is in the default run (test_independent_diagnosis)
def test_a_stalled_loop_switches_to_the_block_update(platform, pool):
    """Where a step gains less than the stall factor (here every step: stall = 0) while
    far above the noise, the next is the block update of every mass and stiffness from
    the modes, and it says why; the mass 2 % heavy and the springs 3 % stiffer at once
    reach the noise (measured: a diagnosis step to the inertia, chi2 per point 2.5e6 ->
    1e4, then the block to 1.23)."""
    stiffness = find_effects(candidate_effects(platform), ["stiffness error of spring1 ... (3 alike)"])[0]
    changes = {"stages.platform.mass": platform.get("stages.platform.mass") * 1.02}
    changes.update({address: float(platform.get(address)) * 1.03 for address in effect_targets(stiffness)})
    truth = platform.with_values(changes, recut=True)
    data = measure(truth, 21, band_hz=(3, 30), resolution_hz=0.5)        # 55 lines: a quicker loop
    result = run_loop(platform, data, executor=pool, stall=0.0, blocks=(("mass", "stiffness"),), max_steps=3)
    print(result)
    blocks = [s for s in result.steps if s.how == BLOCK]
    assert result.steps[0].how == DIAGNOSIS and blocks and blocks[0].why.startswith("the last single effect took chi2")
    assert result.consistent and result.chi2_after < 1.1 * compare(iw.build(truth), data).chi2_per_point


@pytest.mark.slow
def test_a_fit_of_any_refitted_candidate_reaches_the_diagnosis_refit(platform, pool):
    """`idwb fit --effect X` refits X from each start the diagnosis may have used (its
    first-order step, and where the measured modes put it), so it ends at least where
    the diagnosis's refit of X did, for every candidate the diagnosis refitted (two
    effects hidden: the best does not reach the noise, so the diagnosis refits every
    candidate within reach a second time, from the modes)."""
    truth = platform.with_values({"stages.platform.com.y": 0.006,
                                  "stages.platform.mass": platform.get("stages.platform.mass") * 1.01}, recut=True)
    data = measure(truth, 5, band_hz=(3, 30), resolution_hz=0.5)
    diagnosis = iw.diagnose(platform, data, executor=pool)
    refitted = [c for c in diagnosis.candidates if c.theta is not None]
    assert len(refitted) >= 3 and refitted[0].chi2_after > 1.5
    for c in refitted[:3]:
        _, fitted = fit_effects(platform, data, [c.effect], executor=pool)
        assert fitted[0].chi2_after <= c.chi2_after * (1 + 1e-9), (c.effect.name, fitted[0].chi2_after, c.chi2_after)


@pytest.mark.slow         # 110 s on two cores (measured; the issue asks under 10 minutes)
@pytest.mark.xfail(strict=True, reason="issue 40: measured on the code of this stop, the first block (19 effects) "
                   "stops at chi2 per point 23.4 (it had reached 0.981) and the wider block with the inertias "
                   "reaches 0.991 (truth 0.981) with the UIM mass -5.75 % for -5.00 %, traded against its inertia")
def test_a_quad_of_another_design_reaches_the_noise_through_the_loop_alone():
    """The built-in quad against a quad built to another design: ten groups of
    parameters changed at once (all four masses, the three blade pairs, the top and
    UIM-PUM wire lengths, the PUM and test-mass break-offs; chi2 per point 9.2e4).
    The loop alone, from the nominal model, reaches the truth's chi2, every fitted
    parameter within its plausible range and every change found to 5 %. Measured: a
    break-off step to 551, the diagnosis then finds no significant single effect, the
    block update to 0.981 (truth 0.981); the parameters left unchanged that the data
    see least move by up to a quarter of their prior (the top wires' stiffness, in
    series with the much softer blades: +1.2 %)."""
    from test_modal_start import FAR_AWAY, FAR_AWAY_SHIFT, measured
    quad = iw.freeze_design(iw.load_model("quad2005"))
    factors = {**FAR_AWAY, "stages.tst.mass": 1.02, **{f"springs.blade3_{s}.stiffness": 0.96 for s in ("py", "ny")}}
    shifts = {**FAR_AWAY_SHIFT, **{f"springs.wire1_{s}.length": 3e-3 for s in ("py", "ny")},
              **{f"springs.wire3_{c}.lower_position.z": -1.5e-3 for c in ("px_py", "px_ny", "nx_py", "nx_ny")}}
    changes = {a: quad.get(a) * f for a, f in factors.items()}
    changes.update({a: quad.get(a) + d for a, d in shifts.items()})
    truth = quad.with_values(changes)
    data = measured(truth)
    result = run_loop(quad, data)
    print(result)
    assert result.consistent and result.chi2_after <= 1.1 * compare(iw.build(truth), data).chi2_per_point
    library = candidate_effects(quad, data)
    for effect in library:
        if effect.kind not in ("mass", "stiffness", "length", "breakoff"):
            continue
        for p in effect.parameters:
            address = p.targets[0][0]
            nominal, fitted, true = (float(m.get(address)) for m in (quad, result.model, truth))
            size = (lambda v: v / nominal - 1) if p.relative else (lambda v: v - nominal)
            print(f"{effect.name:60s} fitted {size(fitted):+.5f} true {size(true):+.5f} prior {p.prior:g}")
            assert abs(size(fitted)) <= 3 * p.prior, (effect.name, size(fitted))          # plausible
            if address in changes:
                assert abs(size(fitted) - size(true)) <= 0.05 * abs(size(true)), (effect.name, size(fitted), size(true))
            else:
                assert abs(size(fitted)) <= 0.25 * p.prior, (effect.name, size(fitted))


@pytest.mark.slow          # 18 s; its limits of 0 s and below are in the default run
def test_the_loop_stops_at_its_time_limit_with_the_best_model_so_far(platform, pool):
    """A time limit that runs out part-way: the loop stops within a diagnosis of the
    limit (the fits under way end at their next iteration), says so, and keeps the best
    model it reached; the model told to the caller is the one returned."""
    import time
    truth = platform.with_values({"stages.platform.com.y": 0.006, "actuators.vc_h2.gain": 20.0 * 1.04}, recut=True)
    data = measure(truth, 101, band_hz=(3, 30), resolution_hz=0.5)
    began = time.time()
    iw.diagnose(platform, data, executor=pool)
    one_diagnosis = time.time() - began
    limit = 0.5 * one_diagnosis
    told = []
    began = time.time()
    result = run_loop(platform, data, executor=pool, on_model=told.append, time_limit_s=limit)
    took = time.time() - began
    print(result, f"\n{took:.1f} s for a limit of {limit:.1f} s; one diagnosis {one_diagnosis:.1f} s")
    assert "time limit" in result.stopped and not result.consistent
    assert took < limit + one_diagnosis
    assert result.chi2_after <= result.chi2_before
    assert (told[-1] is result.model) if told else (result.model.history == platform.history)


def test_the_loop_on_data_that_cannot_judge_or_with_no_time_says_so(platform):
    """Data with no usable point (every uncertainty infinite) judge nothing: the loop
    says so, naming the file, as compare does, before any step. With no time it takes
    no step and says why; a time limit below zero is an error."""
    import dataclasses

    from idworkbench.errors import DataError
    data = measure(platform.with_values({"stages.platform.com.y": 0.006}, recut=True), 3, band_hz=(3, 30),
                   resolution_hz=0.5)
    blind = dataclasses.replace(data, uncertainty=np.full(data.response.shape, np.inf), source="blind.h5")
    with pytest.raises(DataError, match="nothing to judge") as err:
        run_loop(platform, blind, executor=None)
    assert "blind.h5" in str(err.value)
    with pytest.raises(iw.WorkbenchError, match="time limit"):
        run_loop(platform, data, executor=None, time_limit_s=-1.0)
    none = run_loop(platform, data, executor=None, time_limit_s=0.0)
    assert none.steps == () and "before it began" in none.stopped and none.model.history == platform.history
    # above the noise, the result says where: the worst channels and band of the model it ends with
    assert any(u.startswith("channel ") for u in none.unexplained) and any(u.startswith("band ") for u in none.unexplained)
    assert "unexplained: channel" in str(none) and none.to_dict()["unexplained"] == list(none.unexplained)


@pytest.mark.slow         # 293-393 s on two cores (measured)
@pytest.mark.parametrize("seed, off", [(1, 0.05), (5, 0.10)])
def test_a_production_quad_far_from_its_design_reaches_the_noise_in_ten_minutes(seed, off):
    """A quad of the family (tests/suspension_family.py) as built against its design
    model, quad2005_damped: every mass, the top masses' box sides, every wire length and
    blade frequency drawn within 1 +- ``off`` (17 parameters off; chi2 per point 6.7e3
    and 1.3e4), its damping loops closed, 6 top drives to all 24 stage motions (300
    lines 0.1-20 Hz, 1 % noise). The loop alone, within its default time limit (10
    minutes), reaches the truth's chi2; each improving step's model is told as it ends.
    Measured: seed 1, the block to 109.8, then the wider block with the inertias to
    1.093 (truth 1.024) in 293 s; seed 5, 209.7 then 0.984 (truth 0.985) in 393 s."""
    import time

    import suspension_family as family
    design = family.draw(seed, "quad", family.as_built(off))
    data = family.measure(design, np.geomspace(0.1, 20, 300), seed=seed + 1000).transfer_data()
    told = []
    began = time.time()
    result = run_loop(iw.load_model("quad2005_damped"), data, closed=True, on_model=told.append)
    took = time.time() - began
    print(result, f"\n{took:.0f} s")
    assert result.consistent, result.stopped
    assert result.chi2_after <= 1.1 * compare(iw.build(design.model), data, closed=True).chi2_per_point
    assert took < 600 + 60 and told and told[-1] is result.model
    for stage in ("top", "uim", "pum", "tst"):
        mass = result.model.get(f"stages.{stage}.mass")
        assert mass == pytest.approx(design.model.get(f"stages.{stage}.mass"), rel=2e-3), stage
