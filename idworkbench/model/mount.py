"""Composition: a whole model placed under a body of another one.

A suspension is modelled hung from a fixed ``structure``; a platform is modelled with
bodies a suspension can hang from. A mount places the first under the second::

    [mounts.quad]
    model = "quad2005_damped"   # a built-in name or a path relative to this file
    on = "stage2"               # the body of this model that holds it
    replaces = "structure"      # the mounted model's fixed body (default: its only one)
    prefix = "quad_"            # put before every name it brings (default: "<mount>_")
    position = [0, 0, -0.2]     # m, its world origin in the body frame of `on` at design
    rotation = [0, 0, 0]        # rad, rotation vector of its axes in the axes of `on`

Every stage, spring, sensor, actuator, bank, control law and parameter of the mounted
model is copied with the prefix; the replaced fixed body becomes ``on``, so the wires
clamped to it are clamped to ``on``, and its sensors and actuators measure and react
against ``on``. Expressions keep referring to the (prefixed) parameters, so
``parameters.quad_m_tst`` changes the mounted test mass as ``parameters.m_tst`` changes
the original one, and the mounting file can override any of them. Points and
directions are moved with the transform; with a rotation, the principal-axis and
spring-frame rotations are composed numerically (they lose their expressions). The
mounting model's gravity applies, and it does not turn with a rotation: a rotation about
z keeps the mounted model's statics, a tilt hangs it out of its design equilibrium.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import ModelError
from . import expressions
from .elements import Actuator, Blade, GeneralSpring, Sensor, Stage, Value, Wire
from .filters import Filter
from .model import SECTIONS, Model, _evaluate_value

ZERO3 = (0.0, 0.0, 0.0)
_NAME = re.compile(r"[A-Za-z_]\w*")

# The body whose frame each position field is written in: the field that names that
# stage, and the field that names a blade instead (a blade's tip is on its stage).
_POINT_BODY = {
    Wire: {"upper_position": ("upper_stage", "upper_blade"), "lower_position": ("lower_stage", "lower_blade")},
    GeneralSpring: {"upper_position": ("upper_stage", None), "lower_position": ("lower_stage", None)},
    Sensor: {"position": ("stage", None), "reference_position": ("reference", None)},
    Actuator: {"position": ("stage", None), "reference_position": ("reference", None)},
}
_DIRECTIONS = {Sensor: ("direction",), Actuator: ("direction",), Blade: ("direction",), Stage: ("com",)}
_ROTATIONS = {Stage: ("inertia_axes",), GeneralSpring: ("axes",)}


@dataclass(frozen=True)
class Mount:
    """Where and how a model is placed under a body (see the module docstring)."""

    model: str
    on: str
    prefix: str
    replaces: str | None = None
    position: tuple[Value, ...] = ZERO3
    rotation: tuple[float, ...] = ZERO3


def mounted(sub: Model, mount: Mount, host_stages: Mapping[str, Stage]) -> tuple[dict, dict]:
    """Parameters and element tables that ``sub`` brings into the host, renamed and
    moved. ``host_stages``: the host's stages so far (``mount.on`` among them)."""
    if mount.on not in host_stages:
        raise ModelError(f"no stage '{mount.on}' to mount '{sub.name}' on", key="on",
                         expected="one of " + ", ".join(host_stages))
    fixed = [n for n, s in sub.stages.items() if s.fixed]
    replaced = mount.replaces if mount.replaces is not None else (fixed[0] if len(fixed) == 1 else None)
    if replaced is None or replaced not in fixed:
        raise ModelError(f"'{sub.name}' has fixed bodies {fixed}; which one does '{mount.on}' replace?"
                         if mount.replaces is None else
                         f"'{mount.replaces}' is not a fixed body of '{sub.name}'", key="replaces",
                         expected="replaces = one of " + ", ".join(f'"{f}"' for f in fixed))
    placement = _Placement(sub, mount, replaced, host_stages[mount.on])
    params = {mount.prefix + n: placement.value(v) for n, v in sub.parameters.items()}
    tables: dict[str, dict] = {}
    for section in SECTIONS:
        tables[section] = {}
        for name, element in getattr(sub, section).items():
            if section == "stages" and name == replaced:
                continue
            tables[section][mount.prefix + name] = placement.element(element)
    return params, tables


class _Placement:
    """The renaming and the rigid transform of one mount."""

    def __init__(self, sub: Model, mount: Mount, replaced: str, on_stage: Stage):
        self.sub, self.mount, self.replaced = sub, mount, replaced
        self.mapping = {n: mount.prefix + n for n in sub.parameters}
        self.rotation = Rotation.from_rotvec(np.asarray(mount.rotation, dtype=float))
        self.matrix = self.rotation.as_matrix()
        replaced_origin = tuple(self.value(v) for v in sub.stages[replaced].position)
        # a point q on the replaced body is at offset + R (p_f + q) in the frame of `on`
        self.replaced_origin = _add(mount.position, self.rotate(replaced_origin))
        self.world_origin = _add(on_stage.position, mount.position)

    # --- names ------------------------------------------------------------------
    def body(self, name: str | None) -> str | None:
        if name is None:
            return None
        return self.mount.on if name == self.replaced else self.mount.prefix + name

    def signal(self, name: str) -> str:
        if name.startswith(self.replaced + "_"):
            return self.mount.on + name[len(self.replaced):]
        return self.mount.prefix + name

    def value(self, raw: Any) -> Any:
        if isinstance(raw, str) and raw != "design":
            return expressions.rename(raw, self.mapping)
        if isinstance(raw, tuple):
            return tuple(self.value(v) for v in raw)
        return raw

    # --- geometry ---------------------------------------------------------------
    def rotate(self, vector: tuple) -> tuple:
        return tuple(_combination([(self.matrix[i, j], vector[j]) for j in range(3)]) for i in range(3))

    def compose(self, rotvec: tuple) -> tuple:
        if np.allclose(self.mount.rotation, 0.0):
            return rotvec
        own = np.asarray(_evaluate_value(rotvec, self.sub.parameter_values()), dtype=float)
        return tuple(float(v) for v in (self.rotation * Rotation.from_rotvec(own)).as_rotvec())

    def point(self, element, field_name: str, vector: tuple) -> tuple:
        stage_field, blade_field = _POINT_BODY[type(element)][field_name]
        body = getattr(element, stage_field)
        if body is None and blade_field and getattr(element, blade_field) is not None:
            body = self.sub.springs[getattr(element, blade_field)].stage
        moved = self.rotate(vector)
        return _add(self.replaced_origin, moved) if body == self.replaced else moved

    # --- elements ---------------------------------------------------------------
    def element(self, element):
        kind = type(element)
        changes = {}
        for f in dataclasses.fields(element):
            raw = getattr(element, f.name)
            meta_kind = f.metadata.get("kind")
            if raw is None:
                continue
            if meta_kind == "ref":
                changes[f.name] = self.body(raw) if f.metadata.get("target") == "stage" else self.mount.prefix + raw
            elif meta_kind == "signal":
                changes[f.name] = self.signal(raw)
            elif meta_kind == "names":
                changes[f.name] = tuple(self.mount.prefix + n for n in raw)
            elif meta_kind in ("filter", "loop"):
                changes[f.name] = (dataclasses.replace(raw, **{g.name: self.value(getattr(raw, g.name))
                                                              for g in dataclasses.fields(raw)})
                                   if isinstance(raw, Filter) else raw)
            elif meta_kind == "value":
                value = self.value(raw)
                if kind is Stage and f.name == "position":
                    value = _add(self.world_origin, self.rotate(value))
                elif f.name in _POINT_BODY.get(kind, {}):
                    value = self.point(element, f.name, value)
                elif f.name in _DIRECTIONS.get(kind, ()):
                    value = self.rotate(value)
                elif f.name in _ROTATIONS.get(kind, ()):
                    value = self.compose(value)
                changes[f.name] = value
        return dataclasses.replace(element, **changes)


def _combination(terms: list[tuple[float, Value]]) -> Value:
    """sum(c * v) as a number when every v is one, else as an expression."""
    terms = [(c, v) for c, v in terms if abs(c) > 1e-15]
    if all(not isinstance(v, str) for _, v in terms):
        return float(sum(c * v for c, v in terms))
    numeric = float(sum(c * v for c, v in terms if not isinstance(v, str)))
    parts = [(v if _NAME.fullmatch(v) else f"({v})") if c == 1.0 else f"{float(c)!r} * ({v})"
             for c, v in terms if isinstance(v, str)]
    text = " + ".join(parts)
    return text + (f" + {numeric!r}" if numeric > 0 else f" - {-numeric!r}" if numeric < 0 else "")


def _add(a: tuple, b: tuple) -> tuple:
    return tuple(_combination([(1.0, x), (1.0, y)]) for x, y in zip(a, b))

