"""Frequency-domain subspace identification (issue 5's core)."""

import numpy as np
import pytest
import scipy.linalg

from idworkbench.freqresp import frequency_response
from sysid.subspace import identify, modal_parameters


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
