"""An independent triple pendulum: data the workbench did not make.

Three rigid bodies hang in a chain from the ground, each link four steel wires. Its
mechanics are written here from first principles and share no code with
idworkbench's assembly: the potential energy V(q) (wire strain energy E A (L ln(L/L0)
- L + L0), the law whose tension E A ln(L/L0) has the stiffness E A / L of the
reference suspension models, and gravity) in coordinates q = (COM displacement,
rotation vector) of each body; its gradient by complex steps; the equilibrium by
Newton's method; the stiffness by central differences of the exact gradient; the
kinetic energy with the rotation-vector Jacobian; structural loss as a complex
stiffness on the wires' axial terms (the workbench uses modal damping instead).

The same suspension is written as an idworkbench model by :func:`workbench_model`,
and :func:`measure` makes transfer functions from forces and torques on the top
mass to the motion of the top and bottom masses, with a hidden effect written in
this model's own terms (:class:`Truth`), at 1 % noise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

import idworkbench as iw
from idworkbench.data.measurement import TransferData

G = 9.81
E_STEEL = 2.0e11
BODIES = ("top", "mid", "bot")
DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
FLOOR = 1e-4


@dataclass(frozen=True)
class Truth:
    """The suspension as built: masses (kg), principal moments (kg m^2), COM offsets
    from each body's reference point (m, body frame), a roll of the principal axes
    (rad), and the wires (upper body or 'ground', point, lower body, point, radius,
    zero-force length or None for 'cut so the design is the equilibrium')."""

    mass: dict = field(default_factory=lambda: {"top": 12.0, "mid": 12.0, "bot": 16.0})
    inertia: dict = field(default_factory=lambda: {"top": (0.12, 0.08, 0.15), "mid": (0.12, 0.08, 0.15),
                                                   "bot": (0.10, 0.09, 0.09)})
    com: dict = field(default_factory=lambda: {b: (0.0, 0.0, 0.0) for b in BODIES})
    axes_roll: dict = field(default_factory=lambda: {b: 0.0 for b in BODIES})
    origin: dict = field(default_factory=lambda: {"top": (0.0, 0.0, -0.40), "mid": (0.0, 0.0, -0.75),
                                                  "bot": (0.0, 0.0, -1.10)})
    youngs: dict = field(default_factory=dict)        # wire index -> Young's modulus, default E_STEEL
    lengths: dict = field(default_factory=dict)       # wire index -> zero-force length (m)
    lower_dz: dict = field(default_factory=dict)      # wire index -> lower attachment moved up (m)
    upper_dx: dict = field(default_factory=dict)      # wire index -> upper attachment moved along x (m)
    loss: float = 1e-3
    rebalanced: bool = False      # wires re-cut for the changed geometry (else cut for the nominal)

    def wires(self) -> list[tuple]:
        """(upper, upper point, lower, lower point, radius) of the 12 wires; points
        relative to the bodies' reference points, 5 mm above and below the COMs."""
        out = []
        chain = [("ground", "top", 0.12, 0.10, 3.0e-4), ("top", "mid", 0.10, 0.09, 2.5e-4),
                 ("mid", "bot", 0.09, 0.08, 2.2e-4)]
        for upper, lower, y, x, r in chain:
            for sx in (1, -1):
                for sy in (1, -1):
                    pu = (sx * x, sy * y, 0.0 if upper == "ground" else -0.005)
                    pl = (sx * x, sy * y, 0.005)
                    out.append((upper, pu, lower, pl, r))
        return out


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=v.dtype)


def _series(t2, coefficients):
    return sum(c * t2 ** k for k, c in enumerate(coefficients))


# sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3 as power series in t^2: analytic, so
# that complex steps differentiate them exactly (rotations here stay below 0.2 rad)
_S1 = [1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800]
_S2 = [1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600]
_S3 = [1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800]


def rotation(phi):
    k, t2 = _skew(phi), phi @ phi
    return np.eye(3) + _series(t2, _S1) * k + _series(t2, _S2) * (k @ k)


def rate_jacobian(phi):
    """omega = J(phi) phi' (world frame) for the rotation vector phi."""
    k, t2 = _skew(phi), phi @ phi
    return np.eye(3) + _series(t2, _S2) * k + _series(t2, _S3) * (k @ k)


class Triple:
    """The mechanics of a :class:`Truth`."""

    def __init__(self, truth: Truth):
        """The wires are cut so that the nominal suspension (or, ``rebalanced``, the
        changed one) hangs at its design position; then the changes are made."""
        self.t = truth if truth.rebalanced else Truth()        # the nominal design
        self.wires = truth.wires()
        if truth.rebalanced:
            self._move_attachments(truth)
        self.rigidity = np.array([E_STEEL * np.pi * w[4] ** 2 for w in self.wires])
        self.length0 = np.array([self._wire_length(np.zeros(18), i) for i in range(len(self.wires))])
        cut = self._design_cut()
        self.t = truth
        if not truth.rebalanced:
            self._move_attachments(truth)
        self.rigidity = np.array([truth.youngs.get(i, E_STEEL) * np.pi * w[4] ** 2 for i, w in enumerate(self.wires)])
        self.length0 = np.array([truth.lengths.get(i, cut[i]) for i in range(len(self.wires))])

    def _move_attachments(self, truth: Truth) -> None:
        for i, dz in truth.lower_dz.items():
            u, pu, lo, pl, r = self.wires[i]
            self.wires[i] = (u, pu, lo, (pl[0], pl[1], pl[2] + dz), r)
        for i, dx in truth.upper_dx.items():
            u, pu, lo, pl, r = self.wires[i]
            self.wires[i] = (u, (pu[0] + dx, pu[1], pu[2]), lo, pl, r)

    # --- geometry ----------------------------------------------------------------------
    def _point(self, q, body, point):
        if body == "ground":
            return np.asarray(point, dtype=float)
        b = BODIES.index(body)
        origin = np.asarray(self.t.origin[body], float)
        com = np.asarray(self.t.com[body], float)
        return origin + com + q[6 * b:6 * b + 3] + rotation(q[6 * b + 3:6 * b + 6]) @ (np.asarray(point) - com)

    def _wire_length(self, q, i):
        u, pu, lo, pl, _ = self.wires[i]
        d = self._point(q, lo, pl) - self._point(q, u, pu)
        return np.sqrt(d @ d)

    def energy(self, q):
        v = 0.0
        for i in range(len(self.wires)):
            length, l0 = self._wire_length(q, i), self.length0[i]
            v = v + self.rigidity[i] * (length * np.log(length / l0) - length + l0)
        for b, body in enumerate(BODIES):
            z = self.t.origin[body][2] + self.t.com[body][2] + q[6 * b + 2]
            v = v + self.t.mass[body] * G * z
        return v

    def gradient(self, q, function=None):
        function = function or self.energy
        h = 1e-30
        return np.array([function(q + 1j * h * e).imag / h for e in np.eye(len(q))])

    def _design_cut(self):
        """Zero-force lengths that make the design position the equilibrium: the
        tensions from the static balance of each body (a least-squares solve over
        the wires, which is exact for these symmetric links)."""
        q = np.zeros(18)
        patterns = np.array([self.gradient(q, lambda x, i=i: self._wire_length(x, i)) for i in range(len(self.wires))])
        gravity = np.zeros(18)
        for b, body in enumerate(BODIES):
            gravity[6 * b + 2] = self.t.mass[body] * G
        tension, *_ = np.linalg.lstsq(patterns.T, -gravity, rcond=None)
        return self.length0 * np.exp(-tension / self.rigidity)

    # --- equilibrium and linear dynamics --------------------------------------------
    def equilibrium(self):
        q = np.zeros(18)
        for _ in range(50):
            g = self.gradient(q)
            k = self.stiffness(q)
            step = np.linalg.solve(k, -g)
            q = q + step
            if np.max(np.abs(step)) < 1e-13:
                break
        return q

    def stiffness(self, q, delta=1e-6):
        cols = [(self.gradient(q + delta * e) - self.gradient(q - delta * e)) / (2 * delta) for e in np.eye(len(q))]
        k = np.array(cols).T
        return 0.5 * (k + k.T)

    def linear(self):
        """(M, K complex, force-to-q, q-to-outputs) at equilibrium, in the workbench's
        coordinates: COM displacement and world-frame rotation angles."""
        q = self.equilibrium()
        k = self.stiffness(q)
        lossy = np.zeros_like(k)
        for i in range(len(self.wires)):
            g = self.gradient(q, lambda x, i=i: self._wire_length(x, i))
            lossy += self.rigidity[i] / self._wire_length(q, i) * np.outer(g, g)
        jac = np.eye(18)
        mass = np.zeros((18, 18))
        for b, body in enumerate(BODIES):
            phi = q[6 * b + 3:6 * b + 6]
            j = rate_jacobian(phi)
            jac[6 * b + 3:6 * b + 6, 6 * b + 3:6 * b + 6] = j
            roll = self.t.axes_roll[body]
            axes = rotation(np.array([roll, 0.0, 0.0]))
            inertia = rotation(phi) @ axes @ np.diag(self.t.inertia[body]) @ axes.T @ rotation(phi).T
            mass[6 * b:6 * b + 3, 6 * b:6 * b + 3] = self.t.mass[body] * np.eye(3)
            mass[6 * b + 3:6 * b + 6, 6 * b + 3:6 * b + 6] = j.T @ inertia @ j
        # generalized forces of world forces and torques at the COMs: J' for torques
        return mass, k + 1j * self.t.loss * lossy, jac.T, jac


def workbench_model() -> iw.Model:
    """The same suspension, as a scientist would write it for the workbench (design
    lengths: the stages hang at their design positions)."""
    t = Truth()
    stages = {"ground": iw.Stage(fixed=True)}
    for body in BODIES:
        stages[body] = iw.Stage(mass=t.mass[body], inertia=t.inertia[body], position=t.origin[body])
    springs = {}
    for i, (u, pu, lo, pl, r) in enumerate(t.wires()):
        link = {"ground": "w1", "top": "w2", "mid": "w3"}[u]
        springs[f"{link}_{i % 4}"] = iw.Wire(upper_stage=u, upper_position=pu, lower_stage=lo, lower_position=pl,
                                            youngs_modulus=E_STEEL, radius=r, loss_angle=t.loss)
    return iw.Model(name="triple", gravity=G, stages=stages, springs=springs)


def measure(truth: Truth, seed: int, freqs_hz=None, noise: float = 0.01) -> TransferData:
    """Forces and torques on the top mass to the motion of top and bottom, 1 % noise
    above a floor."""
    f = np.geomspace(0.2, 30.0, 300) if freqs_hz is None else np.asarray(freqs_hz)
    mass, k, force_map, out_map = Triple(truth).linear()
    inputs = [f"top_{d}_force" for d in DOFS]
    outputs = [f"{b}_{d}" for b in ("top", "bot") for d in DOFS]
    rows = [6 * BODIES.index(b) + DOFS.index(d) for b in ("top", "bot") for d in DOFS]
    h = np.empty((len(f), len(outputs), len(inputs)), dtype=complex)
    for n, fi in enumerate(f):
        w = 2 * np.pi * fi
        x = np.linalg.solve(-w ** 2 * mass + k, force_map[:, :6])
        h[n] = (out_map @ x)[rows]
    # 1 % of each value plus a floor at 1e-4 of the channel's largest value (a
    # sensor's dynamic range); each of the real and imaginary parts has that sigma,
    # the workbench's convention. Below the floor are the tiny differences of modes
    # in weak cross-couplings, where how the wires' loss is modelled decides. A
    # channel 1e-6 below the largest response to its drive (couplings that vanish by
    # symmetry, here 1e-17 by rounding) is not measured.
    peak = np.max(np.abs(h), axis=0)
    sigma_abs = noise * np.abs(h) + FLOOR * peak[None]
    rng = np.random.default_rng(seed)
    noisy = h + sigma_abs * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = sigma_abs / np.abs(noisy)
    sigma[:, peak < 1e-6 * np.max(peak, axis=0, keepdims=True)] = np.inf
    return TransferData(f, noisy, outputs, inputs, sigma,
                        metadata={"source": f"independent triple, seed {seed}"})


def with_truth(**changes) -> Truth:
    return dataclasses.replace(Truth(), **changes)
