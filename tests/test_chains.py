"""Measurement chains (issue 47): delays, converters, analog and Foton filters and a
readout's loop as parts of a model, exact in the frequency domain; the diagnosis
names a chain's delay and stage beside a mechanical effect, and tells a delay from a
stiffness."""

import dataclasses

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.data.simulate import simulate_measurement
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import diagnose, fit_effects
from idworkbench.fitting.loop import CHAINS
from idworkbench.model.elements import Chain, Resonance
from idworkbench.model.filters import Filter
from idworkbench.model.modelfile import read_model, write_model

foton = pytest.importorskip("foton")

RATE = 16384
MODULE = "ETMX_L1_COILOUTF"
DESIGNS = {0: 'zpk([1],[10],1,"n")',                        # FM1: a coil driver's compensation
           1: 'ellip("LowPass",4,1,60,800)',                # FM2: an anti-imaging low-pass, two sections
           3: 'zpk([],[500;500],1,"n")'}                    # FM4: two poles at 500 Hz


@pytest.fixture
def foton_file(tmp_path):
    """A Foton file written by python-foton itself (the front end's reader, not ours)."""
    path = tmp_path / "H1SUSETMX.txt"
    path.write_text(f"# FILTERS FOR ONLINE SYSTEM\n#\n# MODULES {MODULE} OTHER_MODULE\n#\n"
                    f"# SAMPLING RATE {RATE}\n#\n")
    file = foton.FilterFile(str(path))
    for index, design in DESIGNS.items():
        file[MODULE][index].design = design
        file[MODULE][index].name = f"fm{index + 1}"
    file.write()
    return path


def chain_model(tmp_path, chain: str, name: str = "chained.toml") -> iw.Model:
    path = tmp_path / name
    path.write_text(f'[model]\nextends = "quad2005_damped"\n\n{chain}')
    return iw.load_model(path)


CHAIN = f'''[chains.l1_exc]
signal = "uim_x_force"
gain = 2.0
counts_per_volt = 4.0
delay = 1e-3
delay_samples = 2
sample_rate_hz = {RATE}
filter = {{ zeros_hz = [1], poles_hz = [10] }}
foton = {{ file = "H1SUSETMX.txt", module = "{MODULE}", filters = [1, 2, 4] }}
stage_zero_hz = 30
stage_pole_hz = 90

[chains.darm]
signal = "tst_x"
counts_per_volt = 8.0
time_constant = 1e-4
loop = {{ gain = 100, poles_hz = [0, 0], zeros_hz = [3] }}
loop_delay = 2e-4
'''


def test_a_chain_is_its_formula_with_the_foton_module_as_python_foton_evaluates_it(tmp_path, foton_file):
    model = chain_model(tmp_path, CHAIN)
    system = iw.build(model)
    assert "l1_exc" in system.input_names() and "darm" in system.output_names()
    f = np.geomspace(0.1, 4000, 300)
    s = 2j * np.pi * f
    module = foton.FilterFile(str(foton_file))[MODULE]
    fm = module[0].freqresp(f) * module[1].freqresp(f) * module[3].freqresp(f)
    drive = (2.0 / 4.0 * np.exp(-s * (1e-3 + 2 / RATE)) * (1 + s / (2 * np.pi)) / (1 + s / (2 * np.pi * 10)) * fm
             * (1 + s / (2 * np.pi * 30)) / (1 + s / (2 * np.pi * 90)))                 # a DAC divides
    loop = 100 * (1 + s / (2 * np.pi * 3)) / (s / (2 * np.pi)) ** 2 * np.exp(-s * 2e-4)
    readout = 8.0 / (1 + s * 1e-4) / (1 + loop)                                         # an ADC multiplies
    physics = system.response("uim_x_force", "tst_x", f)
    measured = system.response("l1_exc", "darm", f)
    assert np.max(np.abs(measured / (physics * drive * readout) - 1)) < 1e-12
    # the chains are outside the physics: the model's own signals and states are as without them
    plain = iw.build(iw.load_model("quad2005_damped"))
    assert np.allclose(physics, plain.response("uim_x_force", "tst_x", f), rtol=1e-12)
    assert system.closed_loop().nstates == plain.closed_loop().nstates
    # written and read back: the same chains (the Foton file by its path)
    again = read_model(write_model(model), str(tmp_path / "again.toml"))
    assert again.chains == model.chains
    assert np.allclose(iw.build(again).response("l1_exc", "darm", f), measured, rtol=1e-12)


RESONANCES = '''
[resonances.mount]
chain = "l1_exc"
frequency_hz = 92.6
q = 200
antiresonance_hz = 93.4
antiresonance_q = 210

[resonances.cable]
chain = "l1_exc"
frequency_hz = 56.0
q = 40
antiresonance_hz = 55.0
antiresonance_q = 35
'''


def resonant(s, f, q):
    w = 2 * np.pi * f
    return 1 + s / (w * q) + (s / w) ** 2


def darm_like(f):
    """An open-loop gain with a unity-gain frequency near 50 Hz and 30 degrees of margin."""
    s = 2j * np.pi * np.asarray(f)
    return 40 * (1 + s / (2 * np.pi * 20)) / (s / (2 * np.pi * 10)) ** 2 / (1 + s / (2 * np.pi * 300))


@pytest.fixture
def olg_file(tmp_path):
    """A measured open-loop gain as DTT writes its text export of IN1 / IN2 (-G)."""
    f = np.geomspace(5, 1100, 400)
    table = np.column_stack([f, (-darm_like(f)).real, (-darm_like(f)).imag])
    np.savetxt(tmp_path / "olg.txt", table)
    return f


def test_a_chains_resonances_and_a_calibrated_readout_are_their_formulas(tmp_path, olg_file):
    """Every resonance of a chain multiplies it; a readout calibrated for its loop is
    1 + e G / (1 + G) with e from the calibration's actuation error: 1 when that is
    exact, and at the measured loop's own lines the formula exactly."""
    calibrated = '''
[chains.cal]
signal = "tst_x"
loop = { file = "olg.txt", sign = -1 }
loop_calibrated = true
calibration_actuation_error = 0.12
calibration_actuation_delay = 3e-4
'''
    model = chain_model(tmp_path, '[chains.l1_exc]\nsignal = "uim_x_force"\n' + RESONANCES + calibrated)
    assert "2 chain resonances" in model.summary()
    system = iw.build(model)
    f = olg_file[(olg_file > 40) & (olg_file < 130)]
    s = 2j * np.pi * f
    g = darm_like(f)
    error = np.exp(s * 3e-4) / 1.12 - 1
    expected = (resonant(s, 93.4, 210) / resonant(s, 92.6, 200) * resonant(s, 55.0, 35) / resonant(s, 56.0, 40)
                * (1 + error * g / (1 + g)))
    physics = system.response("uim_x_force", "tst_x", f)
    assert np.max(np.abs(system.response("l1_exc", "cal", f) / (physics * expected) - 1)) < 1e-12
    # between the lines: interpolated in log frequency, within 1e-4 of the loop itself
    between = np.sqrt(f[1:] * f[:-1])
    measured = model.chains["cal"].loop.response(between)
    assert np.max(np.abs(measured / darm_like(between) - 1)) < 1e-4
    exact = dataclasses.replace(model.chains["cal"], calibration_actuation_error=0.0, calibration_actuation_delay=0.0)
    exact_system = iw.build(dataclasses.replace(model, chains={**model.chains, "cal": exact}))
    assert np.allclose(exact_system.response("uim_x_force", "cal", f), physics, rtol=1e-12)
    again = read_model(write_model(model), str(tmp_path / "again.toml"))
    assert again.resonances == model.resonances and again.chains == model.chains
    assert np.allclose(iw.build(again).response("l1_exc", "cal", f), system.response("l1_exc", "cal", f), rtol=1e-12)


@pytest.mark.parametrize("table, message, where", [
    ('[resonances.r]\nchain = "l1_exk"\nfrequency_hz = 9\nq = 9\nantiresonance_hz = 9\nantiresonance_q = 9',
     "no measurement chain named 'l1_exk' (expected one of the nearest: l1_exc)", "resonances.r.chain"),
    ('[resonances.r]\nchain = "l1_exc"\nfrequency_hz = 9\nq = 0\nantiresonance_hz = 9\nantiresonance_q = 9',
     "q 0 is not positive", "resonances.r.q"),
    ('[resonances.r]\nchain = "l1_exc"\nfrequency_hz = 9', "missing field 'q'", "resonances.r"),
    ('[chains.cal]\nsignal = "tst_x"\nloop_calibrated = true', "needs the loop it is calibrated for",
     "chains.cal.loop_calibrated"),
    ('[chains.cal]\nsignal = "tst_x"\nloop = { file = "none.txt" }', "no measured response", "chains.cal.loop"),
    ('[chains.cal]\nsignal = "tst_x"\nloop = { file = "olg.txt", sign = 2 }', "sign 2", "chains.cal.loop"),
    ('[chains.cal]\nsignal = "tst_x"\nloop = { file = "olg.txt", sing = -1 }', "unknown key 'sing'",
     "chains.cal.loop.sing"),
    ('[chains.cal]\nsignal = "tst_x"\nloop = { file = "bad.txt" }', "bad.txt:3: '7 1.0 x'", "chains.cal.loop"),
    ('[chains.cal]\nsignal = "tst_x"\nloop = { file = "back.txt" }', "back.txt:2: frequency 5 Hz after 6 Hz",
     "chains.cal.loop"),
])
def test_a_wrong_resonance_or_measured_loop_is_a_located_error(tmp_path, olg_file, table, message, where):
    (tmp_path / "bad.txt").write_text("# f re im\n5 1 0\n7 1.0 x\n")
    (tmp_path / "back.txt").write_text("6 1 0\n5 1 0\n")
    with pytest.raises(iw.ModelError) as err:
        iw.build(chain_model(tmp_path, f'[chains.l1_exc]\nsignal = "uim_x_force"\n\n{table}\n'))
    text = str(err.value)
    assert message in text and "chained.toml:" in text and f"at '{where}" in text, text


def test_a_foton_module_that_is_not_there_is_a_located_error(tmp_path, foton_file):
    cases = {
        'file = "NONE.txt", module = "X", filters = [1]': "no Foton file",
        f'file = "H1SUSETMX.txt", module = "{MODULE[:-1]}", filters = [1]': f"nearest: {MODULE}",
        f'file = "H1SUSETMX.txt", module = "{MODULE}", filters = [3]': f"FM3 of {MODULE} in H1SUSETMX.txt is empty",
        f'file = "H1SUSETMX.txt", module = "{MODULE}", filters = [11]': "not FM numbers",
        f'file = "H1SUSETMX.txt", module = "{MODULE}", filters = []': "not FM numbers",
        f'file = "H1SUSETMX.txt", module = "{MODULE}", filters = 1': "filters is not a list",
        'file = "H1SUSETMX.txt", filters = [1]': "needs its file and module",
        f'file = "H1SUSETMX.txt", module = "{MODULE}", filters = [1], gain = 2': "unknown key 'gain'",
    }
    for k, (table, message) in enumerate(cases.items()):
        with pytest.raises(iw.ModelError) as err:
            chain_model(tmp_path, f'[chains.c]\nsignal = "uim_x_force"\nfoton = {{ {table} }}\n', f"bad{k}.toml")
        assert message in str(err.value) and f"bad{k}.toml" in str(err.value), table
        assert f"bad{k}.toml:6 at 'chains.c.foton" in str(err.value), table


@pytest.mark.parametrize("table, message", [
    ('signal = "uim_x_forse"', "no model signal for the chain named 'uim_x_forse'"),
    ('signal = "uim_x_force"\ndelay = -1e-3', "delay is negative"),
    ('signal = "uim_x_force"\ndelay = 4', "delay 4 s is over a second"),
    ('signal = "uim_x_force"\ngain = 0', "gain is zero"),
    ('signal = "uim_x_force"\nstage_zero_hz = 3', "both > 0 Hz"),
    ('signal = "uim_x_force"\ndelay_samples = 3', "delay_samples needs the sample rate"),
    ('signal = "uim_x_force"\ncounts_per_volt = -2', "counts_per_volt is negative"),
    ('signal = "uim_x_force"\nsignl = "x"', "unknown key 'signl'"),
])
def test_a_wrong_chain_is_a_located_error(tmp_path, table, message):
    with pytest.raises(iw.ModelError) as err:
        iw.build(chain_model(tmp_path, f"[chains.c]\n{table}\n"))
    assert message in str(err.value) and "chained.toml" in str(err.value) and "chains.c" in str(err.value)


def test_a_chain_named_like_a_signal_is_refused(tmp_path):
    with pytest.raises(iw.ModelError, match="chain 'tst_y' has the name of a model signal"):
        iw.build(chain_model(tmp_path, '[chains.tst_y]\nsignal = "tst_x"\n'))


# --- diagnosis --------------------------------------------------------------------------
DRIVES = ["vc_v1", "vc_h1", "vc_v2", "h2_exc", "vc_v3", "vc_h3"]     # vc_h2 through its chain


@pytest.fixture(scope="module")
def chained_platform():
    """The Stanford platform with a chain on one voice coil's drive, as designed (no
    delay, no stage): what a user starts from."""
    platform = iw.freeze_design(iw.load_model("stanford_platform"))
    return dataclasses.replace(platform, chains={"h2_exc": Chain(signal="vc_h2")})


def measured(model, seed, drives=DRIVES):
    system = iw.build(model)
    return simulate_measurement(system, drives, list(system.sensors), band_hz=(3, 30), resolution_hz=0.5,
                                averages=10, readout_noise=0.01, seed=seed)


def with_chain(model, **fields):
    return dataclasses.replace(model, chains={"h2_exc": Chain(signal="vc_h2", **fields)})


def test_the_screening_tells_a_delay_from_a_stiffness(chained_platform, pool):
    """A delay turns the phase and leaves the magnitude; a stiffer spring moves a
    resonance, magnitude and phase together. A chain's delay is refitted with every
    candidate: hidden alone, it is all the diagnosis finds (no candidate adds to it);
    the next test: it is the loop's one step, and a stiffness hidden alone is named
    with the delay fitted beside it at zero."""
    drives = ["vc_v1", "h2_exc"]
    delayed = measured(with_chain(chained_platform, delay=3e-3), 11, drives)
    d = diagnose(chained_platform, delayed, executor=pool)
    print(d)
    assert d.chi2_before > 1000 and d.nuisance_chi2 < 1.5
    assert d.best is None and not any(c.significant for c in d.candidates)


@pytest.mark.slow       # 30 s: the loop on the delay, and a diagnosis and a fit of the stiffness
def test_a_hidden_delay_is_the_loops_one_step_and_a_stiffness_leaves_the_delay_at_zero(chained_platform, pool):
    drives = ["vc_v1", "h2_exc"]
    delayed = measured(with_chain(chained_platform, delay=3e-3), 11, drives)
    result = iw.run_loop(chained_platform, delayed, executor=pool)
    print(result)
    assert [s.how for s in result.steps] == [CHAINS] and result.consistent
    assert result.model.chains["h2_exc"].delay == pytest.approx(3e-3, rel=0.01)
    stiffer = measured(chained_platform.with_values({f"springs.spring{k}.stiffness.{a}.{a}":
                                                     chained_platform.get(f"springs.spring{k}.stiffness.{a}.{a}") * 1.03
                                                     for k in (1, 2, 3) for a in ("x", "y", "z")}), 12, drives)
    d = diagnose(chained_platform, stiffer, executor=pool)
    print(d)
    assert d.best is not None and d.best.effect.kind in ("stiffness", "stiffness_component")
    assert d.best.theta[0] == pytest.approx(0.03, rel=0.02)
    fitted, _ = fit_effects(chained_platform, stiffer, [d.best.effect], executor=pool)
    assert abs(fitted.chains["h2_exc"].delay) < 1e-5


@pytest.mark.slow       # 50-120 s per draw on two cores
@pytest.mark.parametrize("seed", [101, 202, 303])
def test_a_hidden_delay_stage_and_mechanical_effect_are_each_named_at_their_size(chained_platform, pool, seed):
    """The hidden-chain harness: a 2 ms delay and a coil-driver stage (zero 4 Hz, pole
    12 Hz) in one drive's chain, and the platform's centre of mass 6 mm off, at once.
    The loop names all three at their sizes, and no stiffness for the delay."""
    truth = with_chain(chained_platform.with_values({"stages.platform.com.y": 0.006}, recut=True),
                       delay=2e-3, filter=Filter(zeros_hz=(4.0,), poles_hz=(12.0,)))
    data = measured(truth, seed)
    result = iw.run_loop(chained_platform, data, executor=pool)
    print(result)
    named = {e for step in result.steps for e in step.effects}
    assert "unknown delay in chain h2_exc" in named and "centre-of-mass offset of platform" in named
    assert any(e.startswith("unmodelled zero and pole in chain h2_exc") for e in named)
    assert not any("stiffness" in e for e in named)
    assert result.consistent and result.chi2_after <= 1.1 * compare(iw.build(truth), data).chi2_per_point
    chain = result.model.chains["h2_exc"]
    assert chain.delay == pytest.approx(2e-3, rel=0.02)
    assert (chain.stage_zero_hz, chain.stage_pole_hz) == pytest.approx((4.0, 12.0), rel=0.03)
    assert result.model.get("stages.platform.com.y") == pytest.approx(0.006, rel=0.01)



CALIBRATED = dict(loop=Filter(gain=37.0, zeros_hz=(4.0,), poles_hz=(0.0, 0.0)), loop_calibrated=True)


def test_a_calibrated_readouts_actuation_error_is_named_at_its_size(chained_platform, pool):
    """One geophone read as through a loop (unity gain near 10 Hz, in the band) and
    calibrated for it, the calibration's actuation model 15 % weak and 0.5 ms early:
    the diagnosis names the calibration's error at both sizes, within twice their
    uncertainties, and the chain's own delay stays at zero."""
    model = dataclasses.replace(chained_platform, chains={**chained_platform.chains,
                                                          "geo_cal": Chain(signal="geo_h2", **CALIBRATED)})
    truth = model.with_values({"chains.geo_cal.calibration_actuation_error": 0.15,
                               "chains.geo_cal.calibration_actuation_delay": 5e-4})
    system = iw.build(truth)
    data = simulate_measurement(system, ["vc_h2", "vc_v1"], ["geo_cal", "geo_h1"], band_hz=(3, 30),
                                resolution_hz=0.5, averages=10, readout_noise=0.01, seed=21)
    d = diagnose(model, data, executor=pool)
    print(d)
    assert d.best is not None and d.best.effect.name == "actuation error of the calibration of chain geo_cal"
    assert np.all(np.abs(d.best.theta - [0.15, 5e-4]) < 2 * d.best.sigma + [0.005, 2e-5]), (d.best.theta, d.best.sigma)
    assert d.best.chi2_after < 1.5


@pytest.mark.slow       # a few minutes on two cores
def test_two_narrow_resonances_and_an_inductive_crosstalk_of_a_chain_are_each_named_where_they_are(
        chained_platform, pool):
    """Several narrow features in one chain (issue 47, item 3): two resonances with
    their zero pairs (9.0 Hz Q 40 / 9.3 Hz Q 45 and 21 Hz Q 60 / 20.4 Hz Q 50) and an
    inductive crosstalk of the drive into another voice coil (3 % at the band's centre,
    its L/R corner at 5 kHz, far above the band: a derivative there). The loop names
    each, the two resonances as two elements of the model at their frequencies."""
    centre = np.sqrt(3 * 30)
    truth = dataclasses.replace(
        with_chain(chained_platform, leak_signal="vc_h1", leak_gain=0.03 * 5000 / centre, leak_corner_hz=5000),
        resonances={"a": Resonance("h2_exc", 9.0, 40, 9.3, 45), "b": Resonance("h2_exc", 21.0, 60, 20.4, 50)})
    data = measured(truth, 7)
    result = iw.run_loop(chained_platform, data, executor=pool)
    print(result)
    named = [e for step in result.steps for e in step.effects]
    assert "inductive crosstalk of chain h2_exc into vc_h1" in named
    assert result.consistent and not any(s.implausible for s in result.steps)
    found = sorted(result.model.resonances.values(), key=lambda r: r.frequency_hz)
    assert [r.chain for r in found] == ["h2_exc", "h2_exc"]
    for r, (fp, q, fz, qz) in zip(found, [(9.0, 40, 9.3, 45), (21.0, 60, 20.4, 50)]):
        assert (r.frequency_hz, r.antiresonance_hz) == pytest.approx((fp, fz), rel=2e-3)
        assert (r.q, r.antiresonance_q) == pytest.approx((q, qz), rel=0.15)
    chain = result.model.chains["h2_exc"]
    assert chain.leak_gain * centre / chain.leak_corner_hz == pytest.approx(0.03, rel=0.05)


def test_a_drives_and_a_readouts_chain_with_one_transfer_function_between_them_are_offered_once(chained_platform):
    """Through one drive's chain and one readout's, a lag, a stage or a resonance in
    either is the same to the data: the library offers it once, in the drive's chain.
    With a second drive through the readout only, the two chains differ and each has
    its own."""
    from idworkbench.fitting.effects import candidate_effects
    model = dataclasses.replace(chained_platform, chains={**chained_platform.chains,
                                                          "geo_cal": Chain(signal="geo_h2")})
    system = iw.build(model)

    def offered(drives):
        data = simulate_measurement(system, drives, ["geo_cal"], band_hz=(3, 30), resolution_hz=1.0, seed=1)
        names = [e.name for e in candidate_effects(model, data, resonances_hz=[9.0])]
        return {chain: [n for n in names if n.startswith(("unmodelled resonance in chain", "unmodelled pole (lag)",
                                                          "unmodelled zero and pole")) and f"chain {chain}" in n]
                for chain in ("h2_exc", "geo_cal")}

    one = offered(["h2_exc"])
    assert len(one["h2_exc"]) == 5 and one["geo_cal"] == []          # a lag, 3 stages, a resonance
    two = offered(["h2_exc", "vc_v1"])
    assert len(two["h2_exc"]) == 5 and len(two["geo_cal"]) == 5
