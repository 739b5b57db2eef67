"""quad2005 against the independent (Mathematica-derived) model of the same design.

Reference: tests/data/references/quad-2005.md, M. Barton's ssmake4pv2eMB2 evaluated with
the quadopt.m v14 parameters; frequencies quoted to 5 significant digits.
"""

import re

import control
import numpy as np
import pytest

import idworkbench as iw

REFERENCE_HZ = {
    "longitudinal / pitch": [0.32560, 0.43983, 0.98479, 1.19115, 1.50510, 1.97807, 2.98622, 3.38919],
    "transverse / roll": [0.46710, 0.75937, 1.04854, 2.10091, 2.62862, 3.29054, 5.55105, 12.46673],
    "yaw": [0.59026, 1.33575, 2.38345, 3.01331],
    "vertical": [0.67119, 2.50715, 4.23311, 8.76208],
}
FAMILY_DOFS = {"longitudinal / pitch": ("x", "pitch"), "transverse / roll": ("y", "roll"),
               "yaw": ("yaw",), "vertical": ("z",)}


@pytest.fixture(scope="module")
def quad():
    return iw.linearize(iw.load_model("quad2005"))


def test_reference_table_is_the_shared_one(test_data):
    text = (test_data / "references" / "quad-2005.md").read_text()
    for family, values in REFERENCE_HZ.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {family} |"))
        assert [float(v) for v in re.findall(r"\d+\.\d+", row)] == values


def test_all_24_modes_match_the_independent_model(quad):
    modes = quad.modes()
    assert len(modes) == 24
    # Each mode is assigned to the family (x+pitch, y+roll, yaw, z) holding its energy;
    # the quad is symmetric, so the families decouple exactly.
    share = {fam: np.zeros(24) for fam in FAMILY_DOFS}
    energy = modes.shapes * (quad.mass @ modes.shapes)
    for i, dof in enumerate(modes.dofs):
        for fam, kinds in FAMILY_DOFS.items():
            if dof.split(".")[1] in kinds:
                share[fam] += energy[i]
    worst = 0.0
    for fam, ref in REFERENCE_HZ.items():
        ours = np.sort(modes.frequency_hz[share[fam] > 0.999])
        assert len(ours) == len(ref), fam
        rel = np.abs(ours / np.array(ref) - 1)
        worst = max(worst, rel.max())
    # Goal 1e-4 (identical physics); the reference's 5-digit rounding alone is ~1e-5.
    assert worst < 2e-5, worst


def test_equilibrium_is_the_design_and_the_stiffness_symmetric(quad):
    eq = quad.equilibrium
    assert eq.iterations <= 6 and eq.max_residual < 1e-9
    assert quad.stiffness_asymmetry < 1e-12
    for d in eq.displacement.values():
        assert np.max(np.abs(d)) < 1e-12


def design_length(model, wire):
    w = model.springs[wire]
    upper = w.upper_stage or model.springs[w.upper_blade].stage
    xu = model.get(f"stages.{upper}.position") + model.get(f"springs.{wire}.upper_position")
    xl = model.get(f"stages.{w.lower_stage}.position") + model.get(f"springs.{wire}.lower_position")
    return float(np.linalg.norm(xl - xu))


def hardware_with_errors(mass_error, com_x):
    """quad2005 as built with wires cut to their design length (no allowance for
    stretch, so at the design position every wire is slack), blades preloaded for the
    design, and a test mass that is heavier with its COM off-centre along x."""
    frozen = iw.freeze_design(iw.load_model("quad2005"))
    wires = [n for n, s in frozen.springs.items() if isinstance(s, iw.Wire)]
    return frozen.with_values({
        **{f"springs.{n}.length": design_length(frozen, n) for n in wires},
        "parameters.m_tst": 39.6 + mass_error, "stages.tst.com.x": com_x})


def weight(mass_error):
    # the solver's tolerance is 1e-10 of the weight of the free stages
    return 9.81 * (22.11 + 22.011 + 39.6 + 39.6 + mass_error)


@pytest.mark.parametrize("mass_error, com_x", [(0.2, 1e-4), (0.5, 3e-4)])
def test_newton_converges_in_six_steps_when_the_stages_must_move(mass_error, com_x):
    eq = iw.linearize(hardware_with_errors(mass_error, com_x)).equilibrium
    assert 1 <= eq.iterations <= 6, eq.history
    assert eq.max_residual < 1e-10 * weight(mass_error)
    assert eq.displacement["tst"][2] < -5e-3            # the fibres stretch by ~7 mm
    assert abs(eq.displacement["tst"][4]) > 1e-3        # the COM offset pitches the optic
    # superlinear convergence once close, down to the rounding floor (~1e-9 relative);
    # a linearly converging iteration would fail this (ratio 0.5: 8e-5 -> 4e-5 > 7e-6)
    h = np.array(eq.history) / eq.history[0]
    pairs = [(a, b) for a, b in zip(h[:-1], h[1:]) if a < 0.1]
    assert pairs and all(b < max(10 * a ** 1.5, 1e-9) for a, b in pairs), h


def test_newton_converges_for_a_large_tilt():
    # 2 mm COM offset against a 1 mm flexure distance: the optic pitches by 0.2 rad
    eq = iw.linearize(hardware_with_errors(1.4, 0.002)).equilibrium
    assert eq.iterations <= 10 and eq.max_residual < 1e-10 * weight(1.4)
    assert 0.1 < eq.displacement["tst"][4] < 0.3


def test_statespace_signals_and_static_limits(quad):
    sys = quad.statespace()
    assert sys.nstates == 48
    inputs, outputs = quad.signals()
    assert [s.name for s in inputs] == list(sys.input_labels)
    assert "structure_x" in sys.input_labels and "tst_pitch_force" in sys.input_labels
    assert "tst_x" in sys.output_labels and "structure_z_force" in sys.output_labels
    # Static ground motion carries the whole chain along; a static force on the test
    # mass is resisted by the chain's compliance; the ground feels the weight change.
    dc = sys.dcgain() if hasattr(sys, "dcgain") else control.dcgain(sys)
    idx = {n: i for i, n in enumerate(sys.input_labels)}
    odx = {n: i for i, n in enumerate(sys.output_labels)}
    assert dc[odx["tst_x"], idx["structure_x"]] == pytest.approx(1.0, rel=1e-9)
    assert dc[odx["tst_z"], idx["structure_z"]] == pytest.approx(1.0, rel=1e-9)
    # a vertical force on the test mass is passed to the structure in full
    assert dc[odx["structure_z_force"], idx["tst_z_force"]] == pytest.approx(1.0, rel=1e-8)
    # the longitudinal compliance of a pendulum chain: sum of L_i / (weight below i)
    g, masses = 9.81, [22.11, 22.011, 39.6, 39.6]
    below = np.cumsum(masses[::-1])[::-1] * g
    heights = [np.sqrt(0.445**2 - 0.16**2), np.sqrt(0.3085**2 - 0.14**2),
               np.sqrt(0.341**2 - 0.0362**2), 0.6]
    # the flexure points are 1 mm from the COMs, so the chain is ~2 mm per link longer
    lengths = np.array(heights) + 0.002
    expected = np.sum(lengths / below)
    assert dc[odx["tst_x"], idx["tst_x_force"]] == pytest.approx(expected, rel=0.02)


def test_mode_table_prints(quad):
    text = str(quad.modes())
    assert "tst.pitch" in text and text.count("\n") == 24
