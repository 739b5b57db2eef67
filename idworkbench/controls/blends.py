"""Blend specification files, for ``idwb blend`` (the design is
:mod:`idworkbench.system.blends`)::

    objective = "hinf"                      # or "h2", with band = [lo, hi] (Hz)
    [sensors.pos]
    noise = { gain = 1e-10 }                # an ASD model in the model files' filter convention
    [sensors.geo]
    noise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }
    weight = { gain = 2 }                   # optional
    tilt = { gain = 1e-10 }                 # optional, a horizontal inertial sensor's (rad/rtHz)

A sensor correction is the blend of ``sensors.ground`` (the ground motion) and
``sensors.seismometer``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ModelError, read_toml
from ..system.blends import with_tilt
from .spec import filter_table

SPEC_KEYS = {"objective", "band", "sensors"}
SENSOR_KEYS = {"noise", "weight", "tilt"}


def read_blend_spec(path: str | Path) -> dict:
    """A blend spec file (see ``idwb blend --help``) as the arguments of :func:`optimal_blend`."""
    source = str(path)
    data = read_toml(path, "blend spec")
    extra = set(data) - SPEC_KEYS
    if extra:
        raise ModelError(f"unknown key(s) {', '.join(sorted(extra))}", file=source, expected=", ".join(sorted(SPEC_KEYS)))
    sensors = data.get("sensors")
    if not isinstance(sensors, dict) or len(sensors) < 2:
        raise ModelError("needs two or more sensors", file=source, key="sensors",
                         expected="[sensors.NAME] tables with noise = { gain, zeros_hz, poles_hz }")
    noises, weights = {}, {}
    for name, table in sensors.items():
        where = f"sensors.{name}"
        if not isinstance(table, dict) or "noise" not in table:
            raise ModelError("needs a noise", file=source, key=where, expected="noise = { gain = ..., ... }")
        unknown = set(table) - SENSOR_KEYS
        if unknown:
            raise ModelError(f"unknown key(s) {', '.join(sorted(unknown))}", file=source, key=where,
                             expected=", ".join(sorted(SENSOR_KEYS)))
        noises[name] = filter_table(table["noise"], f"{where}.noise", source, "noise")
        if "tilt" in table:     # a horizontal inertial sensor: the tilt it reads as motion adds
            noises[name] = with_tilt(noises[name], filter_table(table["tilt"], f"{where}.tilt", source, "tilt"),
                                     where)
        if "weight" in table:
            weights[name] = filter_table(table["weight"], f"{where}.weight", source)
    objective = data.get("objective", "hinf")
    band = data.get("band")
    if objective == "h2" and band is None:
        raise ModelError("an h2 blend needs its band", file=source, key="band", expected="band = [low, high] (Hz)")
    if band is not None and not (isinstance(band, list) and all(isinstance(b, (int, float)) for b in band)):
        raise ModelError(f"band = {str(band)[:40]}", file=source, key="band", expected="[low, high] in Hz")
    return {"noises": noises, "weights": weights, "objective": objective, "band_hz": band}
