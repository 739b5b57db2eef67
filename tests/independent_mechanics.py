"""Independent mechanics of a chain of rigid bodies on wires and blades.

Data the workbench did not make: the suspensions of tests/independent_triple.py and
tests/independent_quad.py are written in these terms and share no code with
idworkbench's assembly. The potential energy V(q) is written from first principles in
coordinates q = (COM displacement, rotation vector) of each body, then one coordinate
per blade (its tip's travel along the z axis of the body it is clamped to):

- a wire stores E A (L ln(L/L0) - L + L0), the law whose tension E A ln(L/L0) has the
  stiffness E A / L of the reference suspension models;
- a blade stores k (s - s_free)^2 / 2, s_free being the travel of its unloaded tip;
- gravity m g z for each body.

Its gradient is taken by complex steps, the equilibrium by Newton's method, the
stiffness by central differences of the exact gradient, the kinetic energy with the
rotation-vector Jacobian (the tips are massless), and structural loss as a complex
stiffness on the wires' axial terms and the blades (the workbench damps modes
instead).

The wires and blades are made for a design (:attr:`Truth.design`): wires cut and
blades shaped so that the design hangs at its design position. A truth then differs
from its design as built (a heavier stage sags, a softer blade's tip drops), or, with
``rebalanced``, as a design of its own (wires re-cut and blades re-shaped for it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from idworkbench.data.measurement import TransferData

G = 9.81
DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


class Wire(NamedTuple):
    """A wire from ``upper`` (a body, "ground" or a blade's name: its tip) to the
    body ``lower``; points in the holder's frame relative to its reference point (m)."""
    upper: str
    upper_point: tuple
    lower: str
    lower_point: tuple
    radius: float
    youngs: float


@dataclass(frozen=True)
class Truth:
    """A suspension as built: masses (kg), principal moments (kg m^2), COM offsets from
    each body's reference point (m, body frame), a roll of the principal axes (rad),
    reference points (m), wires, blades (name -> (body or "ground", stiffness N/m)),
    and its changes from the design, each by wire index or blade name."""

    bodies: tuple
    mass: dict
    inertia: dict
    com: dict
    axes_roll: dict
    origin: dict
    wires: tuple
    blades: dict = field(default_factory=dict)
    youngs: dict = field(default_factory=dict)        # wire -> Young's modulus (Pa)
    lengths: dict = field(default_factory=dict)       # wire -> zero-force length (m)
    lower_dz: dict = field(default_factory=dict)      # wire -> lower attachment moved up (m)
    upper_dx: dict = field(default_factory=dict)      # wire -> upper attachment moved along x (m)
    blade_stiffness: dict = field(default_factory=dict)   # blade -> stiffness (N/m)
    loss: float = 1e-3
    rebalanced: bool = False      # wires re-cut and blades re-shaped for this truth
    design: Truth | None = None   # what the wires and blades were made for (None: this)


def changed(base: Truth, **changes) -> Truth:
    """``base`` with ``changes``, built with the wires and blades made for ``base``."""
    return dataclasses.replace(base, design=base, **changes)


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


def _rotate(phi, v):
    """rotation(phi) @ v for a batch of rotation vectors phi (3, B) and one vector v
    (3,) or one per state (3, B): Rodrigues' formula with cross products."""
    v = np.asarray(v)
    v = np.broadcast_to(v[:, None] if v.ndim == 1 else v, phi.shape)
    t2 = np.sum(phi * phi, axis=0)
    once = np.cross(phi, v, axis=0)
    return v + _series(t2, _S1) * once + _series(t2, _S2) * np.cross(phi, once, axis=0)


def rate_jacobian(phi):
    """omega = J(phi) phi' (world frame) for the rotation vector phi."""
    k, t2 = _skew(phi), phi @ phi
    return np.eye(3) + _series(t2, _S2) * k + _series(t2, _S3) * (k @ k)


class Suspension:
    """The mechanics of a :class:`Truth`."""

    def __init__(self, truth: Truth):
        design = truth if truth.rebalanced or truth.design is None else truth.design
        self.blade_names = list(truth.blades)
        self.n = 6 * len(truth.bodies) + len(self.blade_names)
        self.free = np.zeros(len(self.blade_names))
        self._take(design, lengths=None)
        self.length0 = np.array([self._wire_length(np.zeros(self.n), i)[0] for i in range(len(self.wires))])
        cut, self.free = self._design_cut()
        self._take(truth, lengths=cut)

    def _take(self, t: Truth, lengths) -> None:
        self.t = t
        self.wires = list(t.wires)
        for i, dz in t.lower_dz.items():
            w = self.wires[i]
            self.wires[i] = w._replace(lower_point=(w.lower_point[0], w.lower_point[1], w.lower_point[2] + dz))
        for i, dx in t.upper_dx.items():
            w = self.wires[i]
            self.wires[i] = w._replace(upper_point=(w.upper_point[0] + dx, w.upper_point[1], w.upper_point[2]))
        self.rigidity = np.array([t.youngs.get(i, w.youngs) * np.pi * w.radius ** 2 for i, w in enumerate(self.wires)])
        self.blade_k = np.array([t.blade_stiffness.get(b, t.blades[b][1]) for b in self.blade_names])
        if lengths is not None:
            self.length0 = np.array([t.lengths.get(i, lengths[i]) for i in range(len(self.wires))])

    # --- geometry: q is one state (n,) or a batch of states (n, B) ---------------------
    def _point(self, q, holder, point):
        point = np.asarray(point, dtype=float)[:, None]
        if holder in self.t.blades:
            s = q[6 * len(self.t.bodies) + self.blade_names.index(holder)]
            holder = self.t.blades[holder][0]
            point = point + s[None] * np.array([0.0, 0.0, 1.0])[:, None]
        if holder == "ground":
            return point
        b = self.t.bodies.index(holder)
        origin = np.asarray(self.t.origin[holder], float)[:, None]
        com = np.asarray(self.t.com[holder], float)[:, None]
        # a point on a blade's tip moves with the state: one point per state
        moved = (point - com)[:, 0] if point.shape[1] == 1 else point - com
        return origin + com + q[6 * b:6 * b + 3] + _rotate(q[6 * b + 3:6 * b + 6], moved)

    def _wire_length(self, q, i):
        q = q.reshape(self.n, -1)
        w = self.wires[i]
        d = self._point(q, w.lower, w.lower_point) - self._point(q, w.upper, w.upper_point)
        return np.sqrt(np.sum(d * d, axis=0))

    def energy(self, q):
        """The potential energy (J) of each state."""
        q = q.reshape(self.n, -1)
        v = 0.0
        for i in range(len(self.wires)):
            length, l0 = self._wire_length(q, i), self.length0[i]
            v = v + self.rigidity[i] * (length * np.log(length / l0) - length + l0)
        tips = q[6 * len(self.t.bodies):]
        v = v + 0.5 * np.sum(self.blade_k[:, None] * (tips - self.free[:, None]) ** 2, axis=0)
        for b, body in enumerate(self.t.bodies):
            z = self.t.origin[body][2] + self.t.com[body][2] + q[6 * b + 2]
            v = v + self.t.mass[body] * G * z
        return v

    def gradient(self, q, function=None):
        """The gradient of ``function`` (default the energy) at each state, by complex
        steps: (n,) for one state, (n, B) for a batch."""
        function = function or self.energy
        h = 1e-30
        q = np.asarray(q)
        batch = q.reshape(self.n, -1)
        steps = batch[:, None, :] + 1j * h * np.eye(self.n)[:, :, None]     # (n, n, B)
        g = function(steps.reshape(self.n, -1)).imag.reshape(self.n, -1) / h
        return g[:, 0] if q.ndim == 1 else g

    def _design_cut(self):
        """Zero-force lengths and unloaded blade tips that make the design position the
        equilibrium: the tensions from the static balance of each body with the blades
        held (a least-squares solve over the wires, exact for these symmetric links),
        then each tip's balance."""
        q = np.zeros(self.n)
        nb = 6 * len(self.t.bodies)
        patterns = np.array([self.gradient(q, lambda x, i=i: self._wire_length(x, i)) for i in range(len(self.wires))])
        gravity = np.zeros(nb)
        for b, body in enumerate(self.t.bodies):
            gravity[6 * b + 2] = self.t.mass[body] * G
        tension, *_ = np.linalg.lstsq(patterns[:, :nb].T, -gravity, rcond=None)
        free = patterns[:, nb:].T @ tension / self.blade_k
        return self.length0 * np.exp(-tension / self.rigidity), free

    # --- equilibrium and linear dynamics --------------------------------------------
    def equilibrium(self):
        """Newton's method from the design position."""
        q = np.zeros(self.n)
        for _ in range(50):
            step = np.linalg.solve(self.stiffness(q), -self.gradient(q))
            q = q + step
            if np.max(np.abs(step)) < 1e-13:
                return q
        raise RuntimeError("the independent suspension found no equilibrium")

    def stiffness(self, q, delta=1e-4):
        """Central differences of the exact gradient at steps delta and 2 delta,
        extrapolated (Richardson): the truncation error falls as delta^4 and keeps the
        design's symmetries, and the rounding error, which does not, stays at
        eps |gradient| / delta (a step of 1e-6 made couplings that vanish by symmetry
        6e-6 of the largest response)."""
        def central(h):
            e = np.eye(len(q))
            g = self.gradient(np.concatenate([q[:, None] + h * e, q[:, None] - h * e], axis=1))
            return (g[:, :len(q)] - g[:, len(q):]) / (2 * h)
        k = (4 * central(delta) - central(2 * delta)) / 3
        return 0.5 * (k + k.T)

    def linear(self):
        """(M, K complex, force-to-q, q-to-outputs) at equilibrium, in the workbench's
        coordinates: COM displacement and world-frame rotation angles; the blade tips
        last, massless."""
        q = self.equilibrium()
        k = self.stiffness(q)
        lossy = np.zeros_like(k)
        for i in range(len(self.wires)):
            g = self.gradient(q, lambda x, i=i: self._wire_length(x, i))
            lossy += self.rigidity[i] / self._wire_length(q, i)[0] * np.outer(g, g)
        nb = 6 * len(self.t.bodies)
        lossy[nb:, nb:] += np.diag(self.blade_k)
        jac = np.eye(self.n)
        mass = np.zeros((self.n, self.n))
        for b, body in enumerate(self.t.bodies):
            phi = q[6 * b + 3:6 * b + 6]
            j = rate_jacobian(phi)
            jac[6 * b + 3:6 * b + 6, 6 * b + 3:6 * b + 6] = j
            axes = rotation(np.array([self.t.axes_roll[body], 0.0, 0.0]))
            inertia = rotation(phi) @ axes @ np.diag(self.t.inertia[body]) @ axes.T @ rotation(phi).T
            mass[6 * b:6 * b + 3, 6 * b:6 * b + 3] = self.t.mass[body] * np.eye(3)
            mass[6 * b + 3:6 * b + 6, 6 * b + 3:6 * b + 6] = j.T @ inertia @ j
        # generalized forces of world forces and torques at the COMs: J' for torques
        return mass, k + 1j * self.t.loss * lossy, jac.T, jac

    def frequencies_hz(self):
        """The lossless modes (Hz), the massless tips condensed out."""
        import scipy.linalg
        mass, k, _, _ = self.linear()
        nb = 6 * len(self.t.bodies)
        k = k.real
        kc = k[:nb, :nb] - k[:nb, nb:] @ np.linalg.solve(k[nb:, nb:], k[nb:, :nb]) if nb < self.n else k
        return np.sort(np.sqrt(np.abs(scipy.linalg.eigvals(kc, mass[:nb, :nb]).real)) / (2 * np.pi))


def design_lengths(truth: Truth) -> np.ndarray:
    """The zero-force lengths the wires of ``truth``'s design are cut to (m)."""
    return Suspension(truth.design or truth).length0


def responses(truth: Truth, freqs_hz, outputs: list[str]) -> np.ndarray:
    """Forces and torques on the first body to the motions ``outputs`` ("body_dof"),
    [f, out, in] (m/N, rad/N, m/(N m), rad/(N m))."""
    mass, k, force_map, out_map = Suspension(truth).linear()
    rows = [6 * truth.bodies.index(o.rsplit("_", 1)[0]) + DOFS.index(o.rsplit("_", 1)[1]) for o in outputs]
    h = np.empty((len(freqs_hz), len(outputs), 6), dtype=complex)
    for n, fi in enumerate(freqs_hz):
        w = 2 * np.pi * fi
        x = np.linalg.solve(-w ** 2 * mass + k, force_map[:, :6])
        h[n] = (out_map @ x)[rows]
    return h


def measure(truth: Truth, seed: int, freqs_hz, outputs: list[str], source: str, noise: float = 0.01,
            floor: float = 1e-4) -> TransferData:
    """:func:`responses` with ``noise`` of each value plus a floor at ``floor`` of the
    channel's largest value (a sensor's dynamic range); each of the real and imaginary
    parts has that sigma, the workbench's convention. Below the floor are the tiny
    differences of modes in weak cross-couplings, where how the wires' loss is modelled
    decides. A channel 1e-6 below the largest response to its drive (couplings that
    vanish by symmetry, here 1e-17 by rounding) is not measured."""
    f = np.asarray(freqs_hz, dtype=float)
    h = responses(truth, f, outputs)
    peak = np.max(np.abs(h), axis=0)
    sigma_abs = noise * np.abs(h) + floor * peak[None]
    rng = np.random.default_rng(seed)
    noisy = h + sigma_abs * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = sigma_abs / np.abs(noisy)
    sigma[:, peak < 1e-6 * np.max(peak, axis=0, keepdims=True)] = np.inf
    inputs = [f"{truth.bodies[0]}_{d}_force" for d in DOFS]
    return TransferData(f, noisy, list(outputs), inputs, sigma, metadata={"source": f"{source}, seed {seed}"})
