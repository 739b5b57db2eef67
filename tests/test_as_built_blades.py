"""Blades as built (issue 29): a blade softer or stiffer than designed, with the same
unloaded shape, sags (or rises) under its load and the stages below move with it; the
design-change form (stiffness error) keeps the tip where it was designed."""

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.data.measurement import TransferData
from idworkbench.fitting.compare import compare
from idworkbench.fitting.diagnose import diagnose
from idworkbench.fitting.effects import candidate_effects, find_effects

DRIVES = [f"top_{d}_force" for d in ("x", "y", "z", "roll", "pitch", "yaw")]
MOTIONS = [f"{b}_{d}" for b in ("top", "tst") for d in ("x", "y", "z", "roll", "pitch", "yaw")]
F = np.geomspace(0.1, 20, 300)


@pytest.fixture(scope="module")
def quad():
    return iw.freeze_design(iw.load_model("quad2005"))


def test_an_as_built_blade_is_its_stiffness_with_its_tip_sagging(quad):
    """Both UIM blades 3 % soft as built are the design change of their stiffness with
    the wires below hung 4.85 mm lower (the tips' sag under the same load: P / k times
    0.03 / 0.97); the stages drop by it, and the responses agree to 1e-6."""
    library = candidate_effects(quad)
    as_built = find_effects(library, ["as-built stiffness error of blade3_py ... (2 alike) (tips sag)"])[0]
    design = find_effects(library, ["stiffness error of blade3_py ... (2 alike)"])[0]
    sag = quad.get("springs.blade3_py.preload") / quad.get("springs.blade3_py.stiffness") * 0.03 / 0.97
    assert sag == pytest.approx(4.85e-3, abs=5e-5)
    hung_below = [n for n, s in quad.springs.items() if getattr(s, "upper_blade", None) in ("blade3_py", "blade3_ny")]
    lowered = design.apply(quad, [-0.03]).with_values(
        {f"springs.{n}.upper_position.z": quad.get(f"springs.{n}.upper_position.z") - sag for n in hung_below})
    built, moved = iw.build(as_built.apply(quad, [-0.03])), iw.build(lowered)
    assert built.mechanics.equilibrium.displacement["tst"][2] == pytest.approx(-sag, rel=1e-2)
    h, g = (s.response(DRIVES, MOTIONS, F) for s in (built, moved))
    assert np.max(np.abs(h - g)) <= 1e-6 * np.max(np.abs(h))


@pytest.mark.slow      # the independent quad's single soft blades run in the default run
def test_one_blade_soft_as_built_is_named(quad):
    """One UIM blade 3 % soft as built, which no design change nor break-off of both
    represents: the diagnosis names it, at its size, to the noise."""
    truth = find_effects(candidate_effects(quad), ["as-built stiffness error of blade3_ny alone"])[0].apply(
        quad, [-0.03])
    h = iw.build(truth).response(DRIVES, MOTIONS, F)
    rng = np.random.default_rng(4)
    peak = np.max(np.abs(h), axis=0)
    sigma = 0.01 * np.abs(h) + 1e-4 * peak[None]
    noisy = h + sigma * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = sigma / np.abs(noisy)
    relative[:, peak < 1e-6 * np.max(peak, axis=0, keepdims=True)] = np.inf
    data = TransferData(F, noisy, MOTIONS, DRIVES, relative)
    best = diagnose(quad, data).candidates[0]
    print(best.describe())
    assert best.effect.name == "as-built stiffness error of blade3_ny alone (its tip sags)"
    assert best.theta[0] == pytest.approx(-0.03, rel=0.02)
    assert best.chi2_after <= 1.1 * compare(iw.build(truth), data).chi2_per_point
