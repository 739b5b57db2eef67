"""Real DTT files (tests/data/dtt): every file reads, against DTT's own text
exports where there is one, and against the raw spectra where there is none."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.data.dtt import null_coherence, read_dtt, read_dtt_spectrum, references

SUS = "2019-01-25_H1SUSETMX_L1_iEXC2DARM_HFDynamicsTest_40-110Hz.xml"
SWEPT = "2020-01-03_H1_DARM_OLGTF_LF_SS_5to1100Hz_15min.xml"
SPECTRUM = "test_DTT_20_f_pts.xml"


@pytest.fixture(scope="module")
def dtt(test_data):
    return test_data / "dtt"


def test_swept_sine_agrees_with_dtts_text_export(dtt):
    """DTT exported B/A = DARM1_IN1 / DARM1_IN2 at 45 of the 46 points (it left out
    28.519 Hz); the file's own ratio agrees to the export's printed 8 digits."""
    data = read_dtt(dtt / SWEPT, inputs=["H1:LSC-DARM1_IN2"])
    text = np.loadtxt(dtt / "2020-01-03_H1_DARM_OLGTF_LF_SS_A_DARMIN2_B_DARMIN1_tf.txt")
    assert data.metadata["kind"] == "swept sine" and len(data.frequency_hz) == 46
    k = np.array([np.flatnonzero(np.isclose(data.frequency_hz, f, rtol=1e-6))[0] for f in text[:, 0]])
    assert len(set(k)) == len(text) == 45
    h = data.response[k, data.outputs.index("H1:LSC-DARM1_IN1"), 0]
    np.testing.assert_allclose(h.real, text[:, 1], rtol=2e-7)
    np.testing.assert_allclose(h.imag, text[:, 2], rtol=2e-7)
    # every swept-sine point was excited: all measured, with DTT's coherences
    assert data.usable.all() and data.averages == 5
    # by default the excitation is the input, and the references are listed, not read
    default = read_dtt(dtt / SWEPT)
    assert default.inputs == ["H1:LSC-DARM1_EXC"] and default.outputs == ["H1:LSC-DARM1_IN1", "H1:LSC-DARM1_IN2"]
    assert default.metadata["references"] == references(dtt / SWEPT) and len(default.metadata["references"]) == 5
    ratio = default.response[:, 0, 0] / default.response[:, 1, 0]
    np.testing.assert_allclose(ratio, data.response[:, data.outputs.index("H1:LSC-DARM1_IN1"), 0], rtol=1e-5)


def test_broadband_transfer_function_is_the_cross_spectrum_over_the_drive_power(dtt):
    """From the raw results, independently of dttxml's access layer: DTT stores the
    drive's spectrum as an ASD and the cross spectrum conjugated, so
    H = conj(CSD[A][B]) / ASD_A^2; only the excited band (about 50-130 Hz) is measured."""
    import dttxml
    data = read_dtt(dtt / SUS)
    assert data.metadata["kind"] == "broadband" and data.inputs == ["H1:SUS-ETMX_L1_TEST_L_EXC"]
    assert data.outputs == ["H1:CAL-DELTAL_EXTERNAL_DQ", "H1:CAL-PCALX_TX_PD_OUT_DQ", "H1:LSC-DARM_IN1_DQ",
                            "H1:SUS-ETMX_L1_TEST_L_OUT"]
    assert not any("(REF" in name for name in data.outputs + data.inputs)
    assert len(data.metadata["references"]) == 12
    raw = dttxml.dtt_read(str(dtt / SUS)).results
    a, b = "H1:SUS-ETMX_L1_TEST_L_EXC", "H1:CAL-DELTAL_EXTERNAL_DQ"
    csd = raw["CSD"][a].CSD[raw["CSD"][a].channelB_inv[b]][1:]
    drive = raw["PSD"][a].PSD[0][1:]
    coh = raw["COH"][a].coherence[raw["COH"][a].channelB_inv[b]][1:]
    o = data.outputs.index(b)
    np.testing.assert_allclose(data.frequency_hz, raw["CSD"][a].FHz[1:])
    np.testing.assert_allclose(data.response[:, o, 0], np.conj(csd) / drive.astype(float) ** 2, rtol=1e-6)
    np.testing.assert_allclose(data.coherence[:, o, 0], np.minimum(coh, 1.0), rtol=1e-7)
    usable = data.usable[:, o, 0]
    f = data.frequency_hz
    assert usable.sum() > 1000
    assert 45 < f[usable].min() and f[usable].max() < 135
    assert usable[(f > 60) & (f < 110)].mean() > 0.95
    # measured points are those above the coherence unrelated signals reach
    assert np.all(data.coherence[usable, o, 0] > null_coherence(25))
    assert null_coherence(25) == pytest.approx(1 - 0.01 ** (1 / 24))


def test_floor_seismometer_spectrum_agrees_with_dtts_text_export(dtt):
    spectrum = read_dtt_spectrum(dtt / SPECTRUM)
    text = np.loadtxt(dtt / "test_DTT_20_f_pts.txt")
    assert spectrum.channel == "H1:PEM-EX_SEIS_VEA_FLOOR_Z_DQ"
    np.testing.assert_allclose(spectrum.frequency_hz, text[1:, 0])          # 1 Hz lines, DC left out
    np.testing.assert_allclose(spectrum.asd, text[1:, 1], rtol=1e-7)
    with pytest.raises(iw.WorkbenchError, match="no spectrum of NOPE.*PEM-EX_SEIS"):
        read_dtt_spectrum(dtt / SPECTRUM, "NOPE")
    with pytest.raises(iw.WorkbenchError, match="holds no transfer-function measurement.*PSD"):
        read_dtt(dtt / SPECTRUM)


def test_every_shared_dtt_file_reads(dtt):
    for path in sorted(dtt.glob("*.xml")):
        try:
            data = iw.load_measurement(path)
            assert data.usable.any(), path.name
        except iw.WorkbenchError:
            assert read_dtt_spectrum(path).asd.size > 0, path.name


SUS_MAP = '''
[channels."H1:SUS-ETMX_L1_TEST_L_EXC"]
signal = "uim_x_force"
gain = "free"                  # N per count: not known here

[channels."H1:CAL-DELTAL_EXTERNAL_DQ"]
signal = "tst_x"
gain = 1.0                     # DELTAL is calibrated in metres
'''


def test_real_suspension_file_against_the_built_in_quad(dtt, tmp_path):
    """The README's worked example: the end test mass's UIM length drive read out in
    calibrated DARM, against quad2005_damped's UIM force to test-mass length, compared
    in shape (one free real gain). What agrees and what does not, as measured."""
    from idworkbench.data.channelmap import read_channel_map
    (tmp_path / "sus.toml").write_text(SUS_MAP)
    data = read_dtt(dtt / SUS).select(outputs=["H1:CAL-DELTAL_EXTERNAL_DQ"])
    mapped = read_channel_map(tmp_path / "sus.toml").apply(data)
    assert mapped.inputs == ["uim_x_force"] and mapped.outputs == ["tst_x"]
    assert mapped.metadata["free_gain"] == [["tst_x", "uim_x_force"]]
    result = iw.compare(iw.build(iw.load_model("quad2005_damped")), mapped)
    channel = result.channels[0]
    assert result.points == channel.points > 1000 and result.nothing_to_judge is None
    assert np.median(mapped.coherence[mapped.usable]) > 0.98
    use = mapped.usable[:, 0, 0]
    f, h, model = mapped.frequency_hz[use], mapped.response[use, 0, 0], result.model_response[use, 0, 0]
    slope = lambda x: np.polyfit(np.log(f), np.log(np.abs(x)), 1)[0]
    # the model is three pendulum stages above their modes: f^-6; the data falls as f^-3.7
    assert slope(model) == pytest.approx(-6.0, abs=0.02)
    assert -4.0 < slope(h) < -3.4
    # at the bottom of the band the shape agrees after the one gain, within 10 % and 25 deg
    low = f < 60
    ratio = h[low] / model[low]
    assert abs(np.median(np.abs(ratio)) - 1) < 0.1 and abs(np.degrees(np.median(np.angle(ratio)))) < 25
    # the phase then falls away linearly, like a delay of about 4.4 ms
    drift = np.polyfit(f, np.degrees(np.unwrap(np.angle(h / model))), 1)[0]
    assert -1.8 < drift < -1.4
    assert not result.consistent and result.chi2_per_point > 1000
    # resonances only where the data was measured: the pendulum's own are below the band
    assert all(r.model_hz is None or r.model_hz > 45 for r in result.resonances)
    assert any(r.status == "missing in model" and 120 < r.data_hz < 125 for r in result.resonances)


def test_the_readmes_command_runs_on_the_real_suspension_file(dtt, tmp_path, capsys):
    """`idwb compare quad2005_damped SUS.xml --map sus.toml` as the README writes it: the
    file's three other outputs are neither mapped nor model signals, so they are left
    out with a note (it had stopped at the first of them); --outputs chooses by model
    name; a map entry for a channel the file lacks is said."""
    from idworkbench.app.cli import main
    (tmp_path / "sus.toml").write_text(SUS_MAP + '\n[channels."H1:NOT-IN_THE_FILE"]\nsignal = "tst_y"\n')
    args = ["compare", "quad2005_damped", str(dtt / SUS), "--map", str(tmp_path / "sus.toml"), "--json"]
    assert main(args) == 0
    out, err = capsys.readouterr()
    others = sorted(set(read_dtt(dtt / SUS).outputs) - {"H1:CAL-DELTAL_EXTERNAL_DQ"})
    assert len(others) == 3 and f"data outputs {', '.join(others)} are neither mapped nor model signals" in err
    assert "map entries for H1:NOT-IN_THE_FILE name no channel of the data" in err
    import json
    result = json.loads(out)
    assert [(c["output"], c["input"]) for c in result["channels"]] == [("tst_x", "uim_x_force")]
    assert main(args + ["--outputs", "tst_y"]) == 2
    assert "no output in the data named 'tst_y'" in capsys.readouterr().err


def _results(text: str) -> list[tuple[int, int]]:
    """Start and end of each result block of a DTT file's text."""
    import re
    return [(m.start(), m.end()) for m in re.finditer(r'  <LIGO_LW Name="Result\[\d+\]".*?\n  </LIGO_LW>\n', text, re.S)]


def _coherence_times(block: str, factor: float, points: int = 46) -> str:
    """A swept-sine coherence result with its values (after its ``points`` frequencies)
    multiplied by ``factor``."""
    import base64
    head, rest = block.split('base64">', 1)
    stream, tail = rest.split("</Stream>", 1)
    values = np.frombuffer(base64.b64decode("".join(stream.split())), "<f4").copy()
    values[points:] *= factor
    return head + 'base64">\n' + base64.b64encode(values.astype("<f4").tobytes()).decode() + "\n      </Stream>" + tail


def test_damaged_dtt_files_are_located_and_impossible_coherences_unused(dtt, tmp_path):
    """A result with a wrong point count, a file without its coherences (dttxml: an
    IndexError and a KeyError), bad base64: each a located error naming what could not
    be read. A coherence above 1 (a real DARM loop file reached 2.0) is no coherence:
    those lines get no uncertainty (unusable, counted), where clipped to 1 they had
    been given the smallest of all."""
    text = (dtt / SWEPT).read_text()
    blocks = [text[a:b] for a, b in _results(text)]
    transfer = next(b for b in blocks if '"Subtype" Type="int">3<' in b)
    coherences = [b for b in blocks if '"Subtype" Type="int">5<' in b]
    assert len(coherences) == 3
    damaged = {"count": text.replace(transfer, transfer.replace('"N" Type="int">46<', '"N" Type="int">460<')),
               "coherence": functools.reduce(lambda t, b: t.replace(b, ""), coherences, text),
               "base64": text.replace(transfer, transfer.replace('base64">\n', 'base64">\nA', 1))}
    said = {"count": "cannot read the coherence of .* operands could not be broadcast",
            "coherence": "cannot read the coherence of H1:LSC-DARM1_IN1 / H1:LSC-DARM1_EXC \\(KeyError",
            "base64": "cannot read it as a DTT XML file: buffer size must be a multiple"}
    for name, damaged_text in damaged.items():
        path = tmp_path / f"{name}.xml"
        path.write_text(damaged_text)
        with pytest.raises(iw.WorkbenchError, match=f"{name}.xml: {said[name]}"):
            read_dtt(path)
    assert read_dtt(dtt / SWEPT).metadata["coherence_above_1_points"] == 0
    path = tmp_path / "above_one.xml"
    # 2 % up: the lines above 0.98 go past 1, the others stay coherences
    path.write_text(functools.reduce(lambda t, b: t.replace(b, _coherence_times(b, 1.02)), coherences, text))
    data, clean = read_dtt(path), read_dtt(dtt / SWEPT)
    above = np.asarray(clean.coherence) * 1.02 > 1 + 1e-5
    assert data.metadata["coherence_above_1_points"] == above.sum() and 0 < above.sum() < above.size
    assert not data.usable[above].any() and data.usable[~above].all()


def etmx_through_chains(dtt):
    """The worked example's model (the quad with the file's chains) and the file's
    DELTAL transfer function mapped to the chains' signals."""
    from idworkbench.data.channelmap import read_channel_map
    model = iw.load_model(dtt / "etmx_uim.toml")
    system = iw.build(model)
    data = read_dtt(dtt / SUS).select(outputs=["H1:CAL-DELTAL_EXTERNAL_DQ"])
    return model, read_channel_map(dtt / "etmx_uim_map.toml").apply(data, system.input_names() + system.output_names())


def test_the_real_file_through_the_models_chains_compares_as_with_a_free_gain(dtt, tmp_path):
    """The chains' nominal gain is the free gain a comparison fits: through them the
    model misfits the file as the free-gain comparison does (chi2 per point 5.9e3),
    and without a free gain, so that a diagnosis may run."""
    model, data = etmx_through_chains(dtt)
    assert data.inputs == ["l1_exc"] and data.outputs == ["deltal"] and "free_gain" not in data.metadata
    through = iw.compare(iw.build(model), data)
    (tmp_path / "sus.toml").write_text(SUS_MAP)
    from idworkbench.data.channelmap import read_channel_map
    free = iw.compare(iw.build(iw.load_model("quad2005_damped")),
                      read_channel_map(tmp_path / "sus.toml").apply(read_dtt(dtt / SUS).select(
                          outputs=["H1:CAL-DELTAL_EXTERNAL_DQ"])))
    assert through.chi2_per_point == pytest.approx(free.chi2_per_point, rel=0.02)
    assert 5000 < through.chi2_per_point < 7000


@pytest.mark.slow       # 20-25 minutes on two cores
def test_the_loop_explains_the_real_file_through_chain_effects(dtt, pool):
    """The worked example (issue 47): from the quad with the file's chains, the loop
    finds the crosstalk of the UIM drive into the PUM's (the data fall as f^-3.7, the
    UIM's own path as f^-6), a stage of the drive's electronics and the narrow
    resonance near 92.7 Hz, and takes chi2 per point at least 100 x below the 5.9e3
    it starts at, through no value beyond its prior."""
    model, data = etmx_through_chains(dtt)
    result = iw.run_loop(model, data, executor=pool, time_limit_s=2400)
    print(result)
    named = [e for step in result.steps for e in step.effects]
    assert any(e.startswith("inductive crosstalk of chain l1_exc into pum_x_force") for e in named)
    assert any(e.startswith("unmodelled resonance in chain") for e in named)
    assert result.chi2_after < result.chi2_before / 100
    assert not any(step.implausible for step in result.steps)
    peaks = [(float(result.model.get(f"resonances.{r}.frequency_hz")), float(result.model.get(f"resonances.{r}.q")))
             for r in result.model.resonances]
    assert any(abs(f - 92.7) < 1.0 and q > 50 for f, q in peaks), peaks
    assert any(u.startswith("channel deltal <- l1_exc") for u in result.unexplained)      # what is left, located
    assert any(u.startswith("band ") for u in result.unexplained)
