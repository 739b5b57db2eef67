"""The measured-data type, its files, the H1 estimate and the measurement simulator."""

import numpy as np
import pytest
import scipy.io
import scipy.signal

import idworkbench as iw
from idworkbench.data.files import load_measurement
from idworkbench.data.measurement import h1_estimate
from idworkbench.data.simulate import simulate_measurement
from idworkbench.fitting.compare import compare


@pytest.fixture(scope="module")
def platform():
    return iw.build(iw.load_model("stanford_platform"))


@pytest.fixture(scope="module")
def data(platform):
    return simulate_measurement(platform, list(platform.actuators), list(platform.sensors), band_hz=(2, 50),
                                resolution_hz=0.25, averages=20, readout_noise=0.01, seed=11)


def test_hdf5_round_trip_is_lossless_and_never_overwrites(data, tmp_path):
    path = data.save(tmp_path / "m.h5")
    again = load_measurement(path)
    for key in ("frequency_hz", "response", "uncertainty", "coherence"):
        np.testing.assert_array_equal(getattr(again, key), getattr(data, key))
    assert (again.outputs, again.inputs, again.averages, again.output_units, again.metadata) == \
           (data.outputs, data.inputs, data.averages, data.output_units, data.metadata)
    with pytest.raises(FileExistsError):
        data.save(path)


def test_measurement_as_python_control_frequency_response_data(data):
    frd = data.frd()
    assert list(frd.output_labels) == data.outputs and list(frd.input_labels) == data.inputs
    np.testing.assert_allclose(frd.omega, 2 * np.pi * data.frequency_hz)
    np.testing.assert_array_equal(frd.frdata[1, 0], data.response[:, 1, 0])


def test_simulated_data_has_the_statistics_it_claims(platform, data):
    """Against the model that made it, chi2 per point is near 1 and the normalized
    log-magnitude and phase errors of well-measured points have unit spread."""
    c = compare(platform, data)
    assert 0.9 < c.chi2_per_point < 1.3, c.chi2_per_point
    ratio = data.response / c.model_response
    good = data.uncertainty < 0.05
    assert np.std(np.log(np.abs(ratio[good])) / data.uncertainty[good]) == pytest.approx(1.0, abs=0.25)
    assert np.std(np.angle(ratio[good]) / data.uncertainty[good]) == pytest.approx(1.0, abs=0.25)


def test_h1_estimate_recovers_a_filter_from_time_series():
    rng = np.random.default_rng(0)
    fs, n = 256.0, 2 ** 16
    b, a = scipy.signal.butter(2, 20.0, fs=fs)
    x = rng.standard_normal(n)
    y = scipy.signal.lfilter(b, a, x) + 0.05 * rng.standard_normal(n)
    est = h1_estimate(x[None, :, None], y[None, :, None], fs, nperseg=1024, input_names=["x"],
                      output_names=["y"], excited=[0])
    _, h = scipy.signal.freqz(b, a, worN=est.frequency_hz, fs=fs)
    band = est.frequency_hz < 40
    z = np.abs(est.response[band, 0, 0] - h[band]) / (np.abs(est.response[band, 0, 0]) * est.uncertainty[band, 0, 0])
    assert np.sqrt(np.mean(z ** 2) / 2) == pytest.approx(1.0, abs=0.3)
    assert np.all(est.coherence[band] > 0.9)


def test_text_and_mat_imports(tmp_path):
    f = np.array([1.0, 2.0, 5.0])
    h = np.array([1 + 1j, 0.5 - 0.2j, 0.1 + 0.0j])
    text = tmp_path / "tf.txt"
    np.savetxt(text, np.column_stack([f, h.real, h.imag, [0.99, 0.98, 0.9]]), header="freq real imag coh\naverages: 10")
    d = load_measurement(text)
    np.testing.assert_allclose(d.response[:, 0, 0], h)
    assert d.averages == 10 and d.uncertainty[2, 0, 0] == pytest.approx(np.sqrt(0.1 / (20 * 0.9)))
    polar = tmp_path / "polar.txt"
    np.savetxt(polar, np.column_stack([f, np.abs(h), np.degrees(np.angle(h))]), header="freq mag phase")
    np.testing.assert_allclose(load_measurement(polar).response[:, 0, 0], h)
    mat = tmp_path / "tf.mat"
    scipy.io.savemat(mat, {"f": f, "H": h.reshape(3, 1, 1), "outputs": ["geo"], "inputs": ["coil"]})
    m = load_measurement(mat)
    assert m.outputs == ["geo"] and m.inputs == ["coil"]
    np.testing.assert_allclose(m.response[:, 0, 0], h)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2\n3 4\n")
    with pytest.raises(iw.WorkbenchError, match=r"bad.txt:1: 2 columns"):
        load_measurement(bad)
    with pytest.raises(iw.WorkbenchError, match="x.h5.*(not an idworkbench measurement|cannot read)"):
        (tmp_path / "x.h5").write_bytes(b"not hdf5")
        load_measurement(tmp_path / "x.h5")


def test_comparison_report_and_plots(platform, data, tmp_path):
    wrong = iw.build(iw.freeze_design(iw.load_model("stanford_platform")).with_values({"stages.platform.mass": 155.0}))
    c = compare(wrong, data)
    doc = c.to_dict()
    assert {"error", "chi2_per_point", "channels"} <= set(doc)
    assert {"input", "output", "error"} <= set(doc["channels"][0])
    assert c.chi2_per_point > 100 and len(doc["channels"]) == 36
    # the heavier platform has its suspension resonances shifted down
    shifted = [r for r in c.resonances if r.status in ("shifted", "matched") and r.model_hz]
    assert shifted and all(r.model_hz < r.data_hz for r in shifted if r.status == "shifted")
    paths = c.plots(tmp_path / "plots")
    assert len(paths) == 6 and all(p.stat().st_size > 10_000 for p in paths)


def dtt_result(index, excitation, responses, f, values, subtype, dtype):
    """A DTT 'Result' node as diaggui writes it (the structure dttxml parses):
    Params for the subtype, averages, sizes, frequency axis and channels, then the
    base64 stream of M x N values."""
    import base64
    params = [("Subtype", subtype), ("Averages", 12), ("M", len(responses)), ("N", len(f)),
              ("f0", f[0]), ("df", f[1] - f[0]), ("BW", 0.1), ("Window", 1), ("AverageType", 0),
              ("ChannelA", excitation)] + [(f"ChannelB[{k}]", r) for k, r in enumerate(responses)]
    body = "".join(f'<Param Name="{n}">{v}</Param>' for n, v in params)
    stream = base64.b64encode(np.asarray(values, dtype=dtype).tobytes()).decode()
    return (f'<LIGO_LW Name="Result[{index}]" Type="TransferFunction"><Time Name="t0">1234567890</Time>'
            f'{body}<Array><Stream>{stream}</Stream></Array></LIGO_LW>')


def test_dtt_xml_import(tmp_path):
    f = np.linspace(1.0, 10.0, 10)
    h = np.array([1 / (1 + 1j * f), 2 / (1 + 1j * f / 3)])            # two responses to one drive
    coh = np.array([np.full(10, 0.99), np.full(10, 0.9)])
    xml = ('<?xml version="1.0"?><LIGO_LW Name="Diag">'
           + dtt_result(0, "H1:SUS-ETMX_M0_EXC", ["H1:SUS-ETMX_M0_OSEM_F1", "H1:SUS-ETMX_M0_OSEM_F2"], f, h, 0, "c8")
           + dtt_result(1, "H1:SUS-ETMX_M0_EXC", ["H1:SUS-ETMX_M0_OSEM_F1", "H1:SUS-ETMX_M0_OSEM_F2"], f, coh, 2, "f4")
           + "</LIGO_LW>")
    path = tmp_path / "meas.xml"
    path.write_text(xml)
    d = load_measurement(path)
    assert d.inputs == ["H1:SUS-ETMX_M0_EXC"] and d.outputs == ["H1:SUS-ETMX_M0_OSEM_F1", "H1:SUS-ETMX_M0_OSEM_F2"]
    np.testing.assert_allclose(d.frequency_hz, f)
    np.testing.assert_allclose(d.response[:, :, 0], h.T, rtol=1e-6)        # stored as complex64
    assert d.averages == 12
    np.testing.assert_allclose(d.uncertainty[:, 1, 0], np.sqrt(0.1 / (24 * 0.9)), rtol=1e-5)
    (tmp_path / "empty.xml").write_text('<?xml version="1.0"?><LIGO_LW Name="Diag"></LIGO_LW>')
    with pytest.raises(iw.WorkbenchError, match="empty.xml.*no transfer-function measurement"):
        load_measurement(tmp_path / "empty.xml")


def test_mimo_h1_separates_inputs_driven_together():
    """Two inputs driven at once (as the DaISy shakers are): the MIMO H1 recovers each
    path; a per-input ratio would mix in the other input."""
    rng = np.random.default_rng(4)
    fs, n = 256.0, 2 ** 16
    x = rng.standard_normal((n, 2))
    x[:, 1] += 0.7 * x[:, 0]                                # correlated drives
    b1, a1 = scipy.signal.butter(2, 10.0, fs=fs)
    b2, a2 = scipy.signal.butter(1, 40.0, fs=fs)
    y = (scipy.signal.lfilter(b1, a1, x[:, 0]) + 2 * scipy.signal.lfilter(b2, a2, x[:, 1]))[:, None]
    y = y + 0.01 * rng.standard_normal(y.shape)
    est = h1_estimate(x[None], y[None], fs, nperseg=512, input_names=["a", "b"], output_names=["y"])
    f = est.frequency_hz
    _, h1 = scipy.signal.freqz(b1, a1, worN=f, fs=fs)
    _, h2 = scipy.signal.freqz(b2, a2, worN=f, fs=fs)
    band = (f > 1) & (f < 60)             # the first bins carry the Hann window's leakage from DC
    np.testing.assert_allclose(est.response[band, 0, 0], h1[band], atol=0.02)
    np.testing.assert_allclose(est.response[band, 0, 1], 2 * h2[band], atol=0.02)
    assert np.all(est.coherence[band] > 0.99)
