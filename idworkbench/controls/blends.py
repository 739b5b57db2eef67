"""Blend specification files, for ``idwb blend`` (the design is
:mod:`idworkbench.system.blends`)::

    objective = "mixed"                     # the default: the least rms with the peak within peak_factor
                                            # (1.05) of the least; or "hinf" (the least peak), or "h2" (over
                                            # all frequencies or in band = [lo, hi], Hz)
    peak_factor = 1.05
    weight = { gain = 1e10, zeros_hz = [0.004], poles_hz = [0.06] }   # optional, on the blended noise
    [sensors.pos]
    noise = { gain = 1e-10 }                # an ASD model in the model files' filter convention
    [sensors.geo]
    noise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }
    weight = { gain = 2 }                   # optional
    tilt = { gain = 1e-10 }                 # optional, a horizontal inertial sensor's (rad/rtHz)
    [sensors.floor]
    noise = { file = "floor.xml", scale = 1e-9, integrate = 1 }   # a measured ASD, fitted

A measured noise is a DTT spectrum (``channel`` if it holds several) or two text
columns, frequency (Hz) and ASD, as a budget reads them
(:func:`idworkbench.data.noise_model.read_asd`), fitted to a filter by
:func:`idworkbench.data.noise_model.fit_asd`. A sensor correction is the blend of
``sensors.ground`` (the ground motion) and ``sensors.seismometer``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..data.noise_model import NoiseFit, fit_asd, read_asd
from ..errors import ModelError
from ..limits import BLEND_SENSORS, read_toml
from ..model.filters import Filter
from ..system.blend_design import PEAK_FACTOR
from ..system.blends import Blend, optimal_blend, with_tilt
from .spec import filter_table

SPEC_KEYS = {"objective", "band", "sensors", "weight", "peak_factor"}
SENSOR_KEYS = {"noise", "weight", "tilt"}
MEASURED_KEYS = {"file", "channel", "scale", "integrate"}


@dataclass(frozen=True)
class BlendSpec:
    """What a blend spec file asks: the arguments of :func:`optimal_blend`, and the fit
    of each measured noise."""

    noises: dict
    weights: dict
    weight: Filter | None
    objective: str
    band_hz: list | None
    source: str
    peak_factor: float = PEAK_FACTOR
    fits: dict[str, NoiseFit] = field(default_factory=dict)

    def design(self) -> Blend:
        try:
            return optimal_blend(self.noises, objective=self.objective, weights=self.weights, weight=self.weight,
                                 band_hz=self.band_hz, peak_factor=self.peak_factor)
        except ModelError as err:       # the design's objection, located in the spec
            raise ModelError(err.message, file=self.source, key=err.key, expected=err.expected) from None


def read_blend_spec(path: str | Path) -> BlendSpec:
    """A blend spec file (see ``idwb blend --help``)."""
    source = str(path)
    data = read_toml(path, "blend spec")
    extra = set(data) - SPEC_KEYS
    if extra:
        raise ModelError(f"unknown key(s) {', '.join(sorted(extra))}", file=source, expected=", ".join(sorted(SPEC_KEYS)))
    sensors = data.get("sensors")
    if not isinstance(sensors, dict) or len(sensors) < 2:
        raise ModelError("needs two or more sensors", file=source, key="sensors",
                         expected="[sensors.NAME] tables with noise = { gain, zeros_hz, poles_hz }")
    if len(sensors) > BLEND_SENSORS:
        raise ModelError(f"{len(sensors)} sensors, over the limit of {BLEND_SENSORS} (idworkbench.limits.BLEND_SENSORS)",
                         file=source, key="sensors", expected="the sensors of one degree of freedom")
    noises, weights, fits = {}, {}, {}
    for name, table in sensors.items():
        where = f"sensors.{name}"
        if not isinstance(table, dict) or "noise" not in table:
            raise ModelError("needs a noise", file=source, key=where, expected="noise = { gain = ..., ... }")
        unknown = set(table) - SENSOR_KEYS
        if unknown:
            raise ModelError(f"unknown key(s) {', '.join(sorted(unknown))}", file=source, key=where,
                             expected=", ".join(sorted(SENSOR_KEYS)))
        if isinstance(table["noise"], dict) and "file" in table["noise"]:
            fits[name] = _measured(table["noise"], f"{where}.noise", Path(path))
            noises[name] = fits[name].filter
        else:
            noises[name] = filter_table(table["noise"], f"{where}.noise", source, "noise")
        if "tilt" in table:     # a horizontal inertial sensor: the tilt it reads as motion adds
            noises[name] = with_tilt(noises[name], filter_table(table["tilt"], f"{where}.tilt", source, "tilt"),
                                     where)
        if "weight" in table:
            weights[name] = filter_table(table["weight"], f"{where}.weight", source)
    objective = data.get("objective", "mixed")
    peak_factor = data.get("peak_factor", PEAK_FACTOR)
    if isinstance(peak_factor, bool) or not isinstance(peak_factor, (int, float)) or not 1 <= peak_factor < float("inf"):
        raise ModelError(f"peak_factor {peak_factor!r}", file=source, key="peak_factor",
                         expected="a number >= 1: the peak allowed, times the least (1.05 by default)")
    band = data.get("band")
    if band is not None and not (isinstance(band, list) and all(isinstance(b, (int, float)) for b in band)):
        raise ModelError(f"band = {str(band)[:40]}", file=source, key="band", expected="[low, high] in Hz")
    weight = filter_table(data["weight"], "weight", source) if "weight" in data else None
    return BlendSpec(noises, weights, weight, objective, band, source, peak_factor=float(peak_factor), fits=fits)


def _measured(table: dict, where: str, path: Path) -> NoiseFit:
    """A measured noise file, read as a budget reads a spectrum, fitted to a filter."""
    unknown = set(table) - MEASURED_KEYS
    if unknown:
        raise ModelError(f"unknown key(s) {', '.join(sorted(unknown))}", file=str(path), key=where,
                         expected=", ".join(sorted(MEASURED_KEYS)) + " (a measured noise)")
    f, asd = read_asd(table, where, str(path), path.parent)
    try:
        return fit_asd(f, asd, what=where)
    except ModelError as err:
        raise ModelError(err.message, file=str(path), key=where, expected=err.expected) from None
