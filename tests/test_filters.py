import numpy as np
import pytest

from idworkbench.model.filters import Filter, complementary_pair
from idworkbench.system.freqresp import frequency_response

F = np.logspace(-2, 3, 300)


def response(sys, f):
    # LU solves: these tests judge the realization element by element, not the fast path
    return frequency_response(sys.A, sys.B, sys.C, sys.D, f, method="direct")[:, 0, 0]


def test_normalization_dc_gain_and_resonance():
    f = Filter(gain=3.0, zeros_hz=(10.0,), poles_hz=(1.0, 100.0), resonant_poles=((30.0, 20.0),))
    assert f.response([1e-9])[0] == pytest.approx(3.0, rel=1e-8)          # gain is the DC gain
    s = 2j * np.pi * F
    w = 2 * np.pi * 30.0
    direct = 3.0 * (1 + s / (2 * np.pi * 10)) / ((1 + s / (2 * np.pi)) * (1 + s / (2 * np.pi * 100))
                                              * (1 + s / (w * 20) + s ** 2 / w ** 2))
    np.testing.assert_allclose(f.response(F), direct, rtol=1e-12)
    # a resonant pair's peak is Q times its DC level
    peak = Filter(resonant_poles=((30.0, 20.0),)).response([30.0])[0]
    assert abs(peak) == pytest.approx(20.0, rel=1e-12)
    # a root at 0 Hz is s / 2 pi: unity at 1 Hz
    assert abs(Filter(zeros_hz=(0.0,)).response([1.0])[0]) == pytest.approx(1.0)


def test_statespace_realization_matches_the_rational_response():
    f = Filter(gain=-2.0, zeros_hz=(0.0, 3.0), poles_hz=(0.5, 200.0, 200.0),
               resonant_zeros=((12.0, 3.0),), resonant_poles=((15.0, 8.0), (40.0, 2.0)))
    np.testing.assert_allclose(response(f.statespace(), F), f.response(F), rtol=1e-10)
    with pytest.raises(ValueError, match="improper"):
        Filter(zeros_hz=(1.0, 2.0), poles_hz=(3.0,)).statespace()


def test_identical_factors_cancel():
    geophone = Filter(gain=0.5, zeros_hz=(0.0, 0.0), resonant_poles=((1.0, 0.714),))
    calibration = Filter(gain=2.0, resonant_zeros=((1.0, 0.714),), poles_hz=(0.01,))
    product = geophone.times(calibration)
    assert product.resonant_poles == () and product.resonant_zeros == ()
    np.testing.assert_allclose(product.response(F), geophone.response(F) * calibration.response(F), rtol=1e-10)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_complementary_pair_adds_to_one(order):
    low, high = complementary_pair(0.5, order)
    lo, hi = response(low, F), response(high, F)
    np.testing.assert_allclose(lo + hi, 1.0, atol=1e-11)
    # slopes two decades from the crossover: L ~ f^-order above, H ~ f^order below
    lo_hi = np.abs(response(low, np.array([50.0, 500.0])))
    hi_lo = np.abs(response(high, np.array([0.005, 0.0005])))
    assert np.log10(lo_hi[0] / lo_hi[1]) == pytest.approx(order, abs=0.02)
    assert np.log10(hi_lo[0] / hi_lo[1]) == pytest.approx(order, abs=0.02)
