"""The mechanical system as arrays, and the generalized forces in any configuration.

A configuration places every body (its centre-of-mass position ``r`` and rotation ``R``
from body to world axes) and every blade tip (its displacement ``s`` along its
direction). The generalized coordinates are, per body, the COM translation along the
world axes and a small rotation about the world axes at the COM (x, y, z, roll, pitch,
yaw), then one coordinate per blade tip. Generalized forces follow by virtual work:
a force f at a point x of body b gives (f, (x - r_b) x f) on b, and f . d on the tip
that carries the point, where d is the tip's direction in the world.

All functions accept leading batch dimensions and complex values, so that the
stiffness can be found by complex-step perturbation (:mod:`idworkbench.physics.equilibrium`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import require
from ..model.elements import DESIGN, DOF6, Blade, GeneralSpring, Wire
from ..model.model import Model, Numbers
from .rotations import rotation, rotation_vector


@dataclass(frozen=True)
class Configuration:
    """Positions of all bodies and blade tips; arrays may carry leading batch axes."""

    r: np.ndarray   # (..., nbody, 3) centre-of-mass positions, m
    R: np.ndarray   # (..., nbody, 3, 3) body-to-world rotations
    s: np.ndarray   # (..., nblade) blade-tip displacements along their directions, m

    def moved(self, dq: np.ndarray, nbody: int) -> Configuration:
        """The configuration after a small step ``dq`` in the generalized coordinates."""
        body = dq[..., :6 * nbody].reshape(dq.shape[:-1] + (nbody, 6))
        return Configuration(self.r + body[..., :3], rotation(body[..., 3:]) @ self.R,
                             self.s + dq[..., 6 * nbody:])


@dataclass(frozen=True)
class Ends:
    """One end of each spring of a kind: the body, the point on it, and the blade tip."""

    body: np.ndarray    # (n,) body index
    point: np.ndarray   # (n, 3) attachment point relative to the body's COM, body frame, m
    blade: np.ndarray   # (n,) blade index, -1 where the end is on the body itself


@dataclass(frozen=True)
class WireSet:
    names: list[str]
    upper: Ends
    lower: Ends
    stiffness: np.ndarray     # (n,) axial stiffness, N/m
    length: np.ndarray        # (n,) zero-force length, m
    damping: np.ndarray       # (n,) N s/m
    loss_angle: np.ndarray    # (n,) rad
    rigidity: np.ndarray      # (n,) E A (N) of a wire given by E and r; nan where stiffness is given


@dataclass(frozen=True)
class BladeSet:
    names: list[str]
    body: np.ndarray          # (n,) holder body index
    direction: np.ndarray     # (n, 3) unit vector, holder body frame
    stiffness: np.ndarray     # (n,) N/m
    preload: np.ndarray       # (n,) N along direction at s = 0
    damping: np.ndarray
    loss_angle: np.ndarray


@dataclass(frozen=True)
class GeneralSet:
    names: list[str]
    upper: Ends
    lower: Ends
    axes: np.ndarray          # (n, 3, 3) local frame axes (columns) in the upper body frame
    offset: np.ndarray        # (n, 3) design vector from upper to lower point, upper body frame
    stiffness: np.ndarray     # (n, 6, 6)
    damping: np.ndarray       # (n, 6, 6)
    preload: np.ndarray       # (n, 6) wrench on the lower stage, local frame
    loss_angle: np.ndarray


@dataclass(frozen=True)
class Assembly:
    """The numbers the physics needs, in arrays; built from a model by :func:`assemble`."""

    body_names: list[str]
    fixed: np.ndarray         # (nbody,) bool
    mass: np.ndarray          # (nbody,) kg
    inertia: np.ndarray       # (nbody, 3, 3) inertia tensor about the COM, body frame, kg m^2
    design_com: np.ndarray    # (nbody, 3) COM position at the design position, world, m
    gravity: float
    wires: WireSet
    blades: BladeSet
    generals: GeneralSet
    design_preloads: dict[str, float]   # the values chosen for 'design', by address

    @property
    def nbody(self) -> int:
        return len(self.body_names)

    @property
    def ndof(self) -> int:
        return 6 * self.nbody + len(self.blades.names)

    @property
    def dof_names(self) -> list[str]:
        return ([f"{b}.{d}" for b in self.body_names for d in DOF6]
                + [f"{b}.tip" for b in self.blades.names])

    def dof_kinds(self) -> np.ndarray:
        """Per generalized coordinate: 'free', 'fixed' or 'tip'."""
        body = np.repeat(np.where(self.fixed, "fixed", "free"), 6)
        return np.concatenate([body, np.full(len(self.blades.names), "tip")])

    def design_configuration(self) -> Configuration:
        return Configuration(self.design_com.copy(), np.tile(np.eye(3), (self.nbody, 1, 1)),
                             np.zeros(len(self.blades.names)))

    # --- generalized forces ----------------------------------------------------------
    def forces(self, c: Configuration, *, gravity: bool = True, taut: bool = False) -> np.ndarray:
        """Generalized forces on all coordinates, shape (..., ndof): N, N m, N on tips.

        ``taut`` keeps a slack wire's axial stiffness in the derivative (the imaginary
        part of a complex step) while its force stays zero: the Newton step then pulls
        slack wires in instead of seeing no stiffness at all."""
        q_body, q_tip = self._empty(c)
        if len(self.wires.names):
            self._add_wire_forces(c, self._wire_tension(c, taut), q_body, q_tip)
        if len(self.generals.names):
            self._add_general_forces(c, self._general_wrench(c), q_body, q_tip)
        q_tip[:-1] += np.moveaxis(self.blades.preload - self.blades.stiffness * c.s, -1, 0)
        if gravity:
            weight = self.mass[~self.fixed] * self.gravity
            q_body[~self.fixed, ..., 2] -= weight.reshape((-1,) + (1,) * (q_body.ndim - 2))
        return self._pack(q_body, q_tip)

    def energy(self, c: Configuration) -> np.ndarray:
        """Potential energy (J): strain of wires, blades and general springs, and gravity.
        The forces are minus its gradient (for general springs to first order in their
        rotation); the equilibrium search uses it to judge its steps."""
        _, _, _, length = self._wire_geometry(c)
        w = self.wires
        stretch = np.maximum(length - w.length, 0.0)
        strained = np.maximum(length, w.length)
        wires = np.sum(np.where(np.isnan(w.rigidity), 0.5 * w.stiffness * stretch ** 2,
                                np.nan_to_num(w.rigidity) * (strained * np.log(strained / w.length) - stretch)),
                       axis=-1)
        blades = np.sum(0.5 * self.blades.stiffness * c.s ** 2 - self.blades.preload * c.s, axis=-1)
        _, _, motion = self._general_geometry(c)
        g = self.generals
        generals = np.sum(0.5 * np.einsum("...ni,nij,...nj->...n", motion, g.stiffness, motion)
                          - np.sum(g.preload * motion, axis=-1), axis=-1)
        height = np.sum(self.mass[~self.fixed] * c.r[..., ~self.fixed, 2], axis=-1)
        return wires + blades + generals + self.gravity * height

    def wire_patterns(self, c: Configuration) -> np.ndarray:
        """Generalized forces of unit tension in each wire, shape (nwire, ndof)."""
        n = len(self.wires.names)
        q_body, q_tip = self._empty(c, (n,))
        self._add_wire_forces(c, np.eye(n), q_body, q_tip)
        return self._pack(q_body, q_tip)

    def general_patterns(self, c: Configuration) -> np.ndarray:
        """Generalized forces of a unit wrench component in each general spring,
        shape (ngeneral, 6, ndof); also the map from coordinates to the springs' local
        relative motion (its transpose, by virtual work)."""
        n = len(self.generals.names)
        unit = np.eye(6 * n).reshape(6 * n, n, 6)
        q_body, q_tip = self._empty(c, (6 * n,))
        self._add_general_forces(c, unit, q_body, q_tip)
        return self._pack(q_body, q_tip).reshape(n, 6, self.ndof)

    def point_pattern(self, c: Configuration, body: int, point: np.ndarray, direction: np.ndarray,
                      rotation: bool = False) -> np.ndarray:
        """Generalized force of a unit force along ``direction`` (world) at ``point`` of
        ``body`` (body frame, from the COM), or of a unit moment about it. By virtual
        work it is also the first-order motion of that point along direction (or the
        rotation about it) per unit of each coordinate."""
        pattern = np.zeros(self.ndof)
        if rotation:
            pattern[6 * body + 3: 6 * body + 6] = direction
        else:
            pattern[6 * body: 6 * body + 3] = direction
            pattern[6 * body + 3: 6 * body + 6] = np.cross(c.R[body] @ point, direction)
        return pattern

    def tip_directions(self, c: Configuration) -> np.ndarray:
        return np.einsum("...bij,bj->...bi", c.R[..., self.blades.body, :, :], self.blades.direction)

    def _empty(self, c: Configuration, extra: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
        batch = extra + c.r.shape[:-2]
        dtype = np.result_type(c.r, c.R, c.s)
        # Scattered axes first, so np.add.at can accumulate over any batch shape.
        return (np.zeros((self.nbody,) + batch + (6,), dtype),
                np.zeros((len(self.blades.names) + 1,) + batch, dtype))

    def _pack(self, q_body: np.ndarray, q_tip: np.ndarray) -> np.ndarray:
        body = np.moveaxis(q_body, 0, -2)
        body = body.reshape(body.shape[:-2] + (6 * self.nbody,))
        return np.concatenate([body, np.moveaxis(q_tip[:-1], 0, -1)], axis=-1)

    def _end_position(self, c: Configuration, ends: Ends) -> np.ndarray:
        """World positions of spring ends, (..., n, 3). A tip-less end uses the zero slot."""
        s = np.concatenate([c.s, np.zeros(c.s.shape[:-1] + (1,))], axis=-1)[..., ends.blade]
        d = np.concatenate([self.blades.direction, np.zeros((1, 3))])[ends.blade]
        local = ends.point + s[..., None] * d
        return c.r[..., ends.body, :] + np.einsum("...nij,...nj->...ni", c.R[..., ends.body, :, :], local)

    def _add_point_force(self, c: Configuration, ends: Ends, x: np.ndarray, f: np.ndarray,
                         q_body: np.ndarray, q_tip: np.ndarray) -> None:
        """Add the generalized forces of forces f (..., n, 3) at points x of the ends."""
        lever = x - c.r[..., ends.body, :]
        torque = np.cross(lever, f)
        np.add.at(q_body, ends.body, np.moveaxis(np.concatenate([f, torque], -1), -2, 0))
        dirs = np.concatenate([self.tip_directions(c), np.zeros(c.r.shape[:-2] + (1, 3))], axis=-2)
        along = np.sum(f * dirs[..., ends.blade, :], axis=-1)
        np.add.at(q_tip, ends.blade, np.moveaxis(along, -1, 0))

    def _add_moment(self, ends: Ends, m: np.ndarray, q_body: np.ndarray) -> None:
        zeros = np.zeros_like(m)
        np.add.at(q_body, ends.body, np.moveaxis(np.concatenate([zeros, m], -1), -2, 0))

    # --- wires -----------------------------------------------------------------------
    def _wire_geometry(self, c: Configuration):
        xu = self._end_position(c, self.wires.upper)
        xl = self._end_position(c, self.wires.lower)
        d = xl - xu
        length = np.sqrt(np.sum(d * d, axis=-1))
        return xu, xl, d / length[..., None], length

    def _wire_tension(self, c: Configuration, taut: bool = False) -> np.ndarray:
        _, _, _, length = self._wire_geometry(c)
        w = self.wires
        # A wire of E and r: E A ln(L / L0), Hooke's law in true strain, whose tangent
        # E A / L is the reference models' E A over the loaded length, and which follows
        # the wire's own zero-force length L0 wherever its ends are.
        tension = np.where(np.isnan(w.rigidity), w.stiffness * (length - w.length),
                           np.nan_to_num(w.rigidity) * np.log(length / w.length))
        slack = 1j * tension.imag if taut else 0.0
        return np.where(tension.real > 0, tension, slack)   # tension only

    def _add_wire_forces(self, c, tension, q_body, q_tip) -> None:
        xu, xl, n, _ = self._wire_geometry(c)
        pull = tension[..., None] * n        # force on the upper end; the lower end gets -pull
        self._add_point_force(c, self.wires.upper, xu, pull, q_body, q_tip)
        self._add_point_force(c, self.wires.lower, xl, -pull, q_body, q_tip)

    # --- general springs -----------------------------------------------------------
    def _general_geometry(self, c: Configuration):
        g = self.generals
        xu = self._end_position(c, g.upper)
        xl = self._end_position(c, g.lower)
        ru = c.R[..., g.upper.body, :, :]
        w = ru @ g.axes                                      # local axes in the world
        rel = np.einsum("...nji,...nj->...ni", ru, xl - xu) - g.offset
        translation = np.einsum("nji,...nj->...ni", g.axes, rel)
        relative = np.swapaxes(w, -1, -2) @ c.R[..., g.lower.body, :, :] @ g.axes
        return xl, w, np.concatenate([translation, rotation_vector(relative)], -1)

    def _general_wrench(self, c: Configuration) -> np.ndarray:
        _, _, motion = self._general_geometry(c)
        return self.generals.preload - np.einsum("nij,...nj->...ni", self.generals.stiffness, motion)

    def _add_general_forces(self, c, wrench, q_body, q_tip) -> None:
        g = self.generals
        xl, w, _ = self._general_geometry(c)
        f = np.einsum("...nij,...nj->...ni", w, wrench[..., :3])
        m = np.einsum("...nij,...nj->...ni", w, wrench[..., 3:])
        # The spring is massless: the upper stage takes the opposite force at the same point.
        self._add_point_force(c, g.lower, xl, f, q_body, q_tip)
        self._add_point_force(c, g.upper, xl, -f, q_body, q_tip)
        self._add_moment(g.lower, m, q_body)
        self._add_moment(g.upper, -m, q_body)

    # --- linear terms ----------------------------------------------------------------
    def elastic_and_damping(self, c: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """The lossy (elastic) stiffness sum(loss_angle * K_elastic) and the viscous
        damping matrix, both (ndof, ndof), at configuration c. The geometric stiffness
        of the static loads is lossless, so it is not in the first."""
        gw = self.wire_patterns(c)
        gg = self.general_patterns(c)
        tip = np.zeros((len(self.blades.names), self.ndof))
        tip[np.arange(len(self.blades.names)), 6 * self.nbody + np.arange(len(self.blades.names))] = 1.0
        w, b, g = self.wires, self.blades, self.generals

        def total(wire_coef, blade_coef, general_matrix):
            return (np.einsum("n,ni,nj->ij", wire_coef, gw, gw)
                    + np.einsum("n,ni,nj->ij", blade_coef, tip, tip)
                    + np.einsum("nai,nab,nbj->ij", gg, general_matrix, gg))

        axial = np.where(np.isnan(w.rigidity), w.stiffness, np.nan_to_num(w.rigidity) / self._wire_geometry(c)[3])
        loss = total(w.loss_angle * axial, b.loss_angle * b.stiffness,
                     g.loss_angle[:, None, None] * g.stiffness)
        return loss, total(w.damping, b.damping, g.damping)


# ---------------------------------------------------------------------------------------
def assemble(model: Model | Numbers) -> Assembly:
    """Arrays of a model, with every 'design' preload solved so that the design
    position is in static equilibrium (least-squares, minimum-norm loads)."""
    numbers = model.evaluate() if isinstance(model, Model) else model
    base = _assemble(numbers)
    return _solve_design_preloads(numbers, base)


def transducer_patterns(numbers: Numbers, a: Assembly, c: Configuration) -> dict[str, np.ndarray]:
    """For each sensor and actuator, the pattern over all coordinates of its main point
    minus its reference point along its direction (see Assembly.point_pattern): a
    sensor reads pattern . q, an actuator pushes with pattern * force."""
    index = {name: i for i, name in enumerate(a.body_names)}
    origin = {n: np.asarray(s.position) for n, s in numbers.stages.items()}
    com = {n: np.asarray(s.com) for n, s in numbers.stages.items()}
    out = {}
    for element in (*numbers.sensors.items(), *numbers.actuators.items()):
        name, e = element
        rotation = getattr(e, "measures", "") == "rotation" or getattr(e, "kind", "") == "torque"
        main = index[e.stage]
        direction = c.R[main] @ (np.asarray(e.direction) / np.linalg.norm(e.direction))
        pattern = a.point_pattern(c, main, np.asarray(e.position) - com[e.stage], direction, rotation)
        if e.reference is not None:
            ref = index[e.reference]
            ref_point = (np.asarray(e.reference_position) if e.reference_position is not None
                         else origin[e.stage] + np.asarray(e.position) - origin[e.reference])
            pattern -= a.point_pattern(c, ref, ref_point - com[e.reference], direction, rotation)
        out[name] = pattern
    return out


def freeze_design(model: Model) -> Model:
    """The model with each 'design' preload and zero-force length replaced by its number.

    Use it before perturbing a model that stands for built hardware: the wires were
    cut for the nominal design, so a centre-of-mass or mass error makes the stages
    move instead of silently re-cutting the wires."""
    require("model", model, Model, "a Model (iw.load_model(name or path))")
    return model.with_values(assemble(model).design_preloads)


def _assemble(n: Numbers) -> Assembly:
    names = list(n.stages)
    index = {name: i for i, name in enumerate(names)}
    stages = [n.stages[s] for s in names]
    fixed = np.array([s.fixed for s in stages])
    com = np.array([s.com for s in stages], dtype=float)
    design_com = np.array([s.position for s in stages], dtype=float) + com
    inertia = np.array([rotation(np.asarray(s.inertia_axes)) @ np.diag(s.inertia)
                        @ rotation(np.asarray(s.inertia_axes)).T for s in stages])
    mass = np.array([s.mass for s in stages], dtype=float)

    blade_names = [k for k, s in n.springs.items() if isinstance(s, Blade)]
    blade_index = {name: i for i, name in enumerate(blade_names)}
    blades_ = [n.springs[k] for k in blade_names]
    directions = np.array([b.direction / np.linalg.norm(b.direction) for b in blades_]).reshape(-1, 3)
    blades = BladeSet(blade_names, np.array([index[b.stage] for b in blades_], dtype=int),
                      directions, _arr(blades_, "stiffness"),
                      np.array([0.0 if b.preload == DESIGN else b.preload for b in blades_]),
                      _arr(blades_, "damping"), _arr(blades_, "loss_angle"))

    def ends(elements, end):
        bodies, points, tips = [], [], []
        for e in elements:
            blade = getattr(e, f"{end}_blade", None)
            stage = getattr(e, f"{end}_stage") or n.springs[blade].stage
            bodies.append(index[stage])
            points.append(np.asarray(getattr(e, f"{end}_position")) - com[index[stage]])
            tips.append(blade_index[blade] if blade else -1)
        return Ends(np.array(bodies, dtype=int), np.array(points, dtype=float).reshape(-1, 3),
                    np.array(tips, dtype=int))

    wire_names = [k for k, s in n.springs.items() if isinstance(s, Wire)]
    wires_ = [n.springs[k] for k in wire_names]
    upper, lower = ends(wires_, "upper"), ends(wires_, "lower")
    design_length = np.linalg.norm(
        (design_com[lower.body] + lower.point) - (design_com[upper.body] + upper.point), axis=-1)
    # A wire of E and r has the stiffness E A / L of its own length (see _wire_tension);
    # the field holds E A / L0 for a cut wire, E A / d for a "design" one at distance d.
    rigidity = np.array([np.nan if w.stiffness is not None else w.youngs_modulus * np.pi * w.radius ** 2
                         for w in wires_])
    length = np.array([design_length[i] if w.length == DESIGN else w.length for i, w in enumerate(wires_)])
    stiffness = np.array([w.stiffness if w.stiffness is not None else rigidity[i] / length[i]
                          for i, w in enumerate(wires_)])
    wires = WireSet(wire_names, upper, lower, stiffness, length,
                    _arr(wires_, "damping"), _arr(wires_, "loss_angle"), rigidity)

    general_names = [k for k, s in n.springs.items() if isinstance(s, GeneralSpring)]
    gen_ = [n.springs[k] for k in general_names]
    gu, gl = ends(gen_, "upper"), ends(gen_, "lower")
    offset = (design_com[gl.body] + gl.point) - (design_com[gu.body] + gu.point)
    generals = GeneralSet(
        general_names, gu, gl,
        np.array([rotation(np.asarray(g.axes)) for g in gen_]).reshape(-1, 3, 3), offset.reshape(-1, 3),
        np.array([_matrix6(g.stiffness) for g in gen_]).reshape(-1, 6, 6),
        np.array([_matrix6(g.damping) for g in gen_]).reshape(-1, 6, 6),
        np.array([np.zeros(6) if isinstance(g.preload, str) else g.preload for g in gen_]).reshape(-1, 6),
        _arr(gen_, "loss_angle"))
    return Assembly(names, fixed, mass, inertia, design_com, n.gravity, wires, blades, generals, {})


def _arr(elements, name) -> np.ndarray:
    return np.array([getattr(e, name) for e in elements], dtype=float)


def _matrix6(value) -> np.ndarray:
    m = np.asarray(value, dtype=float)
    return np.diag(m) if m.shape == (6,) else m


def _solve_design_preloads(n: Numbers, a: Assembly) -> Assembly:
    wires = [i for i, k in enumerate(a.wires.names) if n.springs[k].length == DESIGN]
    blades = [i for i, k in enumerate(a.blades.names) if n.springs[k].preload == DESIGN]
    generals = [i for i, k in enumerate(a.generals.names) if isinstance(n.springs[k].preload, str)]
    if not (wires or blades or generals):
        return a
    c = a.design_configuration()
    # With 'design' wires at their design length they carry no tension yet: what the
    # other loads leave unbalanced is what the unknown loads must carry.
    unbalanced = a.forces(c)
    tips = np.zeros((len(a.blades.names), a.ndof))
    tips[np.arange(len(a.blades.names)), 6 * a.nbody + np.arange(len(a.blades.names))] = 1.0
    columns = np.concatenate([a.wire_patterns(c)[wires], tips[blades],
                              a.general_patterns(c)[generals].reshape(-1, a.ndof)]).T
    unknown_rows = a.dof_kinds() != "fixed"
    broken = [k for k, column in enumerate(columns.T) if not np.all(np.isfinite(column))]
    if broken or not np.all(np.isfinite(unbalanced)):
        names = ([f"springs.{a.wires.names[wires[k]]}" for k in broken if k < len(wires)]
                 or [f"springs.{a.wires.names[i]}" for i in wires])
        raise n.model.error("at the design position a wire has no direction (its two ends coincide) or a "
                            "load is not finite, so no 'design' length or preload can be found",
                            names[0] if names else None, "wire ends apart at the design position")
    loads, *_ = np.linalg.lstsq(columns[unknown_rows], -unbalanced[unknown_rows], rcond=None)
    tension = loads[: len(wires)]
    preload_b = loads[len(wires): len(wires) + len(blades)]
    preload_g = loads[len(wires) + len(blades):].reshape(-1, 6)

    chosen: dict[str, float] = {}
    length = a.wires.length.copy()
    for i, t in zip(wires, tension):
        name = a.wires.names[i]
        if t < -1e-9 * max(1.0, float(np.max(np.abs(tension)))):
            raise n.model.error(f"wire would need a compression of {-t:.4g} N to hold the design "
                                "position", f"springs.{name}.length", "a zero-force length that keeps it in tension")
        if np.isnan(a.wires.rigidity[i]):
            length[i] = length[i] - max(t, 0.0) / a.wires.stiffness[i]
        else:                    # T = E A ln(d / L0) at the design distance d
            length[i] = length[i] * np.exp(-max(t, 0.0) / a.wires.rigidity[i])
        chosen[f"springs.{name}.length"] = float(length[i])
    bpre = a.blades.preload.copy()
    for i, p in zip(blades, preload_b):
        bpre[i] = p
        chosen[f"springs.{a.blades.names[i]}.preload"] = float(p)
    gpre = a.generals.preload.copy()
    for i, p in zip(generals, preload_g):
        gpre[i] = p
        chosen[f"springs.{a.generals.names[i]}.preload"] = [float(v) for v in p]
    return dataclasses.replace(
        a, wires=dataclasses.replace(a.wires, length=length),
        blades=dataclasses.replace(a.blades, preload=bpre),
        generals=dataclasses.replace(a.generals, preload=gpre), design_preloads=chosen)
