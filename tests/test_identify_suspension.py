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


@pytest.fixture(scope="module", params=["quad2005_damped", "quad2005_local"])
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


def test_the_answer_does_not_depend_on_units():
    """The same data in nm/uN (1e3 times m/N) and with every output and input rescaled
    apart (factors 1e-9 to 1e9): the same modes to 1e-8 and the same per-channel errors
    (dampings to 1e-9; the overdamped real poles of the loops move by up to 6e-8:
    rounding)."""
    h, sigma, _, _ = measured("quad2005_damped", seed=2)
    rng = np.random.default_rng(0)
    rows, cols = 10.0 ** rng.uniform(-9, 9, h.shape[1]), 10.0 ** rng.uniform(-9, 9, h.shape[2])
    results = [identify_modes(F, x, sigma) for x in (h, 1e3 * h, rows[None, :, None] * h * cols[None, None, :])]
    assert channel_scaling(h).negligible.sum() == 104
    base = results[0]
    for other in results[1:]:
        assert other.order == base.order
        physical = lambda r: np.array([(m.frequency_hz, m.damping_ratio) for m, ok in zip(r.modes, r.physical) if ok])
        np.testing.assert_allclose(physical(other)[:, 0], physical(base)[:, 0], rtol=1e-8)
        np.testing.assert_allclose(physical(other)[:, 1], physical(base)[:, 1], rtol=0, atol=1e-9)
        # every pole, the overdamped real ones of the loops too, to rounding of the SVD
        np.testing.assert_allclose(np.sort(other.model.poles()), np.sort(base.model.poles()), rtol=1e-6)
        np.testing.assert_allclose(other.channel_errors.error[base.channel_errors.judged],
                                   base.channel_errors.error[base.channel_errors.judged], rtol=1e-6)
