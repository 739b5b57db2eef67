"""Frequency-domain subspace identification (issue 5's core)."""

import numpy as np
import pytest
import scipy.linalg

from idworkbench.system.freqresp import frequency_response
from sysid.refine import refine
from sysid.subspace import identify, modal_parameters, stabilization


def structure(n_modes, n_in, n_out, seed, fmin=1.0, fmax=100.0):
    rng = np.random.default_rng(seed)
    wn = 2 * np.pi * np.exp(np.sort(rng.uniform(np.log(fmin), np.log(fmax), n_modes)))
    zeta = rng.uniform(0.005, 0.05, n_modes)
    a = scipy.linalg.block_diag(*[np.array([[0, 1], [-w ** 2, -2 * z * w]]) for w, z in zip(wn, zeta)])
    b = rng.normal(size=(2 * n_modes, n_in))
    c = rng.normal(size=(n_out, 2 * n_modes)) * np.repeat(wn, 2)    # comparable mode contributions
    return a, b, c, rng.normal(size=(n_out, n_in)) * 0.1


def match(poles, reference):
    """Largest relative distance from each reference pole to its nearest identified one."""
    return max(np.min(np.abs(poles - r)) / abs(r) for r in reference)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_data_is_recovered_exactly(seed):
    a, b, c, d = structure(4, 2, 3, seed)
    f = np.geomspace(0.3, 300.0, 150)              # non-uniform frequencies
    h = frequency_response(a, b, c, d, f)
    model = identify(f, h, order=8)
    assert match(model.poles(), np.linalg.eigvals(a)) < 1e-8
    err = np.linalg.norm(model.response(f) - h, axis=(1, 2)) / np.linalg.norm(h, axis=(1, 2))
    assert err.max() < 1e-8
    # the singular values drop after the true order
    assert model.singular_values[8] < 1e-8 * model.singular_values[0]
    modes = modal_parameters(model)
    wn = np.sort(np.abs(np.linalg.eigvals(a)))[::2] / (2 * np.pi)
    np.testing.assert_allclose(sorted(m.frequency_hz for m in modes), wn, rtol=1e-8)


def test_noisy_data_with_weights_gives_poles_near_the_truth():
    a, b, c, d = structure(3, 1, 2, 5)
    f = np.geomspace(0.5, 200.0, 300)
    h = frequency_response(a, b, c, d, f)
    rng = np.random.default_rng(1)
    sigma = np.full(h.shape, 0.01)
    noisy = h * (1 + sigma * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape)) / np.sqrt(2))
    model = identify(f, noisy, order=6, uncertainty=sigma, stable=True)
    assert np.all(model.poles().real < 0)
    assert match(model.poles(), np.linalg.eigvals(a)) < 1e-2


def test_stabilization_tells_physical_from_spurious_poles():
    a, b, c, d = structure(4, 2, 3, 3)
    f = np.geomspace(0.3, 300.0, 200)
    h = frequency_response(a, b, c, d, f)
    rng = np.random.default_rng(0)
    noisy = h * (1 + 0.003 * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape)))
    st = stabilization(f, noisy, range(8, 25, 2), uncertainty=np.full(h.shape, 0.003))
    true = np.sort(np.abs(np.linalg.eigvals(a)))[::2] / (2 * np.pi)
    found = np.sort([p.frequency_hz for p in st.physical()])
    assert len(found) == 4
    np.testing.assert_allclose(found, true, rtol=1e-3)
    assert sum(not p.physical for p in st.clusters) > 0          # the extra orders' poles are flagged


def test_daisy_steel_subframe_modes_stay_put(test_data):
    """Real data (2 shakers, 28 accelerometers, 1024 Hz): the lightly damped modes
    between 200 and 500 Hz are found consistently across orders 10-60 and told apart
    from the spurious poles, and the same modes come out of the even and of the odd
    frequency lines separately (independent halves of the data)."""
    import scipy.io

    from idworkbench.data.measurement import h1_estimate
    x = scipy.io.loadmat(test_data / "daisy" / "flexible_structure_dat.mat")["flexible_structure_dat"]
    data = h1_estimate(x[None, :, :2], x[None, :, 2:], 1024.0, nperseg=1024, input_names=["u1", "u2"],
                       output_names=[f"a{i}" for i in range(28)]).select(band_hz=(10, 500))
    halves = []
    for part in (slice(0, None, 2), slice(1, None, 2)):
        st = stabilization(data.frequency_hz[part], data.response[part], range(10, 61, 5),
                           uncertainty=data.uncertainty[part])
        band = [p for p in st.physical() if 200 <= p.frequency_hz <= 500]
        assert len(band) >= 8 and all(0 < p.damping_ratio < 0.05 for p in band)
        assert sum(not p.physical for p in st.clusters) > 3 * len(st.physical())
        halves.append(np.array([p.frequency_hz for p in band]))
    matched = [f for f in halves[0] if np.min(np.abs(halves[1] - f)) / f < 0.005]
    print("physical modes 200-500 Hz:", np.round(halves[0], 1), "\nmatched in the other half:", len(matched))
    assert len(matched) >= 8
    # the noise covariance of the projection against one weight per frequency: both
    # figures better (measured: FRF error 0.625 -> 0.604, chi2 per point 237 -> 203)
    figures = {}
    for weighting in ("scalar", "covariance"):
        model = identify(data.frequency_hz, data.response, 40, uncertainty=data.uncertainty, weighting=weighting)
        r = model.response(data.frequency_hz)
        figures[weighting] = (np.linalg.norm(r - data.response) / np.linalg.norm(data.response),
                              np.mean(np.abs((r - data.response) / (np.abs(data.response) * data.uncertainty)) ** 2) / 2)
    print(f"order 40: relative FRF error and chi2 per point {figures}")
    assert figures["covariance"][0] < figures["scalar"][0] < 0.8
    assert figures["covariance"][1] < figures["scalar"][1]


@pytest.mark.slow
def test_daisy_subframe_refined_without_poles_outside_its_band(test_data):
    """The refinement on the real subframe lowers the FRF error of the order-40 model
    (0.604 -> 0.487) and calls no pole outside the 10-500 Hz data physical."""
    import scipy.io

    from idworkbench.data.measurement import h1_estimate
    from sysid.modal import identify_modes
    x = scipy.io.loadmat(test_data / "daisy" / "flexible_structure_dat.mat")["flexible_structure_dat"]
    data = h1_estimate(x[None, :, :2], x[None, :, 2:], 1024.0, nperseg=1024, input_names=["u1", "u2"],
                       output_names=[f"a{i}" for i in range(28)]).select(band_hz=(10, 500))
    plain = identify_modes(data.frequency_hz, data.response, data.uncertainty, order=40)
    refined = identify_modes(data.frequency_hz, data.response, data.uncertainty, order=40, refine=True)
    assert refined.refined and refined.frf_relative_error < 0.85 * plain.frf_relative_error
    physical = [m.frequency_hz for m, ok in zip(refined.modes, refined.physical) if ok]
    assert len(physical) >= 10 and all(10 <= f <= 500 for f in physical)
    assert any(m.frequency_hz > 500 for m in refined.modes)          # there are poles outside, not physical


def test_identified_modes_pair_with_the_physical_model():
    """The Stanford platform 'measured' with noise by the simulator (loops closed, so
    the modes are well damped and resolved): the identified modes pair with the
    model's six suspension modes by frequency and by MAC at the geophones."""
    import idworkbench as iw
    from idworkbench.data.simulate import simulate_measurement
    from idworkbench.fitting.pairing import pair_modes
    system = iw.build(iw.load_model("stanford_platform"))
    data = simulate_measurement(system, list(system.actuators), list(system.sensors), band_hz=(2, 50),
                                resolution_hz=0.25, averages=10, readout_noise=0.01, closed=True, seed=3)
    model = identify(data.frequency_hz, data.response, 24, uncertainty=data.uncertainty)
    pairs = pair_modes(system, modal_parameters(model), data.outputs, band_hz=(2, 20), closed=True)
    print("\n".join(map(str, pairs)))
    assert len(pairs) == 6
    assert all(p.identified_hz is not None and abs(p.frequency_error) < 0.01 and p.mac > 0.95 for p in pairs)


def test_physical_parameters_are_updated_from_identified_modes():
    """A stiffer set of springs, hidden: identified modes update k_axial back to the
    truth. Freed as well, the mass is barely told apart from the stiffnesses by
    frequencies (they enter nearly as k / m; only the preload's geometric stiffness
    and the coils' damping break the tie): the sensitivity check reports it, as a
    large condition number and uncertainties of tens of percent."""
    import idworkbench as iw
    from idworkbench.data.simulate import simulate_measurement
    from idworkbench.fitting.update import update_parameters
    nominal = iw.load_model("stanford_platform")
    truth = nominal.with_values({"parameters.k_axial": 3.06e5}, recut=True)            # +2 %
    system = iw.build(truth)
    data = simulate_measurement(system, list(system.actuators), list(system.sensors), band_hz=(2, 50),
                                resolution_hz=0.25, averages=10, readout_noise=0.01, seed=8)
    modes = modal_parameters(identify(data.frequency_hz, data.response, 24, uncertainty=data.uncertainty))
    # open loop: frequencies of the (lightly damped) suspension modes
    updated, report = update_parameters(nominal, modes, data.outputs,
                                        ["parameters.k_axial", "parameters.k_shear"], band_hz=(2, 20))
    print(report)
    assert report.identifiable == [True, True] and report.rank == 2
    assert updated.get("parameters.k_axial") == pytest.approx(3.06e5, rel=2e-3)
    assert updated.get("parameters.k_shear") == pytest.approx(1.0e5, rel=2e-3)
    assert report.frequency_error_after < 0.2 * report.frequency_error_before
    _, degenerate = update_parameters(nominal, modes, data.outputs,
                                      ["parameters.k_axial", "parameters.k_shear", "parameters.m_platform"],
                                      band_hz=(2, 20))
    print(degenerate)
    assert degenerate.condition > 100
    assert degenerate.sigma[2] / 150.0 > 0.1 and degenerate.sigma[0] / 3.06e5 > 0.1
    assert report.sigma[0] / 3.06e5 < 0.01


@pytest.mark.xfail(strict=True, reason="the steadiness rule (median deviation 3e-4 over the upper half of the orders) "
                   "keeps one of the CD arm's poles (1.5e-4); the others deviate 8.6e-4 to 1.5e-3, as much as the "
                   "simulated platform's noise poles (7.7e-4 to 2.8e-3)")
def test_daisy_cd_player_arm(test_data):
    """The CD player arm (2 inputs, 2 outputs, normalized frequency: DaISy gives no
    sample rate). Recurring poles are found across orders. Fitted without weights
    the model reproduces the FRF to 0.47 at order 16; weighted by the uncertainties
    it fits every point to its noise (chi2 per point 1.5e6 -> 585), where the
    projection's noise covariance (McKelvey) keeps the FRF error at 0.97 and one
    weight per frequency let it grow to 2.66."""
    import scipy.io

    from idworkbench.data.measurement import h1_estimate
    x = scipy.io.loadmat(test_data / "daisy" / "CD_player_arm_dat.mat")["CD_player_arm_dat"]
    d = h1_estimate(x[None, :, :2], x[None, :, 2:], 1.0, nperseg=256, input_names=["u1", "u2"],
                    output_names=["y1", "y2"])
    st = stabilization(d.frequency_hz, d.response, range(4, 31, 2), uncertainty=d.uncertainty)
    assert len(st.physical()) >= 2
    model = identify(d.frequency_hz, d.response, 16)
    error = np.linalg.norm(model.response(d.frequency_hz) - d.response) / np.linalg.norm(d.response)
    print(f"CD player arm, order 16, unweighted: relative FRF error {error:.3f}")
    assert error < 0.6
    relative = {}
    for weighting in ("scalar", "covariance"):
        m = identify(d.frequency_hz, d.response, 16, uncertainty=d.uncertainty, weighting=weighting)
        relative[weighting] = np.linalg.norm(m.response(d.frequency_hz) - d.response) / np.linalg.norm(d.response)
    print(f"weighted, relative FRF error: {relative}")
    assert relative["covariance"] < 0.5 * relative["scalar"] and relative["covariance"] < 1.2


def test_agrees_with_an_independent_time_domain_subspace_method():
    """Against N4SID in the time domain (the nfoursid package) on the same records:
    a 3-mode, 2-input, 2-output structure driven by white noise, sampled at 256 Hz
    through a zero-order hold, 0.1 % output noise. Ours works from the H1 estimate of
    those records; both must find the three modes, and agree with each other.
    N4SID gets the first 4096 samples: its memory grows as the square of the record
    (0.46 GB peak here; the whole 32768 took 17 GB), and it needs no more to find them."""
    nfoursid = pytest.importorskip("nfoursid.nfoursid")
    pd = pytest.importorskip("pandas")
    import scipy.signal

    from idworkbench.data.measurement import h1_estimate
    a, b, c, d = structure(3, 2, 2, 4, fmin=3.0, fmax=40.0)
    d = np.zeros_like(d)
    fs = 256.0
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, d), 1 / fs, method="zoh")
    rng = np.random.default_rng(0)
    u = rng.standard_normal((2 ** 15, 2))
    _, y, _ = scipy.signal.dlsim((ad, bd, cd, dd, 1 / fs), u)
    y = y + 1e-3 * np.std(y, axis=0) * rng.standard_normal(y.shape)

    frame = pd.DataFrame(np.hstack([u, y])[:4096], columns=["u1", "u2", "y1", "y2"])
    n4 = nfoursid.NFourSID(frame, output_columns=["y1", "y2"], input_columns=["u1", "u2"], num_block_rows=10)
    n4.subspace_identification()
    discrete, _ = n4.system_identification(rank=6)
    theirs = np.log(np.linalg.eigvals(discrete.a).astype(complex)) * fs      # continuous poles

    # segments long enough to resolve the sharpest mode (0.1 Hz wide): leakage of a
    # coarser Welch estimate would broaden it, a bias of the estimate, not of the method
    data = h1_estimate(u[None], y[None], fs, nperseg=8192, input_names=["u1", "u2"], output_names=["y1", "y2"])
    band = (data.frequency_hz > 1) & (data.frequency_hz < 80)
    ours = identify(data.frequency_hz[band], data.response[band], 6, uncertainty=data.uncertainty[band],
                    sample_rate=fs).poles()
    truth = np.linalg.eigvals(a)
    upper = lambda p: np.sort_complex(p[p.imag > 0])
    print("truth  ", np.round(upper(truth) / (2 * np.pi), 4), "\nn4sid  ", np.round(upper(theirs) / (2 * np.pi), 4),
          "\nours   ", np.round(upper(ours) / (2 * np.pi), 4))
    # both model the sampled system exactly (ours on z = exp(j w T): 0.2 % here, where
    # the bilinear map gave 0.5 %); what remains is the H1 estimate's (its window
    # smears the 0.1 Hz wide mode at 11.3 Hz), which N4SID on the raw records avoids
    assert match(theirs, truth) < 1e-3
    assert match(ours, truth) < 3e-3 and match(ours, theirs) < 3e-3


def sampled_structure():
    """A 3-mode, 2 x 2 structure sampled at 256 Hz through a zero-order hold: its
    continuous A, the sample rate, and its exact FRF on z = exp(j w T) at 400 lines."""
    import scipy.signal
    a, b, c, d = structure(3, 2, 2, 4, fmin=3.0, fmax=40.0)
    fs = 256.0
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, 0 * d), 1 / fs, method="zoh")
    f = np.linspace(0.5, 120.0, 400)
    z = np.exp(2j * np.pi * f / fs)
    return a, fs, f, z, np.stack([cd @ np.linalg.solve(x * np.eye(6) - ad, bd) + dd for x in z])


def test_sampled_data_are_identified_exactly():
    """A zero-order-hold sampled system's FRF, identified on z = exp(j w T): poles and
    response to 1e-8, and the continuous model is the one whose sampling gives them
    (the bilinear map, which assumes a continuous H(j w), is off by 3.3e-4 here)."""
    import scipy.signal
    a, fs, f, z, h = sampled_structure()
    model = identify(f, h, 6, sample_rate=fs)
    assert match(model.poles(), np.linalg.eigvals(a)) < 1e-8
    assert np.abs(model.response(f) - h).max() < 1e-8 * np.abs(h).max()
    ad2, bd2, cd2, dd2, _ = scipy.signal.cont2discrete((model.A, model.B, model.C, model.D), 1 / fs, method="zoh")
    h2 = np.stack([cd2 @ np.linalg.solve(x * np.eye(6) - ad2, bd2) + dd2 for x in z])
    assert np.abs(h2 - h).max() < 1e-8 * np.abs(h).max()
    assert match(identify(f, h, 6).poles(), np.linalg.eigvals(a)) > 1e-4
    with pytest.raises(ValueError, match="Nyquist"):
        identify(np.r_[f[:20], 200.0], h[:21], 2, sample_rate=fs)


def test_refinement_reaches_the_noise_and_its_uncertainties_hold():
    """20 seeded noisy trials (1 % noise): nonlinear least squares brings the weighted
    chi2 per point to the noise level and the poles closer to the truth; the true
    frequencies lie within the reported standard uncertainty about 68 % of the time
    and within two about 95 % (in most trials: the issue's criterion)."""
    from sysid.refine import refine
    inside1 = inside2 = total = closer = at_noise = 0
    for seed in range(20):
        a, b, c, d = structure(3, 1, 2, seed)
        f = np.geomspace(0.5, 200.0, 300)
        h = frequency_response(a, b, c, d, f)
        rng = np.random.default_rng(100 + seed)
        sigma = np.full(h.shape, 0.01)
        noisy = h * (1 + sigma * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape)) / np.sqrt(2))
        first = identify(f, noisy, 6, uncertainty=sigma)
        r = refine(first, f, noisy, sigma)
        assert r.chi2_after <= r.chi2_before
        at_noise += r.chi2_after < 1.2
        closer += match(r.model.poles(), np.linalg.eigvals(a)) <= match(first.poles(), np.linalg.eigvals(a))
        true = np.sort(np.abs(np.linalg.eigvals(a)))[::2] / (2 * np.pi)
        for m in r.modes:
            err = np.min(np.abs(true - m.frequency_hz))
            total += 1
            inside1 += err <= m.frequency_sigma_hz
            inside2 += err <= 2 * m.frequency_sigma_hz
    print(f"within 1 sigma {inside1}/{total}, within 2 sigma {inside2}/{total}, closer {closer}/20, "
          f"at the noise level {at_noise}/20")
    # a trial whose subspace start missed a mode stays in that local minimum
    assert closer >= 17 and at_noise >= 18
    assert 0.55 <= inside1 / total <= 0.85 and inside2 / total >= 0.85


def test_cli_identify_refine_reports_uncertainties(tmp_path, capsys):
    import json

    import idworkbench as iw
    from idworkbench.app.cli import main
    from idworkbench.data.simulate import simulate_measurement
    system = iw.build(iw.load_model("stanford_platform"))
    data = simulate_measurement(system, list(system.actuators), list(system.sensors), band_hz=(2, 50),
                                resolution_hz=0.25, averages=10, readout_noise=0.01, seed=1)
    path = data.save(tmp_path / "m.h5")
    assert main(["identify", str(path), "--refine", "--json", "--out", str(tmp_path / "model.npz")]) == 0
    out = json.loads(capsys.readouterr().out)
    physical = [m for m in out["modes"] if m["physical"]]
    # the platform's suspension modes, open loop (its two near-degenerate pairs, 3 and
    # 16 mHz apart, may each merge into one); the spare states are not called physical
    truth = system.modes(closed=False).frequency_hz
    assert len(physical) >= 4 and out["order_reason"].startswith("order chosen")
    assert all(np.min(np.abs(truth / m["frequency_hz"] - 1)) < 1e-3 for m in physical)
    # uncertainties: the refinement's, or where it is not kept the spread across orders
    assert all(m["frequency_sigma_hz"] is not None and 0 < m["frequency_sigma_hz"] < 0.05 * m["frequency_hz"]
               for m in physical)
    assert out["channel_errors"]["median_error"] < 0.01
    import control
    saved = np.load(tmp_path / "model.npz")
    loaded = control.ss(*(saved[k] for k in "ABCD"))
    assert loaded.nstates == out["states"] and list(saved["inputs"]) == data.inputs
    assert main(["identify", str(path), "--out", str(tmp_path / "model.npz")]) == 2       # never overwritten


def complex_shaped(seed, modes=8, outputs=4, inputs=3):
    """A non-proportionally damped MIMO structure: complex mode shapes and
    participations, so a conjugated residue shows."""
    rng = np.random.default_rng(seed)
    f0 = np.sort(rng.uniform(2, 40, modes))
    zeta = rng.uniform(0.005, 0.05, modes)
    lam = 2 * np.pi * f0 * (-zeta + 1j * np.sqrt(1 - zeta ** 2))
    residues = [np.outer(rng.standard_normal(outputs) + 1j * rng.standard_normal(outputs),
                         rng.standard_normal(inputs) + 1j * rng.standard_normal(inputs)) * abs(l) for l in lam]

    def response(f):
        s = 2j * np.pi * np.asarray(f)[:, None, None]
        return sum(r / (s - l) + np.conj(r) / (s - np.conj(l)) for r, l in zip(residues, lam))
    return response, lam


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_refinement_keeps_complex_mode_shapes(seed):
    """8 modes with complex shapes, 4 outputs x 3 inputs, 1 % noise: the refined model
    fits the noisy data as well as the truth does (within 10 %), comes closer to the
    truth than the identified model, and is never worse than it."""
    response, lam = complex_shaped(seed)
    f = np.linspace(1.0, 50.0, 400)
    truth = response(f)
    rng = np.random.default_rng(100 + seed)
    noisy = truth * (1 + 0.01 * (rng.standard_normal(truth.shape) + 1j * rng.standard_normal(truth.shape)) / np.sqrt(2))
    sigma = np.full(truth.shape, 0.01)
    model = identify(f, noisy, 16, uncertainty=sigma)
    result = refine(model, f, noisy, sigma)
    error = lambda m, reference: np.linalg.norm(m.response(f) - reference) / np.linalg.norm(reference)
    truth_error = np.linalg.norm(truth - noisy) / np.linalg.norm(noisy)
    assert result.improved and result.chi2_after < result.chi2_before
    assert error(result.model, noisy) < 1.1 * truth_error
    assert error(result.model, truth) < error(model, truth)
    assert match(result.model.poles(), lam) < 1e-3


def test_refinement_of_sampled_data_stays_in_z():
    """A zero-order-hold sampled system, 1 % noise, identified on z = exp(j w T): the
    refinement fits the same partial fractions in z, and keeps a discrete model."""
    a, fs, f, _, truth = sampled_structure()
    rng = np.random.default_rng(5)
    noisy = truth * (1 + 0.01 * (rng.standard_normal(truth.shape) + 1j * rng.standard_normal(truth.shape)) / np.sqrt(2))
    sigma = np.full(truth.shape, 0.01)
    model = identify(f, noisy, 6, uncertainty=sigma, sample_rate=fs)
    result = refine(model, f, noisy, sigma)
    assert result.model.discrete is not None and result.model.sample_rate == fs
    assert result.chi2_after <= result.chi2_before
    error = lambda m, reference: np.linalg.norm(m.response(f) - reference) / np.linalg.norm(reference)
    # 3.2e-3 from the truth identified (with its weighted C refit; 1.4e-2 without), 4.8e-3
    # refined: both at the noise, and refined as close to the noisy data as the truth is
    assert error(model, truth) < 5e-3 and error(result.model, truth) < 5e-3
    assert error(result.model, noisy) < 1.1 * np.linalg.norm(truth - noisy) / np.linalg.norm(noisy)
    assert match(result.model.poles(), np.linalg.eigvals(a)) < 1e-3
    assert all(np.isfinite(m.frequency_sigma_hz) for m in result.modes if m.frequency_hz > 1)


def test_a_refinement_that_does_not_help_is_not_kept(monkeypatch):
    """When the refined model fits worse than the start (here its realization is
    spoiled on purpose), the start is returned, and the result says why."""
    import dataclasses

    import sysid.refine as refinement
    response, _ = complex_shaped(1, modes=3, outputs=2, inputs=2)
    f = np.linspace(1.0, 50.0, 200)
    h = response(f)
    model = identify(f, h, 6)
    realize = refinement._realize
    monkeypatch.setattr(refinement, "_realize", lambda *args: dataclasses.replace(realize(*args), D=realize(*args).D + 1.0))
    ranked = refinement._realize_ranked
    monkeypatch.setattr(refinement, "_realize_ranked",
                        lambda *args: dataclasses.replace(ranked(*args), D=ranked(*args).D + 1.0))
    result = refine(model, f, h)
    assert not result.improved and result.model is model and "kept" in result.note
    assert result.chi2_after == result.chi2_before


def test_a_single_order_near_the_datas_limit_is_still_classified():
    """The classification looks at the orders above a single one only as far as the
    data supports them: an order the data just supports is identified, not refused."""
    from sysid.modal import identify_modes
    from sysid.subspace import default_block_rows
    response, _ = complex_shaped(2, modes=3, outputs=2, inputs=2)
    f = np.linspace(1.0, 50.0, 12)
    order = max(n for n in range(2, 40, 2) if default_block_rows(n, 2) < len(f))
    result = identify_modes(f, response(f), order=order)
    assert result.order == order and len(result.physical) == len(result.modes)


def test_poles_outside_the_band_are_not_physical():
    from sysid.modal import identify_modes
    response, _ = complex_shaped(4, modes=3, outputs=2, inputs=2)
    f = np.linspace(5.0, 45.0, 300)
    result = identify_modes(f, response(f), order=14)
    physical = [m.frequency_hz for m, ok in zip(result.modes, result.physical) if ok]
    assert all(5.0 <= f <= 45.0 for f in physical) and len(physical) == 3     # the extra states are not modes


def test_an_order_chosen_without_uncertainties_does_not_claim_the_noise():
    """Without uncertainties there is no noise to reach: the chosen order says so, and
    the chi2 is not reported as at the noise."""
    from sysid.modal import identify_modes
    response, lam = complex_shaped(3, modes=3, outputs=2, inputs=2)
    f = np.linspace(1.0, 50.0, 300)
    result = identify_modes(f, response(f))
    assert "not judged against the noise" in result.order_reason and "at the noise" not in result.order_reason
    physical = sorted(m.frequency_hz for m, ok in zip(result.modes, result.physical) if ok)
    np.testing.assert_allclose(physical, np.sort(np.abs(lam)) / (2 * np.pi), rtol=1e-6)


def test_identification_with_nothing_to_judge_or_no_uncertainty_says_so():
    """Every point unusable (infinite uncertainty) is nothing to judge, as compare says;
    an uncertainty of zero or below is an error naming the point (it had ended in
    numpy's LinAlgError)."""
    from sysid.errors import IdentificationError
    from sysid.modal import identify_modes
    f = np.linspace(1, 10, 50)
    h = (1 / (2j * np.pi * f - (-0.1 + 2j * np.pi * 5)))[:, None, None]
    with pytest.raises(IdentificationError, match="nothing to judge"):
        identify_modes(f, h, np.full(h.shape, np.inf))
    for value in (0.0, -0.01):
        sigma = np.full(h.shape, 0.01)
        sigma[7] = value
        with pytest.raises(IdentificationError, match=r"uncertainty\[7, 0, 0\] \(at 2.28571 Hz\)"):
            identify_modes(f, h, sigma)


def test_identification_of_random_data_says_it_found_nothing():
    """Random numbers with a 10 % uncertainty: the summary says the model is not at the
    noise, the drive unfitted, and that none of its modes is physical (an earlier
    version called such a model at the noise with 0 of 50 modes physical, unsaid)."""
    from sysid.modal import identify_modes
    rng = np.random.default_rng(1)
    f = np.linspace(1, 50, 200)
    h = rng.standard_normal((200, 2, 1)) + 1j * rng.standard_normal((200, 2, 1))
    result = identify_modes(f, h, np.full(h.shape, 0.1))
    line = str(result).splitlines()[0]
    assert not any(result.physical) and result.verdict.consistent is False
    assert "NOT at the noise" in line and "not fitted" in line and f"0 of {len(result.modes)} modes physical (none" in line
