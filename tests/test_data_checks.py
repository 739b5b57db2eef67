"""Data that cannot judge a model is refused or said to be so, never 'consistent';
channel maps take measured names and units to a model's signals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

import idworkbench as iw
from idworkbench.app.cli import main
from idworkbench.data.channelmap import channel_map, read_channel_map
from idworkbench.data.simulate import measure_model

F = np.linspace(2.0, 20.0, 60)


@pytest.fixture(scope="module")
def platform():
    return iw.load_model("stanford_platform")


@pytest.fixture(scope="module")
def system(platform):
    return iw.build(platform)


def transfer(system, response=None, sigma=0.01, coherence=None, freqs=F, source="probe.h5"):
    h = system.response(["vc_v1"], ["geo_v1", "geo_v2"], freqs, closed=False) if response is None else response
    sigma = np.broadcast_to(sigma, h.shape).astype(float)
    return iw.TransferData(np.asarray(freqs, float), h, ["geo_v1", "geo_v2"], ["vc_v1"], sigma, coherence,
                           source=source)


@pytest.mark.parametrize("freqs, said", [
    (np.r_[-1.0, F[1:]], r"probe.h5 at 'frequency_hz': frequency point 1 of 60 is -1 Hz"),
    (np.r_[0.0, F[1:]], r"frequency point 1 of 60 is 0 Hz"),
    (np.r_[F[:5], F[4], F[6:]], r"point 6 \(3.22034 Hz\) does not follow point 5"),
    (np.r_[F[1], F[0], F[2:]], r"point 2 \(2 Hz\) does not follow point 1"),
    (np.r_[np.nan, F[1:]], r"frequency point 1 of 60 is nan Hz"),
])
def test_bad_frequencies_are_refused_with_their_place(system, freqs, said):
    h = np.ones((60, 2, 1), complex)
    with pytest.raises(iw.WorkbenchError, match=said):
        transfer(system, h, freqs=freqs)


@pytest.mark.parametrize("field, value, said", [
    ("uncertainty", 0.0, r"uncertainty 0 at 2 Hz \(point 1\), channel geo_v1 <- vc_v1"),
    ("uncertainty", np.nan, r"uncertainty nan at"),
    ("coherence", 1.5, r"coherence 1.5 at"),
    ("coherence", 0.0, r"coherence 0 at"),
    ("coherence", -0.2, r"coherence -0.2 at"),
])
def test_bad_uncertainty_and_coherence_are_refused(system, field, value, said):
    sigma, coherence = np.full((60, 2, 1), 0.01), np.full((60, 2, 1), 0.9)
    {"uncertainty": sigma, "coherence": coherence}[field][0, 0, 0] = value
    with pytest.raises(iw.WorkbenchError, match=f"probe.h5 at '{field}': {said}"):
        transfer(system, sigma=sigma, coherence=coherence)


def test_bad_text_file_names_the_line(tmp_path):
    path = tmp_path / "tf.txt"
    path.write_text("# output: geo_v1\n# input: vc_v1\n1.0 1 0\n\n2.0 1 0\n2.0 1 0\n")
    with pytest.raises(iw.WorkbenchError, match=r"tf.txt:6 at 'frequency_hz': frequency point 3 \(2 Hz\)"):
        iw.load_measurement(path)


@pytest.mark.parametrize("spoil, why", [
    (lambda h: h * np.nan, "fewer than 10"),
    (lambda h: h * 0, "fewer than 10"),
    (lambda h: np.stack([h[:, 0], h[:, 1] * np.nan], axis=1),
     "channel geo_v2 <- vc_v1 has no usable point (no finite value)"),
    (lambda h: np.stack([h[:, 0], h[:, 1] * 0], axis=1), "channel geo_v2 <- vc_v1 has no usable point (all zero)"),
])
def test_data_without_information_is_never_consistent(system, platform, spoil, why):
    h = system.response(["vc_v1"], ["geo_v1", "geo_v2"], F, closed=False)
    data = transfer(system, spoil(h))
    result = iw.compare(system, data)
    assert not result.consistent and why in result.nothing_to_judge and "nothing to judge" in str(result)
    record = result.to_dict()
    assert record["consistent"] is False and why in record["nothing_to_judge"]
    json.dumps(record, allow_nan=False)                      # strict JSON: no NaN
    diagnosis = iw.diagnose(platform, data, executor=None)
    assert diagnosis.verdict.startswith("nothing to judge") and diagnosis.best is None
    json.dumps(diagnosis.to_dict(), allow_nan=False)
    with pytest.raises(iw.WorkbenchError, match="nothing to judge"):
        iw.fit(platform, data, executor=None)


@pytest.mark.parametrize("sigma, random", [(1e6, False), (1e300, False), (10.0, True), ([[1.5], [0.01]], False)])
def test_data_uncertain_beyond_100_percent_is_never_consistent(system, sigma, random):
    """A channel uncertain by more than 100 % at every point holds no information:
    uncertainty 1e6 had given chi2 1.8e-13, 1e300 gave 0, and random responses with
    1000 % uncertainty passed as consistent. Named, like a channel of zeros."""
    h = system.response(["vc_v1"], ["geo_v1", "geo_v2"], F, closed=False)
    if random:
        h = np.random.default_rng(0).normal(size=h.shape) * np.abs(h).max()
    result = iw.compare(system, transfer(system, h, sigma=np.broadcast_to(np.array(sigma, float), h.shape[1:])))
    assert not result.consistent and "holds no information" in result.nothing_to_judge
    assert "channel geo_v1 <- vc_v1" in result.nothing_to_judge


@pytest.mark.parametrize("outputs, said", [(["geo_v1", "geo_v1"], "channel 'geo_v1' appears more than once"),
                                            (["geo_v1", 5], "outputs holds a name that is not text: 5")])
def test_channel_names_are_text_and_each_once(outputs, said):
    with pytest.raises(iw.WorkbenchError, match=f"probe.h5 at 'outputs': {said}"):
        iw.TransferData(F, np.ones((len(F), 2, 1), complex), outputs, ["vc_v1"], np.full((len(F), 2, 1), 0.01),
                        source="probe.h5")


def test_non_finite_points_are_masked_and_counted(system):
    h = system.response(["vc_v1"], ["geo_v1", "geo_v2"], F, closed=False)
    h[:7, 0, 0] = np.nan
    result = iw.compare(system, transfer(system, h))
    assert result.points == 120 - 7 and result.channels[0].points == 53
    assert result.chi2_per_point < 1e-20 and result.consistent


def test_unknown_channel_names_the_channel_the_file_and_the_nearest_signals(system):
    data = iw.TransferData(F, np.ones((60, 1, 1), complex), ["geo_vl"], ["vc_v1"], np.full((60, 1, 1), 0.01),
                           source="probe.h5")
    with pytest.raises(iw.WorkbenchError, match=r"probe.h5 at 'geo_vl': no model output for the data channel named "
                                                r"'geo_vl' \(expected one of the nearest: .*geo_v1.*or a channel map"):
        iw.compare(system, data)
    renamed = channel_map(["geo_vl=nosuch"]).apply(data)
    with pytest.raises(iw.WorkbenchError, match="no model output for the data channel named 'nosuch'"):
        iw.compare(system, renamed)


def test_channel_map_file_renames_by_rule_and_calibrates(system, tmp_path):
    path = tmp_path / "map.toml"
    path.write_text('''
[channels."H1:ISI-TEST_GEO_V1_IN1_DQ"]
signal = "geo_v1"
gain = 2.0
poles_hz = [10.0]

[[rules]]
pattern = 'H1:ISI-TEST_(?P<kind>COIL|GEO)_(?P<dof>[VH]\\d)_(EXC|IN1_DQ)'
signal = "{kind}_{dof}"
rename = { kind = { COIL = "vc", GEO = "geo" }, dof = { V1 = "v1", V2 = "v2", H1 = "h1" } }
gain = 4.0
''')
    cmap = read_channel_map(path)
    assert cmap.lookup("H1:ISI-TEST_COIL_V1_EXC")[0] == "vc_v1"
    assert cmap.lookup("H1:ISI-TEST_GEO_V2_IN1_DQ")[0] == "geo_v2"
    assert cmap.lookup("something_else")[0] == "something_else"
    h = np.ones((60, 2, 1), complex)
    raw = iw.TransferData(F, h, ["H1:ISI-TEST_GEO_V1_IN1_DQ", "H1:ISI-TEST_GEO_V2_IN1_DQ"],
                          ["H1:ISI-TEST_COIL_V1_EXC"], np.full(h.shape, 0.01))
    mapped = cmap.apply(raw)
    assert mapped.outputs == ["geo_v1", "geo_v2"] and mapped.inputs == ["vc_v1"]
    # H_model = c_out / c_in H_data: geo_v1 by its filter 2 / (1 + j f / 10) over the coil's 4
    np.testing.assert_allclose(mapped.response[:, 0, 0], 2 / (1 + 1j * F / 10) / 4)
    np.testing.assert_allclose(mapped.response[:, 1, 0], 1.0)
    assert "free_gain" not in mapped.metadata
    bad = tmp_path / "bad.toml"
    for text, said in (('[channels.a]\ngain = 1\n', "bad.toml at 'channels.a': needs a model signal"),
                       ('[channels.a]\nsignal = "x"\ngain = 0\n', "at 'channels.a.gain': gain 0"),
                       ('[[rules]]\npattern = "(?P<a>x"\nsignal = "{a}"\n', "at 'rules\\[0\\].pattern': not a regular"),
                       ('[[rules]]\npattern = "(?P<a>x)"\nsignal = "{b}"\n', "at 'rules\\[0\\].signal'"),
                       ('[channel]\n', "unknown section"),
                       # a template asks for text only: no widths (a gigabyte of padding) or attributes
                       ('[[rules]]\npattern = "(?P<a>x)"\nsignal = "{a:>1000000000}"\n', "field {a:>1000000000}"),
                       ('[[rules]]\npattern = "(?P<a>x)"\nsignal = "{a.real}"\n', "not a named group"),
                       ('[[rules]]\npattern = "(?P<a>x)\\\\1"\nsignal = "{a}"\n', "RE2 syntax"),
                       ("channels = 'x'\n", "at 'channels': channels is not a table"),
                       ("rules = [1, 2]\n", "at 'rules\\[0\\]': a rule is not a table"),
                       ('[[rules]]\npattern = "(?P<a>x)"\nsignal = "{a}"\nrename = 5\n', "rules\\[0\\].rename"),
                       ('[[rules]]\npattern = 5\nsignal = "{a}"\n', "needs pattern as text"),
                       ('[channels.a]\nsignal = "x"\nresonant_poles = [5]\n', "at 'channels.a': bad calibration"),
                       ('[channels.a]\nsignal = "x"\npoles_hz = [nan]\n', "at 'channels.a': bad calibration"),
                       # Python counts true as 1: a map must not
                       ('[channels.a]\nsignal = "x"\ngain = true\n', "at 'channels.a.gain': gain = True holds true"),
                       ('[channels.a]\nsignal = "x"\nresonant_poles = [[5, false]]\n',
                        "at 'channels.a.resonant_poles': resonant_poles = \\[\\[5, False\\]\\] holds")):
        bad.write_text(text)
        with pytest.raises(iw.WorkbenchError, match=said):
            read_channel_map(bad)
    # a pattern that backtracks exponentially in Python's engine ('(a+)+b': 2.1 s at 24
    # characters, x8 per 2 more): RE2 answers at once, here on a 5,000-character name
    bad.write_text('[[rules]]\npattern = "(?P<a>(a+)+b)"\nsignal = "{a}"\n')
    assert read_channel_map(bad).lookup("a" * 5000)[0] == "a" * 5000
    twice = channel_map(["H1:ISI-TEST_GEO_V1_IN1_DQ=geo_v1", "H1:ISI-TEST_GEO_V2_IN1_DQ=geo_v1"])
    with pytest.raises(iw.WorkbenchError, match="several data outputs map to geo_v1"):
        twice.apply(raw)


def test_mat_names_stored_as_cell_arrays(tmp_path):
    path = tmp_path / "cells.mat"
    h = np.ones((3, 2, 1), complex)
    scipy.io.savemat(path, {"f": [1.0, 2.0, 3.0], "H": h, "outputs": np.array(["geo_v1", "geo_v2"], dtype=object),
                            "inputs": np.array(["vc_v1"], dtype=object)})
    data = iw.load_measurement(path)
    assert data.outputs == ["geo_v1", "geo_v2"] and data.inputs == ["vc_v1"]


@pytest.fixture(scope="module")
def measured_text_and_mat(platform, tmp_path_factory):
    """One channel measured on hardware whose geo_v1 reads 3 % high, written as DTT
    users export it: text with channel names of the data system's own, in counts (the
    coil is driven in counts at 0.5 N per count), and the same as a .mat file."""
    folder = tmp_path_factory.mktemp("exported")
    gain = float(platform.get("sensors.geo_v1.gain"))
    data = measure_model(platform, {"sensors.geo_v1.gain": 1.03 * gain}, inputs=["vc_v1"], outputs=["geo_v1"],
                         band_hz=(2.0, 40.0), resolution_hz=0.25, averages=20, seed=3)
    counts = data.response[:, 0, 0] * 0.5
    text = folder / "tf.txt"
    np.savetxt(text, np.column_stack([data.frequency_hz, counts.real, counts.imag, data.coherence[:, 0, 0]]),
               header=f"freq real imag coh\naverages: {data.averages}")
    mat = folder / "tf.mat"
    scipy.io.savemat(mat, {"f": data.frequency_hz, "H": counts.reshape(-1, 1, 1), "coherence": data.coherence,
                           "averages": data.averages, "outputs": np.array(["GEO_V1"], dtype=object),
                           "inputs": np.array(["COIL_V1"], dtype=object)})
    cmap = folder / "map.toml"
    cmap.write_text('[channels.out]\nsignal = "geo_v1"\n[channels.in]\nsignal = "vc_v1"\ngain = 0.5\n'
                    '[channels.GEO_V1]\nsignal = "geo_v1"\n[channels.COIL_V1]\nsignal = "vc_v1"\ngain = 0.5\n')
    return text, mat, cmap


@pytest.mark.slow       # 14 s: the readers are tested alone in the default run; this runs the whole diagnosis on each
def test_diagnose_and_fit_a_text_and_a_mat_file_through_a_map(measured_text_and_mat, tmp_path, capsys):
    text, mat, cmap = measured_text_and_mat
    assert main(["diagnose", "stanford_platform", str(text), "--map", str(cmap), "--serial", "--json"]) == 0
    verdict = json.loads(capsys.readouterr().out)
    assert verdict["chi2_before"] > 20 and verdict["candidates"][0]["chi2_after"] < 1.5
    for source in (text, mat):
        out = tmp_path / f"fitted_{source.suffix[1:]}.toml"
        code = main(["fit", "stanford_platform", str(source), "--map", str(cmap), "--effect",
                     "sensor gain error of geo_v1", "--out", str(out), "--json"])
        record = json.loads(capsys.readouterr().out)
        assert code == 0 and record["step"]["chi2_after"] < 1.5 < record["step"]["chi2_before"]
        assert record["effects"][0]["parameters"][0]["value"] == pytest.approx(0.03, abs=0.003)
        assert record["effects"][0]["significant"]
    # without the map the data's names are not the model's: a located error, exit 2
    assert main(["diagnose", "stanford_platform", str(text), "--serial"]) == 2
    assert "no model output for the data channel named 'out'" in capsys.readouterr().err


def test_identify_refuses_frequencies_it_cannot_use():
    from sysid.modal import identify_modes
    h = np.ones((5, 1, 1), complex)
    with pytest.raises(ValueError, match="positive, increasing frequencies"):
        identify_modes(np.array([-2.0, -1.0, 1.0, 2.0, 3.0]), h, order=2)


def test_ligo_suspension_names_map_to_bank_signals_by_one_rule(tmp_path):
    path = tmp_path / "sus.toml"
    path.write_text('''
[[rules]]
pattern = 'H1:SUS-ETMX_M0_TEST_(?P<dof>[LTVRPY])_EXC'
signal = "m0_drive_{dof}"

[[rules]]
pattern = 'H1:SUS-ETMX_M0_DAMP_(?P<dof>[LTVRPY])_IN1_DQ'
signal = "m0_osem_{dof}"
''')
    cmap = read_channel_map(path)
    inputs, outputs = (set(s.name for s in side) for side in iw.build(iw.load_model("quad2005_damped")).signals())
    for dof in "LTVRPY":
        assert cmap.lookup(f"H1:SUS-ETMX_M0_TEST_{dof}_EXC")[0] in inputs
        assert cmap.lookup(f"H1:SUS-ETMX_M0_DAMP_{dof}_IN1_DQ")[0] in outputs
