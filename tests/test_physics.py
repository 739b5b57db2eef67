"""Physics of the constructor on small systems whose answers are known independently."""

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.physics.rotations import rotation, rotation_vector

G = 9.81


def hanging_platform(com=(0.0, 0.0, 0.0), **changes):
    """A 20 kg triangular platform on three vertical wires, 1 m long, 1e5 N/m."""
    corners = [(0.3, 0.0), (-0.15, 0.26), (-0.15, -0.26)]
    springs = {f"w{i}": iw.Wire(upper_stage="frame", upper_position=(x, y, 0.0), lower_stage="plate",
                                lower_position=(x, y, 0.05), stiffness=1e5)
               for i, (x, y) in enumerate(corners)}
    model = iw.Model(name="hanging", gravity=G, stages={
        "frame": iw.Stage(fixed=True),
        "plate": iw.Stage(mass=20.0, inertia=(0.4, 0.4, 0.7), position=(0.0, 0.0, -1.05), com=com)},
        springs=springs)
    return model.with_values(changes, recut=True), corners


def test_asymmetric_platform_moves_and_balances_forces():
    nominal, corners = hanging_platform()
    built = iw.freeze_design(nominal)                    # wires cut for the centred design
    model = built.with_values({"stages.plate.com.x": 0.08, "stages.plate.com.y": 0.03})
    mech = iw.linearize(model)
    eq = mech.equilibrium
    d = eq.displacement["plate"]
    assert eq.iterations >= 2 and np.max(np.abs(d[3:])) > 1e-3          # it tilts

    # Force balance, computed here from the wire law and the equilibrium configuration
    c = eq.configuration
    r, rot = c.r[1], c.R[1]
    com = np.array([0.08, 0.03, 0.0])
    length0 = [model.get(f"springs.w{i}.length") for i in range(3)]
    total_force = np.array([0.0, 0.0, -20.0 * G])
    total_torque = np.zeros(3)
    tensions = []
    for i, (x, y) in enumerate(corners):
        top = np.array([x, y, 0.0])
        bottom = r + rot @ (np.array([x, y, 0.05]) - com)
        span = top - bottom
        length = np.linalg.norm(span)
        tension = 1e5 * (length - length0[i])
        tensions.append(tension)
        force = tension * span / length
        total_force += force
        total_torque += np.cross(bottom - r, force)
    assert np.linalg.norm(total_force) < 1e-8 and np.linalg.norm(total_torque) < 1e-8

    # Tensions against the rigid-body lever rule: sum T = m g, sum T (x, y) = m g (x_c, y_c)
    a = np.array([[1.0, 1.0, 1.0], [c_[0] for c_ in corners], [c_[1] for c_ in corners]])
    lever = np.linalg.solve(a, 20.0 * G * np.array([1.0, 0.08, 0.03]))
    np.testing.assert_allclose(tensions, lever, rtol=2e-3)


def test_platform_on_general_springs_tilts_under_a_com_offset():
    built = iw.freeze_design(iw.load_model("platform"))
    mech = iw.linearize(built.with_values({"stages.platform.com.x": 0.05}))
    eq = mech.equilibrium
    d = eq.displacement["platform"]
    assert eq.iterations >= 1 and eq.max_residual < 1e-10 * 150 * G
    # heavier side goes down: the platform pitches about +y (x side down is +pitch)
    assert d[4] > 1e-4


def test_blade_in_series_with_its_wire():
    """A mass on a wire hung from a blade tip: vertical stiffness kb kw / (kb + kw)."""
    kb, kw, m = 2000.0, 5e4, 10.0
    model = iw.Model(name="blade", gravity=G, stages={
        "frame": iw.Stage(fixed=True),
        "bob": iw.Stage(mass=m, inertia=(0.1, 0.1, 0.1), position=(0.0, 0.0, -0.5))},
        springs={"blade": iw.Blade(stage="frame", stiffness=kb),
                 "wire": iw.Wire(upper_blade="blade", upper_position=(0.0, 0.0, 0.0), lower_stage="bob",
                                 lower_position=(0.0, 0.0, 0.0), stiffness=kw)})
    mech = iw.linearize(model)
    z = mech.dofs.index("bob.z")
    assert mech.stiffness[z, z] == pytest.approx(kb * kw / (kb + kw), rel=1e-12)
    x = mech.dofs.index("bob.x")
    assert mech.stiffness[x, x] == pytest.approx(m * G / 0.5, rel=1e-9)   # a pendulum: T / L
    bounce = mech.modes().frequency_hz[mech.modes().dominant.index("bob.z")]
    assert bounce == pytest.approx(np.sqrt(kb * kw / (kb + kw) / m) / (2 * np.pi), rel=1e-12)


def test_loss_angle_gives_its_modal_damping():
    """A mass on a lossy spring: Q = 1 / phi at the resonance; the pendulum's gravity
    stiffness is lossless (dissipation dilution)."""
    phi = 1e-3
    model = iw.Model(name="lossy", gravity=G, stages={
        "frame": iw.Stage(fixed=True),
        "bob": iw.Stage(mass=10.0, inertia=(0.1, 0.1, 0.1), position=(0.0, 0.0, -0.5))},
        springs={"wire": iw.Wire(upper_stage="frame", upper_position=(0.0, 0.0, 0.0), lower_stage="bob",
                                 lower_position=(0.0, 0.0, 0.0), stiffness=5e4, loss_angle=phi)})
    modes = iw.linearize(model).modes()
    zeta = dict(zip(modes.dominant, modes.damping_ratio))
    assert zeta["bob.z"] == pytest.approx(phi / 2, rel=1e-9)
    assert zeta["bob.x"] == pytest.approx(0.0, abs=1e-15)


def test_statespace_with_dampers_to_the_ground_matches_a_direct_solve():
    """Viscous dampers from the ground make the ground's velocity an input to the
    equations of motion; the state space must still give X(w) = (K - w^2 M + i w C)^-1
    (K_g + i w C_g) G(w) exactly, and the ground force its reaction."""
    platform = iw.load_model("platform")
    damped = platform.with_values({f"springs.spring{i}.damping": [50.0, 60.0, 800.0, 2.0, 2.0, 3.0]
                                   for i in (1, 2, 3)}, recut=True)
    mech = iw.linearize(damped)
    sys = mech.statespace()
    n = len(mech.dofs)
    k_fg, c_fg = mech.coupling_stiffness[:n], mech.coupling_damping[:n]
    for f in (0.3, 6.0, 14.0, 90.0):
        w = 2 * np.pi * f
        s = 1j * w
        h = sys.C @ np.linalg.solve(s * np.eye(sys.nstates) - sys.A, sys.B) + sys.D
        dyn = mech.stiffness - w ** 2 * mech.mass + s * mech.damping
        x = np.linalg.solve(dyn, -(k_fg + s * c_fg))                # per unit ground motion
        np.testing.assert_allclose(h[:n, :6], x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
        force = -(mech.reaction_stiffness + s * mech.reaction_damping) @ x - mech.coupling_stiffness[n:]
        np.testing.assert_allclose(h[n:, :6], force, rtol=1e-9, atol=1e-9 * np.abs(force).max())
    zeta = iw.linearize(damped).modes().damping_ratio
    assert np.all(zeta > 1e-3)


def test_no_equilibrium_is_a_clear_error_listing_residuals():
    # a platform on springs with no vertical stiffness cannot carry its weight
    model = iw.Model(name="floppy", gravity=G, stages={
        "ground": iw.Stage(fixed=True),
        "deck": iw.Stage(mass=5.0, inertia=(0.1, 0.1, 0.1), position=(0.0, 0.0, 0.2))},
        springs={"mount": iw.GeneralSpring(upper_stage="deck", lower_stage="ground",
                                           stiffness=(1e4, 1e4, 0.0, 100.0, 100.0, 100.0),
                                           preload=(0.0,) * 6)})
    with pytest.raises(iw.EquilibriumError, match=r"deck: force 4\.905e\+01 N"):
        iw.linearize(model)


def test_design_wire_that_would_need_compression_is_refused():
    # a deck held only by a wire down to the ground: only a push could hold it up
    model = iw.Model(name="push", gravity=G, stages={
        "ground": iw.Stage(fixed=True),
        "deck": iw.Stage(mass=5.0, inertia=(0.1, 0.1, 0.1), position=(0.0, 0.0, 0.5))},
        springs={"under": iw.Wire(upper_stage="deck", upper_position=(0.0, 0.0, 0.5),
                                  lower_stage="ground", lower_position=(0.0, 0.0, 0.0), stiffness=1e5)})
    with pytest.raises(iw.ModelError, match=r"springs\.under\.length.*compression of 49\.05 N"):
        iw.linearize(model)


def test_rotations_are_inverse_and_complex_safe():
    rng = np.random.default_rng(1)
    for v in rng.uniform(-0.85, 0.85, size=(20, 3)):     # the documented domain: |v| < pi/2
        np.testing.assert_allclose(rotation_vector(rotation(v)), v, atol=1e-13)
        r = rotation(v)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    # complex step through the series branch gives the exact derivative at zero
    h = 1e-30
    d = rotation(np.array([1j * h, 0.0, 0.0])).imag / h
    np.testing.assert_allclose(d, [[0, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_a_wire_of_e_and_r_follows_its_own_length():
    """A bob on one steel wire: the tension E A ln(L / L0) has the stiffness E A / L at
    the loaded length, so on the built hardware a wire cut 0.5 % shorter is stiffer, and
    a clamp moved 1 mm (the same wire) is not (it was: the stiffness used to be E A over
    the design distance between the clamps)."""
    e, r, m, drop = 2.0e11, 3e-4, 10.0, 0.5
    rigidity = e * np.pi * r ** 2

    def bounce(model):
        mech = iw.linearize(model)
        return mech.modes().frequency_hz[mech.modes().dominant.index("bob.z")]

    model = iw.Model(name="bob", gravity=G, stages={
        "frame": iw.Stage(fixed=True),
        "bob": iw.Stage(mass=m, inertia=(0.1, 0.1, 0.1), position=(0.0, 0.0, -drop))},
        springs={"wire": iw.Wire(upper_stage="frame", upper_position=(0.0, 0.0, 0.0), lower_stage="bob",
                                 lower_position=(0.0, 0.0, 0.0), youngs_modulus=e, radius=r)})
    built = iw.freeze_design(model)
    cut = built.get("springs.wire.length")
    assert cut == pytest.approx(drop * np.exp(-m * G / rigidity), rel=1e-12)
    assert bounce(built) == pytest.approx(np.sqrt(rigidity / drop / m) / (2 * np.pi), rel=1e-9)

    shorter = built.with_values({"springs.wire.length": 0.995 * cut})
    loaded = 0.995 * cut * np.exp(m * G / rigidity)
    assert bounce(shorter) == pytest.approx(np.sqrt(rigidity / loaded / m) / (2 * np.pi), rel=1e-9)
    assert bounce(shorter) / bounce(built) - 1 == pytest.approx(0.0025, rel=0.01)

    moved = built.with_values({"stages.bob.position.z": -drop - 1e-3})   # clamp 1 mm lower on the bob
    assert bounce(moved) == pytest.approx(bounce(built), rel=1e-9)
