"""An independent derivation: a double pendulum with pitch, by computer algebra.

Two stages hang from the ground by pairs of extensible wires that attach above and
below the centres of mass and off-centre along x, so the equilibrium is a tilted,
sagged configuration, not the design position. sympy writes the potential energy
V(q) (wire strain energy plus gravity) with the rotations as Z-Y-X Euler angles and
the kinetic energy T(q'), finds the equilibrium by its own Newton iteration on grad V,
and differentiates twice. At an equilibrium the Hessian of V is the stiffness matrix
in any coordinates, up to the Jacobian J between them (here: Euler-angle rates to the
world-frame angular velocity our small rotations use), so K_sympy = J' K J and
M_sympy = J' M J, term by term.
"""

import numpy as np
import pytest

import idworkbench as iw

sp = pytest.importorskip("sympy")

G = 9.81
STAGES = {  # mass (kg), principal moments (kg m^2), design COM (m)
    "upper": (3.0, (0.030, 0.012, 0.025), (0.0, 0.0, -0.40)),
    "lower": (5.0, (0.060, 0.020, 0.050), (0.0, 0.0, -0.75)),
}
K_WIRE = 4.0e4
# (upper body, point on it, lower body, point on it, zero-force length); points are
# in body frames relative to the COM, so they are the same numbers in both models.
# The lower wires hang off-centre along x, so both stages pitch by ~0.1 rad.
WIRES = [("ground", (0.0, 0.12, 0.0), "upper", (0.0, 0.10, 0.02), 0.3795),
         ("ground", (0.0, -0.12, 0.0), "upper", (0.0, -0.10, 0.02), 0.3795),
         ("upper", (0.004, 0.08, -0.01), "lower", (0.002, 0.07, 0.015), 0.3245),
         ("upper", (0.004, -0.08, -0.01), "lower", (0.002, -0.07, 0.015), 0.3245)]


def idworkbench_model():
    stages = {"ground": iw.Stage(fixed=True)}
    for name, (m, inertia, com) in STAGES.items():
        stages[name] = iw.Stage(mass=m, inertia=inertia, position=com)
    springs = {f"w{i}": iw.Wire(upper_stage=u, upper_position=pu, lower_stage=lo, lower_position=pl,
                                stiffness=K_WIRE, length=l0)
               for i, (u, pu, lo, pl, l0) in enumerate(WIRES)}
    return iw.Model(name="double", gravity=G, stages=stages, springs=springs)


def euler_rotation(phi, theta, psi):
    rx = sp.Matrix([[1, 0, 0], [0, sp.cos(phi), -sp.sin(phi)], [0, sp.sin(phi), sp.cos(phi)]])
    ry = sp.Matrix([[sp.cos(theta), 0, sp.sin(theta)], [0, 1, 0], [-sp.sin(theta), 0, sp.cos(theta)]])
    rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    return rz * ry * rx


def sympy_model():
    q = sp.symbols("x1 y1 z1 phi1 theta1 psi1 x2 y2 z2 phi2 theta2 psi2")
    pose = {"ground": (sp.zeros(3, 1), sp.eye(3))}
    for i, (name, (_, _, com)) in enumerate(STAGES.items()):
        c = q[6 * i: 6 * i + 6]
        pose[name] = (sp.Matrix(com) + sp.Matrix(c[:3]), euler_rotation(*c[3:]))

    def point(body, p):
        r, rot = pose[body]
        return r + rot * sp.Matrix(p)

    v = 0
    for u, pu, lo, pl, l0 in WIRES:
        d = point(lo, pl) - point(u, pu)
        v += K_WIRE / 2 * (sp.sqrt(d.dot(d)) - l0) ** 2
    for name, (m, _, _) in STAGES.items():
        v += m * G * pose[name][0][2]
    grad = sp.Matrix([v]).jacobian(q)
    hess = grad.jacobian(q)
    f_grad = sp.lambdify([q], grad, "numpy")
    f_hess = sp.lambdify([q], hess, "numpy", cse=True)   # cse: 2 s instead of 20 s
    x = np.zeros(12)
    for _ in range(50):                     # sympy's own Newton iteration on grad V = 0
        step = np.linalg.solve(f_hess(x), -np.ravel(f_grad(x)))
        x = x + step
        if np.max(np.abs(step)) < 1e-15:
            break
    assert np.max(np.abs(f_grad(x))) < 1e-9

    # Euler-angle rates -> world angular velocity: [w]x = R' R^T, at the equilibrium
    t = sp.symbols("t")
    angles = [sp.Function(n)(t) for n in ("a", "b", "c")]
    rot = euler_rotation(*angles)
    w = rot.diff(t) * rot.T
    omega = sp.Matrix([w[2, 1], w[0, 2], w[1, 0]])
    rates = [a.diff(t) for a in angles]
    jac = omega.jacobian(rates)
    jacobians = []
    for i in range(2):
        subs = dict(zip(angles, x[6 * i + 3: 6 * i + 6]))
        ji = np.array(jac.subs(subs).evalf(), dtype=float)
        jacobians.append(np.block([[np.eye(3), np.zeros((3, 3))], [np.zeros((3, 3)), ji]]))
    j = np.block([[jacobians[0], np.zeros((6, 6))], [np.zeros((6, 6)), jacobians[1]]])

    # Kinetic energy in the Euler coordinates: (1/2) qdot' M_q qdot
    mass = np.zeros((12, 12))
    for i, (m, inertia, _) in enumerate(STAGES.values()):
        rot_eq = np.array(euler_rotation(*x[6 * i + 3: 6 * i + 6]).evalf(), dtype=float)
        inertia_world = rot_eq @ np.diag(inertia) @ rot_eq.T
        jr = jacobians[i][3:, 3:]
        mass[6 * i: 6 * i + 3, 6 * i: 6 * i + 3] = m * np.eye(3)
        mass[6 * i + 3: 6 * i + 6, 6 * i + 3: 6 * i + 6] = jr.T @ inertia_world @ jr
    return x, np.array(f_hess(x), dtype=float), mass, j


@pytest.mark.slow       # 11 s; the slack-wire equilibrium below runs by default
def test_equilibrium_stiffness_and_mass_term_by_term():
    x, k_sym, m_sym, j = sympy_model()
    mech = iw.linearize(idworkbench_model())
    eq = mech.equilibrium
    assert eq.iterations >= 2                  # the stages did have to move
    print("equilibrium:", x, "\nNewton residuals:", eq.history)
    # the same equilibrium: COM positions and (to first order equal) rotations
    for i, name in enumerate(STAGES):
        d = eq.displacement[name]
        np.testing.assert_allclose(d[:3], x[6 * i: 6 * i + 3], atol=1e-12)
    assert abs(x[4]) > 1e-3 and abs(x[10]) > 1e-3    # both stages pitch noticeably

    k_ours = j.T @ mech.stiffness @ j
    m_ours = j.T @ mech.mass @ j
    scale = np.max(np.abs(k_sym))
    np.testing.assert_allclose(k_ours, k_sym, rtol=1e-8, atol=1e-10 * scale)
    # the inertia turns with the equilibrium tilt, known to ~1e-10 from both solvers
    np.testing.assert_allclose(m_ours, m_sym, rtol=1e-9, atol=1e-14)
    # the geometric (pendulum) terms are there: horizontal stiffness ~ tension / length
    assert 50 < k_sym[0, 0] < 1000


def test_equilibrium_from_slack_wires():
    """Upper wires cut 16 mm too long: slack at the design position, zero stiffness
    there. The stages must drop, tilt and re-tension every wire."""
    model = idworkbench_model().with_values({"springs.w0.length": 0.3965, "springs.w1.length": 0.3965}, recut=True)
    mech = iw.linearize(model)
    eq = mech.equilibrium
    assert eq.max_residual < 1e-10 * G * 8.0
    assert -0.02 < eq.displacement["upper"][2] < -0.015
    wires = mech.assembly
    tension = wires._wire_tension(eq.configuration)
    assert np.all(tension > 10.0)             # every wire is taut again
    assert eq.iterations <= 20, eq.history
