"""Dotted addresses: read, change, list; a change leaves the original untouched."""

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.errors import ModelError


@pytest.fixture(scope="module")
def quad():
    return iw.load_model("quad2005")


def test_read_scalars_vectors_and_components(quad):
    assert quad.get("parameters.m_top") == 22.11
    assert quad.get("stages.top.mass") == 22.11
    assert quad.get("stages.pum.inertia.xx") == pytest.approx(39.6 * 0.17 ** 2 / 2)
    z = quad.get("stages.tst.position.z")
    assert z == pytest.approx(quad.get("stages.tst.position")[2])
    assert quad.get("springs.blade1_py.stiffness") == pytest.approx(2369.36, abs=0.01)
    assert quad.get("model.gravity") == 9.81
    assert quad.raw("stages.top.mass") == "m_top"


def test_changes_return_a_new_model(quad):
    heavier = quad.with_values({"parameters.m_top": 23.0, "stages.top.com.z": 0.002}, recut=True)
    assert heavier.get("stages.top.mass") == 23.0
    assert heavier.get("stages.top.com.z") == 0.002
    assert quad.get("stages.top.mass") == 22.11 and quad.get("stages.top.com.z") == 0.0
    # the blade stiffness follows its expression in the changed parameter
    assert heavier.get("springs.blade1_py.stiffness") == pytest.approx(2369.36 * 23.0 / 22.11, rel=1e-5)
    expr = quad.with_values({"stages.top.mass": "m_top + 1"}, recut=True)
    assert expr.get("stages.top.mass") == pytest.approx(23.11)


def test_matrix_component_of_a_general_spring():
    platform = iw.load_model("platform")
    stiff = platform.with_values({"springs.spring1.stiffness.z.z": 4e5}, recut=True)
    assert stiff.get("springs.spring1.stiffness.z.z") == 4e5
    assert stiff.get("springs.spring1.stiffness.x.z") == 0.0


def test_every_listed_address_reads_back(quad):
    addresses = quad.addresses()
    assert "stages.top.com.z" in addresses and "springs.wire4_px_py.radius" in addresses
    for a in addresses:
        assert np.isfinite(quad.get(a))


@pytest.mark.parametrize("address, said", [
    ("stages.nobody.mass", "no stage named 'nobody'"),
    ("stages.top.weight", "no numeric field 'weight'"),
    ("stages.top.com.w", "'w' is not a component"),
    ("parameters.zzz", "no parameter 'zzz'"),
    ("stage.top.mass", "is not an address"),
])
def test_bad_addresses(quad, address, said):
    with pytest.raises(ModelError, match=said):
        quad.get(address)
    with pytest.raises(ModelError, match=said):
        quad.with_values({address: 1.0})


def test_rebuild_after_a_change_is_cheap_and_exact(quad):
    """Diagnosis perturbs and rebuilds many times: it must be fast and its derivative
    smooth. A 1e-6 relative mass change must move the vertical mode by the first-order
    amount, not by noise."""
    import time
    base = iw.linearize(quad)
    start = time.perf_counter()
    runs = 20
    for i in range(runs):
        iw.linearize(quad.with_values({"parameters.m_tst": 39.6 * (1 + 1e-6 * (i + 1))}, recut=True))
    per_build = (time.perf_counter() - start) / runs
    assert per_build < 0.5, f"a rebuild took {per_build:.3f} s"

    def sensitivity(h):
        up, down = (iw.linearize(quad.with_values({"parameters.m_tst": 39.6 * (1 + sign * h)}, recut=True))
                    .modes().frequency_hz for sign in (1, -1))
        return (up - down) / (2 * h) / base.modes().frequency_hz

    # d ln f / d ln m from central differences at two steps: truncation error is ~h^2,
    # so they agree closely unless the rebuilt stiffness carries numerical noise:
    # a real-valued finite-difference stiffness (relative noise ~1e-8) would be off by
    # ~1e-2 at h = 1e-6; eigen-solver rounding (~1e-13) contributes ~1e-7.
    coarse, fine = sensitivity(1e-4), sensitivity(1e-6)
    assert np.max(np.abs(coarse - fine)) < 1e-6
    assert np.max(np.abs(fine)) > 0.1       # the test mass does move the modes
