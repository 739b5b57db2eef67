"""The reference design: composition of models (a suspension mounted under a platform's
body), the combined models bsc_reference and ham_reference against their parts, the
global loop designed by the workbench's tool, the budget and the drives against an
independent frequency response, and the review's answers."""

from __future__ import annotations

import dataclasses
import json

import control
import numpy as np
import pytest

import idworkbench as iw
from idworkbench.analysis.budget import builtin_budget, compute_budget, read_budget_spec
from idworkbench.analysis.ground import ground_displacement_asd
from idworkbench.analysis.review import builtin_review, read_review_spec, review_design
from idworkbench.app.cli import main
from idworkbench.controls.loops import hierarchical_loops
from idworkbench.model.modelfile import read_model
from idworkbench.system.margins import loop_margins

GLOBAL = ["global_tst", "global_pum", "global_uim"]


@pytest.fixture(scope="module")
def bsc():
    return iw.build(iw.load_model("bsc_reference"))


@pytest.fixture(scope="module")
def review(bsc):
    return review_design(bsc, read_review_spec(builtin_review("bsc_reference")))


def _frequencies(model) -> np.ndarray:
    return np.sort(iw.linearize(model).modes().frequency_hz)


def _matched(part: np.ndarray, whole: np.ndarray) -> np.ndarray:
    """The relative distance of each of the part's modes to the nearest of the whole's."""
    return np.array([np.min(np.abs(whole - f)) / f for f in part])


# --- composition --------------------------------------------------------------------
def test_a_mounted_model_keeps_its_names_and_expressions_under_a_prefix():
    model = iw.load_model("bsc_reference")
    quad = iw.load_model("quad2005_damped")
    assert set(model.stages) == {"ground", "stage1", "stage2", "quad_top", "quad_uim", "quad_pum", "quad_tst"}
    # the quad's structure is stage2: its blades sit on it, its OSEMs measure and push against it
    assert model.springs["quad_blade1_py"].stage == "stage2"
    assert model.sensors["quad_osem_F1"].reference == "stage2"
    assert model.controls["quad_damp_T"].input == "quad_m0_osem_T"
    assert model.banks["quad_m0_osem"].members[0] == "quad_osem_F1"
    # positions: stage2's own, the mount's offset, the quad's, all still expressions
    drop = model.get("parameters.quad_drop")
    for name in ("top", "uim", "pum", "tst"):
        got = model.get(f"stages.quad_{name}.position")
        want = model.get("stages.stage2.position") + [0, 0, -drop] + quad.get(f"stages.{name}.position")
        assert np.allclose(got, want, atol=1e-15)
    # a point on the replaced body is in stage2's frame: offset + the point
    assert np.allclose(model.get("springs.quad_wire1_py.upper_position"),
                       np.array([0, 0, -drop]) + quad.get("springs.wire1_py.upper_position"))
    # the mounted parameters are the model's: changing one changes the mounted test mass
    heavier = iw.freeze_design(model).with_values({"parameters.quad_m_tst": 40.0})
    assert heavier.evaluate().stages["quad_tst"].mass == 40.0
    # the mounting file overrides a mounted parameter, and adds its own that use them
    assert model.get("parameters.quad_phi_loss") == 1e-4
    assert model.get("parameters.m_quad") == pytest.approx(sum(quad.get(f"parameters.m_{n}")
                                                                for n in ("top", "uim", "pum", "tst")))


def _mounted_on_ground(rotation) -> str:
    return ('[model]\nname = "hung"\n[stages.floor]\nfixed = true\n'
            f'[mounts.quad]\nmodel = "quad2005"\non = "floor"\nposition = [0.3, -0.2, 1.5]\nrotation = {rotation}\n')


def test_a_rigid_transform_of_the_whole_suspension_keeps_its_modes():
    """Translated and turned about z (gravity's axis), the quad is the same quad: all 24
    modes agree with quad2005's to 1e-9, and turned by 90 deg its longitudinal pendulum
    mode moves y."""
    alone = _frequencies(iw.load_model("quad2005"))
    for rotation in ("[0, 0, 0]", "[0, 0, 1.5707963267948966]", "[0, 0, -0.5]"):
        moved = read_model(_mounted_on_ground(rotation))
        assert np.max(np.abs(_frequencies(moved) / alone - 1)) < 1e-9, rotation
    turned = iw.linearize(read_model(_mounted_on_ground("[0, 0, 1.5707963267948966]"))).modes()
    first_x = iw.linearize(iw.load_model("quad2005")).modes()
    k = int(np.argmin(np.abs(turned.frequency_hz - first_x.frequency_hz[list(first_x.dominant).index("tst.x")])))
    assert turned.dominant[k] == "quad_tst.y"


def test_mount_errors_are_located():
    text = _mounted_on_ground("[0, 0, 0]")
    with pytest.raises(iw.ModelError, match="at 'mounts.quad.on': no stage 'deck'"):
        read_model(text.replace('on = "floor"', 'on = "deck"'))
    with pytest.raises(iw.ModelError, match="at 'mounts.quad.replaces': 'top' is not a fixed body"):
        read_model(text.replace('on = "floor"', 'on = "floor"\nreplaces = "top"'))
    with pytest.raises(iw.ModelError, match="at 'mounts.quad.rotation': the rotation must be numbers"):
        read_model(text.replace("rotation = [0, 0, 0]", 'rotation = [0, 0, "a"]'))
    twice = text + '[mounts.again]\nmodel = "quad2005"\non = "floor"\nprefix = "quad_"\n'
    with pytest.raises(iw.ModelError, match="mounts.again.prefix': mount 'again' brings parameter 'quad_phi_loss', "
                                            "which the models before it have"):
        read_model(twice)
    with pytest.raises(iw.ModelError, match="at 'mounts.quad.model': no model file or built-in model named"):
        read_model(text.replace('model = "quad2005"', 'model = "quad2099"'))
    with pytest.raises(iw.ModelError, match="unknown key 'offset'"):
        read_model(text.replace("position =", "offset ="))


def test_a_written_combined_model_reads_back_equal():
    model = iw.load_model("ham_reference")
    assert read_model(iw.write_model(model)) == model


# --- the combined models against their parts ------------------------------------------
def _heavy(model, parameters, scale=1e4):
    """The platform made immovable by the suspension: its masses and inertias x 1e4
    (its springs scale with them where the model says so)."""
    return model.with_values({f"parameters.{p}": scale * model.get(f"parameters.{p}") for p in parameters},
                             recut=True)


def test_bsc_reference_holds_the_quads_24_modes_when_the_stages_cannot_move():
    """The combined model's modes include the quad's: with stages 1e4 times heavier the
    quad's 24 (quad2005 alone) are among its 36 to 1e-4."""
    whole = _frequencies(_heavy(iw.load_model("bsc_reference"), ("m1", "m2", "I1_xx", "I1_zz", "I2_xx", "I2_zz")))
    assert len(whole) == 36
    assert np.max(_matched(_frequencies(iw.load_model("quad2005")), whole)) < 1e-4
    # with the real stages, the quad's modes move: the stages are part of the dynamics
    real = _frequencies(iw.load_model("bsc_reference"))
    assert np.max(_matched(_frequencies(iw.load_model("quad2005")), real)) > 1e-4


def test_ham_reference_holds_the_triples_modes_when_the_table_cannot_move():
    whole = _frequencies(_heavy(iw.load_model("ham_reference"), ("m_platform",)))
    assert len(whole) == 24
    assert np.max(_matched(_frequencies(iw.load_model("triple_small")), whole)) < 1e-4


def test_every_built_in_reference_model_is_stable_closed():
    for name in ("bsc_reference", "ham_reference", "triple_small"):
        system = iw.build(iw.load_model(name))
        assert np.linalg.eigvals(system.closed_loop().A).real.max() < 0, name


# --- global control --------------------------------------------------------------------
def test_the_global_loop_is_the_one_the_hierarchy_tool_designs(bsc):
    design = hierarchical_loops(bsc, "tm_length", ["quad_l3_coil", "quad_l2_coil", "quad_l1_coil"], 25.0,
                                (2.0, 0.3), names=GLOBAL, open=GLOBAL)
    model = bsc.model
    assert design.loops["global_tst"].gain == pytest.approx(model.get("parameters.k_global"), rel=1e-5)
    assert design.loops["global_pum"].filter.gain == pytest.approx(model.get("parameters.g_pum"), rel=1e-5)
    assert design.loops["global_uim"].filter.gain == pytest.approx(model.get("parameters.g_uim"), rel=1e-5)
    # each crossover is where the two paths' loop gains are equal (the UIM's was 0.38 of
    # the PUM's at 0.3 Hz while the tool multiplied in the PUM's gain twice)
    laws = [design.loops[n] for n in GLOBAL]
    for fc, (lower, upper) in ((2.0, (0, 1)), (0.3, (1, 2))):
        g = bsc.response([law.output for law in laws], "tm_length", np.array([fc]), open=GLOBAL)[0, 0]
        paths = [g[k] * law.gain * law.filter.response([fc])[0] for k, law in enumerate(laws)]
        assert abs(paths[upper] / paths[lower]) == pytest.approx(1.0, rel=1e-6)
    m = design.margins
    assert m.stable and abs(m.unity_gain_hz - 25.0) < 0.5
    assert m.phase_margin_deg > 40 and m.gain_margin_db > 15 and m.gain_reduction_margin_db > 15


def test_the_global_loop_margins_against_direct_solves(review, bsc):
    """The review's margins, recomputed here from the loop gain by LU solves of the
    plant on a grid of its own: the unity-gain frequency and the phase there."""
    plant = bsc.closed_loop(open=GLOBAL)
    ins, outs = list(plant.input_labels), list(plant.output_labels)
    laws = [bsc.loops[n] for n in GLOBAL]
    f = np.logspace(np.log10(20), np.log10(30), 400)
    eye = np.eye(plant.nstates)
    row = plant.C[outs.index("tm_length")]
    b = plant.B[:, [ins.index(l.output) for l in laws]]
    g = np.array([row @ np.linalg.solve(2j * np.pi * x * eye - plant.A, b) for x in f])
    loop = -np.sum(g * np.column_stack([l.gain * l.filter.response(f) for l in laws]), axis=1)
    k = np.flatnonzero((np.abs(loop[:-1]) >= 1) & (np.abs(loop[1:]) < 1))[-1]
    margins = review.global_loop.margins
    assert f[k] == pytest.approx(margins.unity_gain_hz, rel=2e-3)
    assert np.degrees(np.angle(loop[k])) + 180 == pytest.approx(margins.phase_margin_deg, abs=0.2)
    assert margins.stable


def test_loop_margins_of_a_textbook_loop():
    """L = 4 / (s + 1)^3: phase -180 deg at sqrt(3) rad/s where |L| = 1/2: 6.02 dB of gain
    margin (the old code reported infinity: it looked for phase 0)."""
    g = control.ss(control.tf([1], [1, 3, 3, 1]))
    m = loop_margins(g, control.ss(control.tf([-4], [1])), (1e-3, 1e2))
    assert m.gain_margin_db == pytest.approx(20 * np.log10(2), abs=0.01) and m.stable
    assert m.gain_reduction_margin_db == np.inf
    # conditionally stable: a type-3 loop with a double lead passes -180 deg where |L| > 1
    # (zeros at 1 rad/s, poles at 100 rad/s: -270 deg below 1 rad/s, -114 deg at 10 rad/s)
    num, den = np.polymul([1, 1], [1, 1]), np.polymul([1, 0, 0, 0], [1e-4, 2e-2, 1])
    m = loop_margins(control.ss(control.tf(num, den)), control.ss(control.tf([-10], [1])), (1e-3, 1e3))
    w = np.logspace(-2, 4, 200001)
    loop = 10 * np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    from_180 = np.degrees(np.angle(-loop))           # 0 where the loop's phase is -180 deg
    cross = np.flatnonzero((np.diff(np.sign(from_180)) != 0) & (np.abs(from_180[:-1]) < 90))
    assert m.stable and len(cross) == 2
    assert m.gain_reduction_margin_db == pytest.approx(20 * np.log10(abs(loop[cross[0]])), abs=0.05)
    assert m.gain_margin_db == pytest.approx(-20 * np.log10(abs(loop[cross[1]])), abs=0.05)


# --- budget, rms and drives ------------------------------------------------------------
def test_the_budget_and_rms_against_an_independent_response(review, bsc):
    b = review.budget
    cl = bsc.closed_loop()
    ins, outs = list(cl.input_labels), list(cl.output_labels)
    o = outs.index("quad_tst_x")
    grounds = [ins.index(n) for n in ("ground_x", "ground_y", "ground_z")]
    eye = np.eye(cl.nstates)
    for k in np.searchsorted(b.freq_hz, [0.3, 3.0, 10.0, 40.0]):
        s = 2j * np.pi * b.freq_hz[k]
        h = cl.C[o] @ np.linalg.solve(s * eye - cl.A, cl.B[:, grounds])
        asd = 10 * ground_displacement_asd("peterson_low", b.freq_hz[k])
        assert b.terms["ground"][k] == pytest.approx(np.sqrt(np.sum(np.abs(h) ** 2)) * asd, rel=1e-7)
    assert b.cumulative_rms[0] == pytest.approx(np.sqrt(np.trapezoid(b.total ** 2, b.freq_hz)), rel=1e-12)
    # the readout's term: its noise through the closed loop
    k = np.searchsorted(b.freq_hz, 20.0)
    h = cl.C[o] @ np.linalg.solve(2j * np.pi * b.freq_hz[k] * eye - cl.A, cl.B[:, ins.index("tm_length_noise")])
    assert b.terms["length_readout"][k] == pytest.approx(abs(h) * bsc.model.get("parameters.readout_noise"), rel=1e-7)


def test_each_drives_rms_is_its_filter_on_the_sensor_spectrum(review, bsc):
    spec = read_budget_spec(builtin_budget("bsc_reference"), bsc)
    at_sensor = compute_budget(bsc, dataclasses.replace(spec, target="tm_length", requirement=None))
    f = at_sensor.freq_hz
    for name in GLOBAL:
        law = bsc.loops[name]
        drive = abs(law.gain * law.filter.response(f)) * at_sensor.total
        assert review.global_loop.drive_rms[law.output] == pytest.approx(np.sqrt(np.trapezoid(drive ** 2, f)),
                                                                         rel=1e-12)
    assert review.global_loop.drive_unit["quad_l3_coil"] == "N"


def test_the_review_answers_in_words(review):
    assert review.stable and review.states > 150 and review.mechanical_modes == 36
    sentence = review.requirement_sentence()
    assert sentence.startswith("the requirement is met from 10 to 100 Hz") and "limited there by quad_osems" in sentence
    # the stage loops isolate: ground to test mass at 10 Hz, with and without them
    assert review.isolation < 1e-12 and review.isolation_open / review.isolation > 1e5
    answer = review.reach.answer()
    assert "quad_pum.roll" in answer and "weakly" in answer
    assert set(review.reach.actuator_groups) >= {"st1_act", "st2_act", "quad_m0_drive", "quad_l3_coil"}
    assert review.to_dict()["global_loop"]["margins"]["stable"] is True


def test_a_requirement_only_where_it_applies(tmp_path, bsc):
    spec = tmp_path / "b.toml"
    spec.write_text('target = "quad_tst_x"\nband_hz = [1.0, 100.0]\npoints = 50\n'
                    '[sources.readout]\ninputs = ["tm_*_noise"]\n'
                    '[requirement]\nasd = 1e-30\nfrom_hz = 20.0\nto_hz = 50.0\n')
    b = compute_budget(bsc, read_budget_spec(spec, bsc))
    inside = (b.freq_hz >= 20) & (b.freq_hz <= 50)
    assert np.all(np.isnan(b.requirement[~inside])) and np.all(b.requirement[inside] == 1e-30)
    assert b.meets_requirement() is False and "everywhere it applies (20.2-47.1 Hz)" in str(b)
    sentence = b.requirement_sentence(10.0)
    assert sentence.startswith("the requirement (20.2 to 47.1 Hz) is NOT met from 20.2 to 47.1 Hz")
    assert "limited there by readout" in sentence and sentence.endswith(")")    # at 10 Hz: no requirement
    spec.write_text(spec.read_text().replace('inputs = ["tm_*_noise"]', 'inputs = ["tmx_*"]'))
    with pytest.raises(iw.ModelError, match="the pattern 'tmx_\\*' matches no input"):
        read_budget_spec(spec, bsc)


def test_peterson_models_against_pygwinc():
    """At the start of each of Peterson's period bands (where pygwinc's interpolation
    and the table's own law agree) the two agree to 1e-3."""
    seismic = pytest.importorskip("gwinc.noise.seismic")
    periods = np.array([0.1, 0.17, 0.4, 0.8, 1.24, 2.4, 4.3, 5, 6, 10, 12, 15.6, 21.9, 31.6, 45, 70, 101, 154, 328])
    ours = ground_displacement_asd("peterson_low", 1 / periods)
    assert np.max(np.abs(ours / seismic.seismic_ground_NLNM(1 / periods) - 1)) < 1e-3
    periods = np.array([0.1, 0.22, 0.32, 0.8, 3.8, 4.6, 6.3, 7.9, 15.4, 20.0])
    ours = ground_displacement_asd("peterson_high", 1 / periods)
    assert np.max(np.abs(ours / seismic.seismic_ground_NHNM(1 / periods) - 1)) < 1e-3


def test_a_measured_floor_spectrum_extended_by_the_standard_model(tmp_path, test_data, bsc):
    import shutil
    shutil.copy(test_data / "dtt" / "test_DTT_20_f_pts.xml", tmp_path / "floor.xml")
    (tmp_path / "b.toml").write_text('target = "quad_tst_x"\nband_hz = [0.1, 100.0]\npoints = 200\n'
                                     '[sources.ground]\ninputs = ["ground_x"]\nfile = "floor.xml"\n'
                                     'scale = 1e-9\nintegrate = 1\nstandard = "peterson_low"\nasd = 10\n')
    spectrum = read_budget_spec(tmp_path / "b.toml", bsc).sources[0].spectrum
    text = np.loadtxt(test_data / "dtt" / "test_DTT_20_f_pts.txt")[1:]      # 1..19 Hz
    measured = 1e-9 * text[:, 1] / (2 * np.pi * text[:, 0])
    assert spectrum(np.array([5.0]))[0] == pytest.approx(measured[4], rel=1e-9)
    for f in (0.3, 50.0):     # outside the file's lines, the model
        assert spectrum(np.array([f]))[0] == pytest.approx(10 * ground_displacement_asd("peterson_low", f), rel=1e-12)


def test_the_review_command(capsys):
    assert main(["review", "ham_reference", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "ham_reference" and out["global_loop"] is None
    assert out["requirement"].startswith("no requirement set")
    assert main(["review", "quad2005"]) == 2
    assert "needs a specification" in capsys.readouterr().err
    assert main(["review", "ham_reference", "--blends-plot", "b.png"]) == 2
    assert "designed_blends" in capsys.readouterr().err


def test_the_review_shows_the_designed_blends_beside_the_hand_set_ones(review):
    """Issue 32: bsc_optimal's stage-1 blends, designed from the sensors' noise and the
    ground, hold stage 1 and the test mass lower over 0.1-10 Hz than bsc_reference's
    hand-set ones, and bsc_corrected's sensor correction lower still (measured: stage 1
    9.02e-8, 5.1e-9, 1.76e-9 m; the test mass 4.07e-11, 3.6e-12, 1.78e-12 m), under the
    same budget with the ground seismometers' own noise in it; the loops reading them
    stable with their margins kept (the review computes a horizontal one; all six,
    measured once: 37.2 deg least phase margin, hand-set and designed)."""
    blends = review.blends
    assert blends is not None and blends.designed_models == ("bsc_optimal", "bsc_corrected")
    for target in ("stage1_x", "quad_tst_x"):
        hand_set, designed, corrected = blends.rms[target]
        assert corrected < 0.7 * designed < 0.35 * hand_set, target
    assert set(blends.margins) == {"loop1_h1"}
    for margins in blends.margins.values():
        assert all(m.stable and m.phase_margin_deg > 30 for m in margins)
    assert "blends hand-set and designed (bsc_optimal, bsc_corrected)" in review.headline()
    assert review.to_dict()["blends"]["rms"]["stage1_x"]["bsc_corrected"] == blends.rms["stage1_x"][2]


def test_the_review_report_holds_its_figures(review, tmp_path):
    """The report's review section on bsc_reference's review (the whole `idwb report all
    bsc_reference`, rendered in a browser, is in make test-slow): the headline, the
    blends' figure, the budget's, every image a decodable PNG."""
    import base64
    import re

    from idworkbench.app.report import Report, review_section
    report = Report("bsc_reference: review")
    review_section(report, review)
    html = report.html()
    assert "Design review of bsc_reference" in html and "blends hand-set and designed" in html
    images = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([^"]+)"', html)
    assert len(images) >= 2 and all(base64.b64decode(i).startswith(b"\x89PNG") for i in images)


def test_the_designed_blends_plot_as_budgets_side_by_side(review, tmp_path):
    """One log-log panel per target, a line per design, the rms in each legend."""
    fig = review.blends.plot(tmp_path / "blends.png")
    assert (tmp_path / "blends.png").stat().st_size > 20_000
    assert len(fig.axes) == 2 and all(ax.get_xscale() == ax.get_yscale() == "log" for ax in fig.axes)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(labels) == 3 and labels[2].startswith("bsc_corrected:")
    assert f"{review.blends.rms['stage1_x'][2]:.3g}" in labels[2]


def test_a_sensor_correction_in_a_model_file(tmp_path):
    """A model-file correction with design = "optimal" feeds the ground seismometer
    forward through the filter sensor_correction designs for its noises; the corrected
    signal reads the position sensor's noise unchanged and the seismometer's through H.
    A hand-set one takes its filter; either refused, at its line, without what it needs."""
    from idworkbench.system.blends import sensor_correction
    from idworkbench.system.freqresp import frequency_response
    system = iw.build(iw.load_model("bsc_corrected"))
    law = system.model.evaluate().controls["sc1_h1"]
    assert law.design == "optimal" and law.tilt is not None
    h = sensor_correction(law.ground_motion, law.seismometer_noise, tilt=law.tilt)
    f = np.logspace(-3, 1, 9)
    sys = system.open_loop
    outputs, inputs = list(sys.output_labels), list(sys.input_labels)
    row = outputs.index("sc1_h1")

    def through(noise):
        col = inputs.index(noise)
        return frequency_response(sys.A, sys.B[:, [col]], sys.C[[row]], sys.D[[row]][:, [col]], f)[:, 0, 0]

    assert np.allclose(through("pos1_h1_noise"), 1, rtol=1e-9)
    seis, row_s = inputs.index("gseis_h1_noise"), outputs.index("gseis_h1")
    alone = frequency_response(sys.A, sys.B[:, [seis]], sys.C[[row_s]], sys.D[[row_s]][:, [seis]], f)[:, 0, 0]
    assert np.allclose(through("gseis_h1_noise"), h.response(f)[1] * alone, rtol=1e-6, atol=1e-12)
    base = f'extends = "{iw.builtin.path("models", "bsc_optimal")}"'
    text = iw.builtin.path("models", "bsc_corrected").read_text().replace('extends = "bsc_optimal"', base)
    hand = tmp_path / "hand.toml"
    start = text.index("[controls.sc1_v1]")
    table = text[start:text.index("\n\n", start)]
    hand.write_text(text.replace(table, '[controls.sc1_v1]\nkind = "correction"\nsensor = "pos1_v1"\n'
                                        'seismometer = "gseis_v1"\nfilter = { gain = 0.5 }'))
    halved = iw.build(iw.load_model(hand)).open_loop
    row, col = list(halved.output_labels).index("sc1_v1"), list(halved.input_labels).index("gseis_v1_noise")
    row_s = list(halved.output_labels).index("gseis_v1")
    got = frequency_response(halved.A, halved.B[:, [col]], halved.C[[row, row_s]], halved.D[[row, row_s]][:, [col]], f)
    assert np.allclose(got[:, 0, 0], 0.5 * got[:, 1, 0], rtol=1e-9)
    hand.write_text(text.replace(table, '[controls.sc1_v1]\nkind = "correction"\nsensor = "pos1_v1"\n'
                                        'seismometer = "gseis_v1"'))
    with pytest.raises(iw.ModelError, match="hand.toml.*controls.sc1_v1.filter.*a hand-set correction needs filter"):
        iw.load_model(hand)
    hand.write_text(text.replace('ground_motion = { gain = "ground_model", resonant_poles = [["f_microseism", '
                                 '"q_microseism"]] }\n', "", 1))
    with pytest.raises(iw.ModelError, match="controls.sc1_v1.ground_motion.*an optimal correction needs ground_motion"):
        iw.load_model(hand)


def test_an_optimal_blend_is_designed_at_build_time_and_needs_its_noises(tmp_path):
    """A model-file blend with design = "optimal" gets the filters optimal_blend designs
    for its two noises (complementary, the same as designing them by hand); without a
    noise it is refused at its line."""
    from idworkbench.system.blends import optimal_blend
    system = iw.build(iw.load_model("bsc_optimal"))
    blend = system.model.evaluate().controls["blend1_v1"]
    assert blend.design == "optimal"
    direct = optimal_blend({"low": blend.low_noise, "high": blend.high_noise})
    f = np.logspace(-3, 1, 9)
    sys = system.open_loop
    outputs, inputs = list(sys.output_labels), list(sys.input_labels)
    # the blend's output reads the position sensor's noise through the low filter
    row, col = outputs.index("blend1_v1"), inputs.index("pos1_v1_noise")
    from idworkbench.system.freqresp import frequency_response
    h = frequency_response(sys.A, sys.B[:, [col]], sys.C[[row]], sys.D[[row]][:, [col]], f)[:, 0, 0]
    assert np.allclose(h, direct.response(f)[0], rtol=1e-6, atol=1e-12)
    text = (iw.builtin.path("models", "bsc_optimal").read_text()
            .replace('extends = "bsc_reference"', f'extends = "{iw.builtin.path("models", "bsc_reference")}"'))
    cut = text.index("high_noise", text.index("[controls.blend1_h2]"))
    bad = tmp_path / "bad.toml"
    bad.write_text(text[:cut] + text[text.index("\n", cut) + 1:])
    with pytest.raises(iw.ModelError, match="bad.toml.*controls.blend1_h2.high_noise.*an optimal blend needs high_noise"):
        iw.load_model(bad)


def test_an_optimal_blend_in_a_model_file_takes_its_objective(tmp_path):
    """objective = "h2" with band_hz: the pair optimal_blend designs in that band; over
    every frequency, where both noises are flat at high frequency, refused at its law
    with what would do."""
    from idworkbench.system.blends import optimal_blend
    from idworkbench.system.freqresp import frequency_response
    text = (iw.builtin.path("models", "bsc_optimal").read_text()
            .replace('extends = "bsc_reference"', f'extends = "{iw.builtin.path("models", "bsc_reference")}"'))
    at = text.index('design = "optimal"', text.index("[controls.blend1_v1]"))
    h2 = tmp_path / "h2.toml"
    h2.write_text(text[:at] + 'objective = "h2"\nband_hz = [0.1, 10.0]\n' + text[at:])
    system = iw.build(iw.load_model(h2))
    blend = system.model.evaluate().controls["blend1_v1"]
    direct = optimal_blend({"low": blend.low_noise, "high": blend.high_noise}, objective="h2", band_hz=(0.1, 10.0))
    sys = system.open_loop
    row, col = list(sys.output_labels).index("blend1_v1"), list(sys.input_labels).index("pos1_v1_noise")
    f = np.logspace(-3, 1, 9)
    h = frequency_response(sys.A, sys.B[:, [col]], sys.C[[row]], sys.D[[row]][:, [col]], f)[:, 0, 0]
    assert np.allclose(h, direct.response(f)[0], rtol=1e-6, atol=1e-12)
    h2.write_text(text[:at] + 'objective = "h2"\n' + text[at:])
    with pytest.raises(iw.ModelError, match=r"h2.toml.*controls.blend1_v1.*needs the sensor least noisy at high "
                                            r"frequency.*a band \[low, high\]"):
        iw.build(iw.load_model(h2))
