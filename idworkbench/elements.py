"""The seed's structures as typed elements: stages and springs (wires, blades, general).

Each numeric field holds a *value*: a number or an expression string in the model's
parameters. Vectors are tuples of values. The metadata on each field (its shape, the
names of its components, its unit) is the schema that the file reader, the writer and
the dotted addresses (``stages.top.com.z``) all use, so they cannot disagree.

Frames: every stage has a body frame whose axes are the world axes at the design
position (x longitudinal, y transverse, z up) and whose origin is at ``position``.
Attachment points are given in that body frame (the seed's ``uPosition``/``lPosition``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Union

Value = Union[float, str]
"""A number or an arithmetic expression in the model's parameters."""

DESIGN = "design"
"""For a preload or zero-force length: choose it so the design position is in equilibrium."""

XYZ = ("x", "y", "z")
RPY = ("roll", "pitch", "yaw")
DOF6 = XYZ + RPY
INERTIA = ("xx", "yy", "zz")


def _q(unit: str, doc: str, *, shape: tuple[int, ...] = (), components: tuple[str, ...] = (),
       default: Any = dataclasses.MISSING, design: bool = False):
    """A numeric field: ``shape`` () scalar, (3,) vector, (6,) or (6, 6) spring quantities."""
    meta = {"kind": "value", "unit": unit, "doc": doc, "shape": shape,
            "components": components, "design": design}
    return field(default=default, metadata=meta)


def _ref(doc: str, *, default: Any = dataclasses.MISSING, target: str = "stage"):
    """A reference to another element by name (a stage or a blade)."""
    return field(default=default, metadata={"kind": "ref", "target": target, "doc": doc})


def _flag(doc: str, default: bool = False):
    return field(default=default, metadata={"kind": "bool", "doc": doc})


ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Stage:
    """A rigid body with 6 small-motion DOFs, or a fixed body whose motion is an input."""

    fixed: bool = _flag("a fixed body (ground, structure): its motion is an input")
    mass: Value = _q("kg", "mass", default=0.0)
    inertia: tuple[Value, ...] = _q("kg m^2", "principal moments of inertia about the centre of mass",
                                    shape=(3,), components=INERTIA, default=ZERO3)
    inertia_axes: tuple[Value, ...] = _q("rad", "rotation vector from the body axes to the principal axes",
                                         shape=(3,), components=RPY, default=ZERO3)
    position: tuple[Value, ...] = _q("m", "design position of the body-frame origin in the world",
                                     shape=(3,), components=XYZ, default=ZERO3)
    com: tuple[Value, ...] = _q("m", "centre of mass in the body frame", shape=(3,),
                                components=XYZ, default=ZERO3)


@dataclass(frozen=True)
class Wire:
    """An extensible wire (tension only) between two attachment points.

    Either end may hang from a blade tip instead of a stage point (``upper_blade``).
    The axial stiffness is ``stiffness`` or E*pi*r^2/L with L the design distance between
    the attachment points (the convention of the reference suspension models).
    """

    upper_position: tuple[Value, ...] = _q("m", "attachment point on the upper body, its body frame",
                                           shape=(3,), components=XYZ)
    lower_position: tuple[Value, ...] = _q("m", "attachment point on the lower body, its body frame",
                                           shape=(3,), components=XYZ)
    upper_stage: str | None = _ref("stage holding the upper end", default=None)
    lower_stage: str | None = _ref("stage holding the lower end", default=None)
    upper_blade: str | None = _ref("blade whose tip holds the upper end", default=None, target="blade")
    lower_blade: str | None = _ref("blade whose tip holds the lower end", default=None, target="blade")
    stiffness: Value | None = _q("N/m", "axial stiffness", default=None)
    youngs_modulus: Value | None = _q("Pa", "Young's modulus of the wire material", default=None)
    radius: Value | None = _q("m", "wire radius", default=None)
    length: Value = _q("m", "zero-force length; 'design' makes the design position the equilibrium",
                       default=DESIGN, design=True)
    damping: Value = _q("N s/m", "axial viscous damping", default=0.0)
    loss_angle: Value = _q("rad", "structural loss angle of the axial stiffness", default=0.0)


@dataclass(frozen=True)
class Blade:
    """A blade spring: a massless tip that moves only along ``direction`` of its stage.

    Wires name the blade as their ``upper_blade``; the tip is rigid in every other
    direction, so each wire keeps its own attachment point on the tip.
    """

    stage: str = _ref("stage the blade is clamped to")
    stiffness: Value = _q("N/m", "stiffness of the tip along its direction")
    direction: tuple[Value, ...] = _q("1", "direction the tip moves along, stage body frame",
                                      shape=(3,), components=XYZ, default=(0.0, 0.0, 1.0))
    preload: Value = _q("N", "force on the tip along direction at the design tip position",
                        default=DESIGN, design=True)
    damping: Value = _q("N s/m", "viscous damping of the tip along its direction", default=0.0)
    loss_angle: Value = _q("rad", "structural loss angle of the blade", default=0.0)


@dataclass(frozen=True)
class GeneralSpring:
    """A linear spring with a 6x6 stiffness between two stage points, in a local frame.

    The local frame is fixed to the upper stage (``axes`` rotates it from the body axes).
    The wrench on the lower stage is ``preload - stiffness @ d``, where d is the motion of
    the lower point relative to the upper one (translation, then rotation) in that frame.
    """

    upper_stage: str = _ref("upper (reference) stage")
    lower_stage: str = _ref("lower stage")
    stiffness: tuple[tuple[Value, ...], ...] = _q(
        "N/m, N/rad, N m/m, N m/rad", "6x6 stiffness (or its diagonal) in the local frame",
        shape=(6, 6), components=DOF6)
    upper_position: tuple[Value, ...] = _q("m", "spring point on the upper stage", shape=(3,),
                                           components=XYZ, default=ZERO3)
    lower_position: tuple[Value, ...] = _q("m", "spring point on the lower stage", shape=(3,),
                                           components=XYZ, default=ZERO3)
    axes: tuple[Value, ...] = _q("rad", "rotation vector from the upper body axes to the local frame",
                                 shape=(3,), components=RPY, default=ZERO3)
    damping: tuple[tuple[Value, ...], ...] = _q(
        "N s/m, N m s/rad", "6x6 viscous damping (or its diagonal) in the local frame",
        shape=(6, 6), components=DOF6, default=((0.0,) * 6,) * 6)
    preload: tuple[Value, ...] | str = _q("N, N m", "wrench on the lower stage at the design position",
                                          shape=(6,), components=DOF6, default=DESIGN, design=True)
    loss_angle: Value = _q("rad", "structural loss angle of the stiffness", default=0.0)


SPRING_KINDS: dict[str, type] = {"wire": Wire, "blade": Blade, "general": GeneralSpring}
Spring = Union[Wire, Blade, GeneralSpring]


def kind_of(spring: Spring) -> str:
    return next(k for k, cls in SPRING_KINDS.items() if isinstance(spring, cls))


def value_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("kind") == "value"]
