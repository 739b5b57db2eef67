"""Diagnosis on data with hidden effects: the promise of the product, tested.

A seeded harness hides one effect of a random kind, target and size in the Stanford
platform, simulates a measurement with noise (6 coils x 6 geophones, 2-50 Hz at
0.25 Hz, 10 averages, 1 % readout noise), and diagnoses the nominal model.
"""

import re

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.data.simulate import simulate_measurement
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import diagnose
from idworkbench.fitting.effects import Resonator, candidate_effects, find_effects
from idworkbench.fitting.modal_start import modal_targets
from idworkbench.model.filters import Filter

TRIALS = 30
MEASUREMENT = dict(band_hz=(2, 50), resolution_hz=0.25, averages=10, readout_noise=0.01)
# kind: the size range of its parameters (relative parameters as fractions)
SIZES = {"com_offset": (2e-3, 8e-3), "mass": (0.005, 0.02), "inertia": (0.01, 0.03),
         "stiffness": (0.005, 0.02), "asymmetry": (0.02, 0.06), "sensor_gain": (0.01, 0.05),
         "sensor_orientation": (0.01, 0.03), "actuator_gain": (0.01, 0.05),
         "actuator_orientation": (0.01, 0.03), "sensor_lag": (2e-4, 8e-4)}


@pytest.fixture(scope="module")
def nominal():
    return iw.freeze_design(iw.load_model("stanford_platform"))


def hidden_effect(nominal, seed):
    """A random effect of the library's kinds: its kind, target, direction and size."""
    rng = np.random.default_rng(seed)
    kinds = sorted(SIZES)
    kind = kinds[seed % len(kinds)] if seed < len(kinds) else kinds[rng.integers(len(kinds))]
    effect = rng.choice([e for e in candidate_effects(nominal) if e.kind == kind])
    lo, hi = SIZES[kind]
    direction = rng.normal(size=len(effect.parameters))
    if kind == "inertia":                          # one moment off
        direction = np.eye(3)[rng.integers(3)]
    direction /= np.linalg.norm(direction)
    # a lag is a positive time constant; other effects go either way
    sign = 1.0 if kind == "sensor_lag" else rng.choice([-1.0, 1.0])
    theta = rng.uniform(lo, hi) * sign * (np.abs(direction) if kind == "sensor_lag" else direction)
    try:
        effect.apply(nominal, theta).evaluate()
    except iw.ModelError:                          # not a rigid body (a thin plate's Izz): the other sign
        theta = -theta
    return effect, theta


def measure(model, seed):
    system = iw.build(model)
    return simulate_measurement(system, list(system.actuators), list(system.sensors), seed=seed, **MEASUREMENT)


def hidden_effect_study(nominal, pool, seeds):
    """Hide, measure and diagnose an effect for each of ``seeds`` (0 to 9 are one of
    each kind, in the order of sorted(SIZES)); at least 90 % must be named and fitted
    to 1.5 x the truth's chi2."""
    found, results = 0, []
    for seed in seeds:
        effect, theta = hidden_effect(nominal, seed)
        truth = effect.apply(nominal, theta)
        data = measure(truth, seed)
        result = diagnose(nominal, data, executor=pool)
        best = result.candidates[0]
        chi2_true = compare(iw.build(truth), data).chi2_per_point
        ok = best.effect.name == effect.name and best.significant and best.chi2_after <= 1.5 * chi2_true
        found += ok
        results.append((seed, effect.name, best.effect.name, round(best.chi2_after, 3), round(chi2_true, 3)))
    print("\n".join(map(str, results)))
    assert found >= 0.9 * len(seeds), results


def test_hidden_transducer_effects_are_found_and_fitted_to_the_noise(nominal, pool):
    """One of each sensor and actuator kind (the mechanical kinds run on the independent
    triple and quad in the default run, and here in the study of record)."""
    transducers = [k for k, kind in enumerate(sorted(SIZES)) if kind.startswith(("sensor", "actuator"))]
    hidden_effect_study(nominal, pool, transducers)


@pytest.mark.slow
def test_hidden_effects_are_found_and_fitted_to_the_noise(nominal, pool):
    """The study of record: TRIALS hidden effects, the first ten one of each kind (two
    minutes on two cores)."""
    hidden_effect_study(nominal, pool, range(TRIALS))


def with_resonator(nominal, frequency_hz=23.0, mass_fraction=0.02):
    """The platform with an extra 2 % mass on springs at 23 Hz (a loose part)."""
    return Resonator("platform", frequency_hz)(nominal, np.array([mass_fraction, 0.0]))


def test_resonances_are_candidates_only_where_a_measured_mode_has_no_partner(nominal):
    """The library's resonances sit where an identified mode has no partner in the
    model: near 23 Hz when a loose part resonates there, nowhere near it otherwise (a
    grid across the band, before, offered one on every stage at twelve frequencies)."""
    def resonances(truth):
        data = measure(truth, 3)
        modes = modal_targets(nominal, data)
        library = candidate_effects(nominal, data, resonances_hz=modes.unpartnered_hz)
        return [e.structure.frequency_hz for e in library if e.kind == "resonance"]
    loose = resonances(with_resonator(nominal))
    assert any(abs(f / 23.0 - 1) < 0.02 for f in loose), loose
    plain = resonances(nominal.with_values({"stages.platform.com.y": 0.006}, recut=True))
    assert not any(abs(f / 23.0 - 1) < 0.1 for f in plain) and len(plain) < len(loose) + 3, plain


@pytest.mark.slow         # 40-55 s: the first-order screen ranks a mass error first, so every refit runs
def test_a_hidden_resonance_is_named_at_its_frequency_and_size(nominal, pool):
    truth = with_resonator(nominal)
    data = measure(truth, 3)
    best = diagnose(nominal, data, executor=pool).candidates[0]
    assert best.effect.kind == "resonance" and best.significant and best.plausible
    assert best.theta[0] == pytest.approx(0.02, rel=0.02)
    assert best.effect.structure.frequency_hz * (1 + best.theta[1]) == pytest.approx(23.0, rel=2e-3)
    assert best.chi2_after <= 1.1 * compare(iw.build(truth), data).chi2_per_point


@pytest.mark.slow     # 30 s; the default run fits many effects at once in the independent block test
@pytest.mark.parametrize("seed", [7, 8])
def test_no_hidden_effect_is_consistent(nominal, pool, seed):
    result = diagnose(nominal, measure(nominal, seed), executor=pool)
    assert result.best is None
    assert result.verdict.startswith("the model is consistent with the data")


@pytest.mark.slow     # 15 s; the default run has the independent triple's (a clamp moved sideways)
def test_effect_outside_the_library_is_named_as_unexplained(nominal, pool):
    """A resonance of a sensor's mount (a resonant pole-zero pair in geo_h1's chain at
    23 Hz): no library effect explains it, and the verdict points at geo_h1's channels
    and at the band and frequency where it is."""
    import dataclasses
    sensors = dict(nominal.sensors)
    sensors["geo_h1"] = dataclasses.replace(sensors["geo_h1"], filter=Filter(
        resonant_poles=((23.0, 30.0),), resonant_zeros=((25.0, 30.0),)))
    truth = dataclasses.replace(nominal, sensors=sensors)
    result = diagnose(nominal, measure(truth, 5), executor=pool)
    assert result.best is None
    assert result.verdict.startswith("no effect in the library explains the residual")
    text = "\n".join(result.unexplained)
    assert "geo_h1" in text
    assert "band 10-100 Hz" in text
    peak = float(text.split("the model is most wrong at ")[1].split(" Hz")[0])
    assert 22.0 < peak < 26.0


def test_effect_names_are_found_and_unknown_ones_refused(nominal):
    library = candidate_effects(nominal)
    effects = find_effects(library, ["centre-of-mass offset of platform", "gain error of geo_v1"])
    assert [e.kind for e in effects] == ["com_offset", "sensor_gain"]
    with pytest.raises(iw.WorkbenchError, match="matches"):
        find_effects(library, ["gain error"])
    assert len(candidate_effects(nominal, measure(nominal, 0))) >= 40


@pytest.mark.slow       # 7 s: a local Dask cluster's start-up
def test_dask_cluster_gives_the_same_ranking(nominal):
    distributed = pytest.importorskip("distributed")
    data = measure(nominal.with_values({"sensors.geo_v3.gain": 276.0 * 1.03}, recut=True), 3)
    effects = [e for e in candidate_effects(nominal, data) if e.kind in ("sensor_gain", "mass")]
    serial = diagnose(nominal, data, effects=effects, executor=None, refit=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        remote = diagnose(nominal, data, effects=effects, executor=cluster.scheduler_address, refit=2)
    assert [c.effect.name for c in remote.candidates] == [c.effect.name for c in serial.candidates]
    assert remote.best.effect.name == "sensor gain error of geo_v3"


def test_equivalent_effects_are_named_with_the_measurement_that_separates_them():
    """Ground-to-platform vertical transmissibility depends on k / m alone: a 3 % heavier
    platform and 2.9 % softer springs fit it equally. The verdict names both, and a
    transfer function of the model that tells them apart (the issue's "mass error
    against a blade stiffness error"). Before, a best that explained the data dropped
    its challengers unrefitted, and they vanished from the candidate list."""
    nominal = iw.freeze_design(iw.load_model("platform"))
    truth = nominal.with_values({"stages.platform.mass": 150.0 * 1.03})
    data = simulate_measurement(iw.build(truth), ["ground_z"], ["platform_z"], seed=1, **MEASUREMENT)
    d = diagnose(nominal, data)        # on the local process pool: refitted effects come back as copies
    names = [c.effect.name for c in d.candidates[:3]]
    assert "mass error of platform" in names and "z stiffness error of spring1 ... (3 alike)" in names
    assert all(c.significant and c.chi2_after < 2 for c in d.candidates[:3]), d
    mass = next(c for c in d.candidates if c.effect.name == "mass error of platform")
    assert mass.theta[0] == pytest.approx(0.03, rel=0.01)
    assert "; as good: " in d.verdict and "tells them apart" in d.verdict
    other = "mass error of platform" if not names[0].startswith("mass") else "z stiffness error"
    assert re.search(re.escape(other) + r"[^;]*\([^)]*%[^)]*\): \S+ <- \S+ tells them apart", d.verdict), d.verdict
    # the same, as numbers: the look-alike's chi2 and where the two fitted models differ
    alike = next(a for a in d.alike if a.candidate.effect.name.startswith(other))
    assert alike.output and alike.input and alike.difference > 0.01 and alike.frequency_hz > 0
    assert f"chi2/pt {alike.candidate.chi2_after:.4g}" in d.verdict
    assert d.to_dict()["alike"][0]["output"] == d.alike[0].output
    # every candidate the library has is listed, refitted or not
    from idworkbench.fitting.diagnose import _library
    assert len(d.candidates) == len(_library(nominal, data, closed=False)[0])


def test_a_resonance_says_where_its_fit_went():
    """A resonator is named after the grid point its search started from; the fitted
    frequency is said beside its sizes."""
    from idworkbench.fitting.diagnose import Candidate
    from idworkbench.fitting.effects import _resonance_effect
    c = Candidate(_resonance_effect("uim", 16.7), 3.0, 1.0, 10.0, theta=np.array([0.02, 0.1]),
                  sigma=np.array([0.001, 0.01]), error_after=0.1, chi2_after=1.1)
    assert c.sizes() == "mass fraction = 2 % +- 0.1 %, frequency = 10 % +- 1 %; fitted at 18.4 Hz"
    assert "unmodelled resonance near 16.7 Hz on uim (mass fraction = 2 %" in c.describe()


def test_a_block_of_unknown_kind_is_refused_with_the_kinds_there_are():
    from idworkbench.fitting.diagnose import fit
    nominal = iw.freeze_design(iw.load_model("platform"))
    data = simulate_measurement(iw.build(nominal), ["ground_z"], ["platform_z"], seed=1, **MEASUREMENT)
    with pytest.raises(iw.WorkbenchError, match=r"no effect of kind blades .*among .*mass.*stiffness"):
        fit(nominal, data, kinds=["mass", "blades"], executor=None)


def test_fits_keep_masses_stiffnesses_and_lengths_physical():
    """Physical bounds are constraints of every fit, not penalties: a mass, an inertia or
    a stiffness no lower than a tenth of the model's, a wire no shorter than a tenth of
    its length; the library of the quad has them on every such parameter."""
    from idworkbench.fitting.effects import POSITIVE, SHORTEST
    quad = iw.freeze_design(iw.load_model("quad2005"))
    bounded = {"mass", "inertia", "stiffness", "asymmetry", "blade_as_built"}
    checked = 0
    for e in candidate_effects(quad):
        for p in e.parameters:
            if e.kind in bounded:
                assert p.lower == POSITIVE, e.name
                checked += 1
            if e.kind == "length":
                length = min(float(quad.get(a)) for a, _ in p.targets)
                assert p.lower == pytest.approx(-(1 - SHORTEST) * length), e.name
                checked += 1
    assert checked > 50


def test_a_slope_at_the_edge_of_the_physical_models_is_taken_inwards():
    """Where a forward difference step would leave the physical models (an inertia on
    the triangle inequality's edge), the Jacobian's column is a backward difference,
    the slope, not the guard's PENALTY over a step."""
    from idworkbench.fitting.diagnose import PENALTY, _Remembered

    def residual(theta):        # physical for theta[0] <= 0 only
        if theta[0] > 0:
            return np.full(10, PENALTY)
        return np.arange(10.0) * theta[0] + 2 * theta[1]

    jac = _Remembered(residual, np.array([1e-3, 1e-3])).jacobian(np.array([0.0, 0.0]))
    assert np.allclose(jac[:, 0], np.arange(10.0)) and np.allclose(jac[:, 1], 2.0)


def test_where_the_stages_hang_separates_what_the_dynamics_cannot():
    """A wire cut 2 mm short and its upper break-off moved with the stages re-balanced
    have the same dynamics; the stages hang 2.15 mm apart (the top wires are splayed:
    2 mm times L / h). The look-alike
    that no transfer function separates is told apart by where its stages hang."""
    from idworkbench.fitting.diagnose import Alike, Candidate, _centres_of_mass
    quad = iw.freeze_design(iw.load_model("quad2005"))
    wires = [f"springs.wire1_{s}.length" for s in ("py", "ny")]
    short = quad.with_values({w: quad.get(w) - 2e-3 for w in wires})
    apart = _centres_of_mass(iw.build(short))["top"] - _centres_of_mass(iw.build(quad))["top"]
    splay = quad.get("parameters.L1") / quad.get("parameters.h1")
    assert apart[2] == pytest.approx(2e-3 * splay, rel=5e-3) and abs(apart[0]) < 1e-9
    length = next(e for e in candidate_effects(quad) if e.name.startswith("length error of wire1_py"))
    c = Candidate(length, 1.0, 0.1, 50.0, theta=np.array([-2e-3]), sigma=np.array([1e-6]), error_after=0.03,
                  chi2_after=0.99)
    text = Alike(c, stage="top", height_difference_m=float(apart[2])).describe()
    assert text.endswith("no transfer function of the model tells them apart by 1 %; where top hangs does "
                         "(its centre of mass 2.15 mm apart: a static position measurement)"), text
