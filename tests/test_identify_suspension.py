"""Identification of a whole suspension (issue 28): 6 top-mass drives to the 24 stage
motions of a damped quad, 800 lines over 0.2-10 Hz, 1 % noise, channels 19 decades
apart (the decoupled cross terms are rounding), identified with no order given."""

import numpy as np
import pytest

import idworkbench as iw
from sysid.modal import identify_modes
from sysid.scaling import channel_scaling

DRIVES = ["m0_drive_L", "m0_drive_T", "m0_drive_V", "m0_drive_R", "m0_drive_P", "m0_drive_Y"]
MOTIONS = [f"{st}_{d}" for st in ("top", "uim", "pum", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]
F = np.geomspace(0.2, 10, 800)


def measured(name, seed=1):
    """The closed-loop response with 1 % relative complex noise, and the true modes
    in the band with damping below 0.1 (frequency Hz, damping)."""
    system = iw.build(iw.load_model(name))
    h = system.response(DRIVES, MOTIONS, F, closed=True)
    rng = np.random.default_rng(seed)
    noisy = h * (1 + 0.01 * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)) / np.sqrt(2))
    lam = np.linalg.eigvals(system.closed_loop().A)
    lam = lam[lam.imag > 0]
    f, z = np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)
    keep = (f > F[0]) & (f < F[-1]) & (z < 0.1)
    return noisy, np.full(h.shape, 0.01), f[keep], z[keep]


@pytest.fixture(scope="module", params=["quad2005_damped",
                                        pytest.param("quad2005_local", marks=pytest.mark.slow)])   # 20 s each
def identified(request):
    h, sigma, f, z = measured(request.param)
    return request.param, h, sigma, f, z, identify_modes(F, h, sigma, inputs=DRIVES, outputs=MOTIONS)


def test_every_lightly_damped_mode_is_found(identified):
    """Each true mode with damping below 0.1: a physical mode within 0.1 % in frequency
    and 10 % in damping, or, where the data cannot resolve its damping (the PUM bounce,
    damping 1.5e-7 at 8.76 Hz in quad2005_damped), within its stated uncertainty."""
    name, _, _, f_true, z_true, result = identified
    modes = [m for m, ok in zip(result.modes, result.physical) if ok]
    found = np.array([m.frequency_hz for m in modes])
    print(f"{name}: order {result.order}; {result.order_reason}")
    for f, z in zip(f_true, z_true):
        k = int(np.argmin(np.abs(found / f - 1)))
        m = modes[k]
        assert abs(m.frequency_hz / f - 1) < 1e-3, (f, m.frequency_hz)
        assert abs(m.damping_ratio / z - 1) < 0.1 or abs(m.damping_ratio - z) < m.damping_sigma, (f, z, m)
    assert result.order <= 60


def test_channels_fit_to_the_noise(identified):
    """The median per-channel error at most 5 % and 3 times the noise; the negligible
    cross terms (1e-15 of their neighbours) are not judged."""
    name, h, sigma, _, _, result = identified
    errors = result.channel_errors
    print(f"{name}: {errors.summary(MOTIONS, DRIVES)}")
    assert errors.judged.sum() == 40                 # x/pitch, y/roll, z and yaw blocks of 4 stages
    assert errors.median_error < 0.05 and errors.median_error < 3 * errors.median_noise
    assert "channel_errors" in result.to_dict() and "order chosen" in str(result)


@pytest.mark.slow       # 14 s: the identification rerun in other units
def test_the_answer_does_not_depend_on_units():
    """The same data in nm/uN (1e3 times m/N) with every output and input rescaled
    apart as well (factors 1e-9 to 1e9): the same modes to 1e-8 and the same per-channel
    errors (dampings to 1e-9; the overdamped real poles of the loops move by up to 6e-8:
    rounding)."""
    h, sigma, _, _ = measured("quad2005_damped", seed=2)
    rng = np.random.default_rng(0)
    rows, cols = 10.0 ** rng.uniform(-9, 9, h.shape[1]), 10.0 ** rng.uniform(-9, 9, h.shape[2])
    # the rank-one path (residue_ranks=False): the realization at residues' ranks runs
    # in the same scaled units, and would double this test's 16 s
    results = [identify_modes(F, x, sigma, residue_ranks=False)
               for x in (h, 1e3 * rows[None, :, None] * h * cols[None, None, :])]
    assert channel_scaling(h).negligible.sum() == 104
    base = results[0]
    for other in results[1:]:
        assert other.order == base.order
        physical = lambda r: np.array([(m.frequency_hz, m.damping_ratio) for m, ok in zip(r.modes, r.physical) if ok])
        np.testing.assert_allclose(physical(other)[:, 0], physical(base)[:, 0], rtol=1e-8)
        np.testing.assert_allclose(physical(other)[:, 1], physical(base)[:, 1], rtol=0, atol=1e-9)
        # every pole, the overdamped real ones of the loops too, to rounding of the SVD
        # (each pole against its nearest: copies of a pole realized at its residue's rank
        # sort in either order of a conjugate pair)
        theirs, ours = other.model.poles(), base.model.poles()
        assert len(theirs) == len(ours)
        assert np.max(np.min(np.abs(theirs[:, None] - ours[None]), axis=1) / np.abs(theirs)) < 1e-6
        np.testing.assert_allclose(other.channel_errors.error[base.channel_errors.judged],
                                   base.channel_errors.error[base.channel_errors.judged], rtol=1e-6)


def vector_fit_modes(h, complex_poles=24, real_poles=4, iterations=10):
    """An independent reference: Gustavsen-Semlyen vector fitting (scikit-rf), common
    poles for every channel that is not rounding, each channel divided by its peak (the
    fit weights responses by their norm). Returns the frequencies (Hz) and damping
    ratios of its complex poles."""
    import warnings

    import skrf
    from skrf.vectorFitting import VectorFitting

    peak = np.abs(h).max(axis=0)
    channels = np.argwhere(peak > 1e-6 * peak.max())
    side = int(np.ceil(np.sqrt(len(channels))))       # skrf fits a square network
    s = np.zeros((len(F), side, side), complex)
    for k, (o, i) in enumerate(channels):
        s[:, k // side, k % side] = h[:, o, i] / peak[o, i]
    fit = VectorFitting(skrf.Network(frequency=skrf.Frequency.from_f(F, unit="hz"), s=s))
    fit.max_iterations = iterations
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # its convergence warning at the iteration limit
        fit.vector_fit(n_poles_real=real_poles, n_poles_cmplx=complex_poles, init_pole_spacing="log",
                       fit_constant=True, enforce_dc=False)
    p = fit.poles[fit.poles.imag > 0]
    return np.abs(p) / (2 * np.pi), -p.real / np.abs(p)


def test_modes_agree_with_vector_fitting(identified):
    """Another method on the same data (vector fitting, scikit-rf) finds the same modes:
    every true mode with damping below 0.1 is within 2 % of one of its poles and of
    ours, and ours are closer to the truth: the rms of the relative frequency errors and
    of the resolvable damping errors is the smaller. Measured (quad2005_damped /
    quad2005_local): vector fitting's frequencies rms 2.2e-3 / 4.4e-3, worst 6.6e-3 /
    1.2e-2, dampings rms 4 % / 20 %; ours rms 6.8e-5 / 7.1e-5, worst 1.9e-4, dampings
    rms 0.15 % / 0.12 %."""
    name, h, _, f_true, z_true, result = identified
    ours = np.array([(m.frequency_hz, m.damping_ratio) for m, ok in zip(result.modes, result.physical) if ok])
    vf_f, vf_z = vector_fit_modes(h)
    nearest = lambda found, f: int(np.argmin(np.abs(found / f - 1)))
    errors = {"ours": [], "vf": []}
    for f, z in zip(f_true, z_true):
        k, j = nearest(ours[:, 0], f), nearest(vf_f, f)
        assert abs(vf_f[j] / f - 1) < 0.02 and abs(ours[k, 0] / vf_f[j] - 1) < 0.02, (name, f, vf_f[j], ours[k, 0])
        resolvable = z > 1e-4
        errors["ours"].append((ours[k, 0] / f - 1, ours[k, 1] / z - 1 if resolvable else 0.0))
        errors["vf"].append((vf_f[j] / f - 1, vf_z[j] / z - 1 if resolvable else 0.0))
    rms = {key: np.sqrt(np.mean(np.square(v), axis=0)) for key, v in errors.items()}
    worst = {key: np.abs(v).max(axis=0) for key, v in errors.items()}
    print(f"{name}: relative error (frequency, damping) rms / max: ours {rms['ours']} / {worst['ours']}, "
          f"vector fitting {rms['vf']} / {worst['vf']}")
    assert np.all(rms["ours"] < rms["vf"])
