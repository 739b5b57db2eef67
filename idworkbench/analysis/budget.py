"""Noise budgets: each noise source's amplitude spectral density at a target output.

A budget is declared in TOML (:func:`read_budget_spec`)::

    target = "tst_x"                     # an output of the model (test-mass motion)
    closed = true                        # through the closed loops (false: open loop)
    band_hz = [0.1, 100.0]
    points = 400

    [sources.ground]                     # one term of the budget, any number of inputs
    inputs = ["structure_x"]
    asd = 1e-9                           # ASD model asd * sqrt(1 + (corner / f)^(2 slope))
    corner_hz = 1.0
    slope = 2.0
    # file = "ground_asd.txt"            # or a measured ASD: columns frequency (Hz), ASD,
    # file = "floor.xml"                 # or a DTT spectrum (channel = "..." if it holds several);
    # scale = 1e-9                       # file units to model units (e.g. nm/s to m/s)
    # integrate = 1                      # times integrated: 1 turns a velocity ASD into a displacement
    # standard = "peterson_low"          # or a standard ground model (idworkbench.analysis.ground),
    # asd = 10                           #   times asd; with a file, the model extends it
                                         #   outside the file's lines

    [sources.osem]
    inputs = "sensor noise"              # every sensor's noise input, each with its own model
    # inputs = ["pos1_*_noise"]          # or names and shell patterns of inputs
    [sources.coils]
    inputs = "actuator noise"

    [requirement]                        # optional: a curve, same forms as a source
    asd = 1e-19
    corner_hz = 10.0
    slope = 2.0
    # from_hz = 10.0                     # where it applies (default: the whole band; it
    # to_hz = 100.0                      #   is not set, NaN, outside)

Each term is the quadrature sum of its (uncorrelated) inputs through the model; the
total is the quadrature sum of the terms; the cumulative RMS is integrated from the
top of the band down.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np

from .. import builtin
from ..data.noise_model import read_asd
from ..errors import ModelError
from ..limits import read_toml
from ..system.signals import NoiseModel, System
from .ground import MODELS as GROUND_MODELS
from .ground import ground_displacement_asd

SOURCE_KEYS = {"inputs", "asd", "corner_hz", "slope", "standard", "file", "channel", "scale", "integrate"}
MAX_POINTS = 100_000   # frequencies of a budget (`points = 1e9` had asked for 7.45 GiB)


@dataclass(frozen=True)
class Spectrum:
    """An ASD: a model (``asd`` with a corner, or a standard ground model), measured
    points (interpolated log-log), or measured points extended by the model outside
    the measured lines; measured points alone are held at their end values."""

    model: Callable[[np.ndarray], np.ndarray] | None = None
    freq_hz: np.ndarray | None = None
    asd: np.ndarray | None = None

    def __call__(self, f: np.ndarray) -> np.ndarray:
        f = np.asarray(f, dtype=float)
        if self.freq_hz is None:
            return self.model(f)
        measured = np.exp(np.interp(np.log(f), np.log(self.freq_hz), np.log(self.asd)))
        if self.model is None:
            return measured
        inside = (f >= self.freq_hz[0]) & (f <= self.freq_hz[-1])
        return np.where(inside, measured, self.model(f))


@dataclass(frozen=True)
class Source:
    name: str
    inputs: list[str]
    spectrum: Spectrum | None        # None: each input's own noise model from the system


@dataclass(frozen=True)
class BudgetSpec:
    target: str
    sources: list[Source]
    closed: bool = True
    band_hz: tuple[float, float] = (0.1, 100.0)
    points: int = 400
    requirement: Spectrum | None = None
    source_file: str = field(default="<budget>", compare=False)


@dataclass(frozen=True)
class Budget:
    """Contributions at the target [ASD, target unit/rtHz], their total and its RMS."""

    target: str
    unit: str
    freq_hz: np.ndarray
    terms: dict[str, np.ndarray]
    total: np.ndarray
    cumulative_rms: np.ndarray       # RMS above each frequency
    requirement: np.ndarray | None = None       # NaN where none applies

    def dominant(self) -> list[tuple[float, float, str]]:
        """(from Hz, to Hz, term) bands where one term dominates."""
        names = list(self.terms)
        top = np.argmax(np.vstack([self.terms[n] for n in names]), axis=0)
        bands, start = [], 0
        for i in range(1, len(top) + 1):
            if i == len(top) or top[i] != top[start]:
                bands.append((float(self.freq_hz[start]), float(self.freq_hz[i - 1]), names[top[start]]))
                start = i
        return bands

    def meets_requirement(self) -> bool | None:
        if self.requirement is None:
            return None
        applies = np.isfinite(self.requirement)
        return bool(np.all(self.total[applies] <= self.requirement[applies]))

    def requirement_sentence(self, at_hz: float) -> str:
        """Whether the requirement is met where it applies, by which term it is limited
        where it is closest (or worst), and the total and its largest term at ``at_hz``."""
        f, at = self.freq_hz, int(np.argmin(np.abs(np.log(self.freq_hz / at_hz))))
        names = list(self.terms)

        def limit(i: int) -> str:
            return names[int(np.argmax([self.terms[n][i] for n in names]))]

        here = (f"at {f[at]:.3g} Hz the total is {self.total[at]:.2g} {self.unit}/rtHz, limited by {limit(at)} "
                f"({self.terms[limit(at)][at]:.2g})")
        if self.requirement is None:
            return f"no requirement set; {here}"
        applies = np.isfinite(self.requirement)
        here += f" against {self.requirement[at]:.2g}" if applies[at] else ""
        ratio = np.where(applies, self.total / np.where(applies, self.requirement, 1.0), 0.0)
        worst = int(np.argmax(ratio))
        band = f[applies]
        where = f"{band[0]:.3g} to {band[-1]:.3g} Hz"
        if ratio[worst] <= 1:
            return (f"the requirement is met from {where} (closest at {f[worst]:.3g} Hz: {ratio[worst]:.2g} of it, "
                    f"limited there by {limit(worst)}); {here}")
        over = f[ratio > 1]
        return (f"the requirement ({where}) is NOT met from {over[0]:.3g} to {over[-1]:.3g} Hz; worst at "
                f"{f[worst]:.3g} Hz, {ratio[worst]:.2g} times the requirement, limited there by {limit(worst)}; {here}")

    def to_dict(self) -> dict:
        return {"target": self.target, "unit": self.unit,
                "band_hz": [float(self.freq_hz[0]), float(self.freq_hz[-1])],
                "rms": float(self.cumulative_rms[0]),
                "dominant": [{"from_hz": a, "to_hz": b, "term": t} for a, b, t in self.dominant()],
                "meets_requirement": self.meets_requirement(),
                "terms_rms": {n: float(_rms(self.freq_hz, v)[0]) for n, v in self.terms.items()}}

    def __str__(self) -> str:
        lines = [f"noise budget at {self.target} [{self.unit}/rtHz], {self.freq_hz[0]:g}-{self.freq_hz[-1]:g} Hz: "
                 f"RMS {self.cumulative_rms[0]:.3g} {self.unit}"]
        for a, b, t in self.dominant():
            lines.append(f"  {a:9.3g} - {b:9.3g} Hz: {t} dominates")
        if self.requirement is not None:
            applies = self.freq_hz[np.isfinite(self.requirement)]
            lines.append("  requirement " + ("met" if self.meets_requirement() else "NOT met")
                         + f" everywhere it applies ({applies[0]:.3g}-{applies[-1]:.3g} Hz)")
        return "\n".join(lines)

    # -- files -------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """HDF5 (.h5) or text (.txt, columns: frequency, total, terms..., requirement);
        an existing file is never overwritten."""
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists; choose another name")
        names = list(self.terms)
        if path.suffix in (".h5", ".hdf5"):
            import h5py
            with h5py.File(path, "w") as h5:
                h5.attrs.update(target=self.target, unit=self.unit, terms=json.dumps(names))
                h5["frequency_hz"] = self.freq_hz
                h5["total"] = self.total
                h5["cumulative_rms"] = self.cumulative_rms
                for n in names:
                    h5[f"terms/{n}"] = self.terms[n]
                if self.requirement is not None:
                    h5["requirement"] = self.requirement
        else:
            cols = [self.freq_hz, self.total, self.cumulative_rms] + [self.terms[n] for n in names]
            header = ["frequency_hz", "total", "cumulative_rms"] + names
            if self.requirement is not None:
                cols.append(self.requirement)
                header.append("requirement")
            np.savetxt(path, np.column_stack(cols),
                       header=f"noise budget at {self.target} [{self.unit}/rtHz]\n" + " ".join(header))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Budget:
        path = Path(path)
        if path.suffix in (".h5", ".hdf5"):
            import h5py
            with h5py.File(path, "r") as h5:
                names = json.loads(h5.attrs["terms"])
                return cls(str(h5.attrs["target"]), str(h5.attrs["unit"]), h5["frequency_hz"][()],
                           {n: h5[f"terms/{n}"][()] for n in names}, h5["total"][()],
                           h5["cumulative_rms"][()], h5["requirement"][()] if "requirement" in h5 else None)
        with open(path) as f:
            first = f.readline()
            header = f.readline().lstrip("# ").split()
        target_unit = first.lstrip("# ").split(" at ", 1)[1]
        target, unit = target_unit.split(" [", 1)
        data = np.loadtxt(path)
        col = {h: data[:, i] for i, h in enumerate(header)}
        names = [h for h in header[3:] if h != "requirement"]
        return cls(target, unit.split("/rtHz")[0], col["frequency_hz"], {n: col[n] for n in names},
                   col["total"], col["cumulative_rms"], col.get("requirement"))

    def plot(self, path: str | Path | None = None, title: str = ""):
        """The pygwinc-style plot: total in black, each term in its colour, requirement
        dashed, cumulative RMS dotted, log-log with units."""
        from ..plots import figure
        fig, (ax,) = figure(1, height=4.5)
        for n, v in self.terms.items():
            ax.loglog(self.freq_hz, v, label=n, lw=1.5)
        ax.loglog(self.freq_hz, self.total, color="black", lw=2.5, label="total")
        rms = np.where(self.cumulative_rms > 0, self.cumulative_rms, np.nan)   # zero at the top
        ax.loglog(self.freq_hz, rms, color="black", ls=":", lw=1.5, label=f"cumulative RMS [{self.unit}]")
        if self.requirement is not None:
            ax.loglog(self.freq_hz, self.requirement, color="black", ls="--", lw=1.5, label="requirement")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(f"{self.target} [{self.unit}/" + r"$\sqrt{\mathrm{Hz}}$]")
        ax.set_xlim(self.freq_hz[0], self.freq_hz[-1])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize="small", ncol=2)
        ax.set_title(title or f"noise budget: {self.target}")
        if path is not None:
            fig.savefig(path, dpi=150)
        return fig


def _rms(f: np.ndarray, asd: np.ndarray) -> np.ndarray:
    """RMS above each frequency: sqrt of the integral of asd^2 from f to the top."""
    seg = 0.5 * (asd[1:] ** 2 + asd[:-1] ** 2) * np.diff(f)
    tail = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    return np.sqrt(tail)


def _input_noise(system: System, name: str) -> NoiseModel:
    for group in (system.sensors, system.actuators):
        for t in group.values():
            if name == f"{t.name}_noise":
                return t.noise
    raise KeyError(name)


def compute_budget(system: System, spec: BudgetSpec) -> Budget:
    """Every source's ASD at the target, through the (closed-loop) model."""
    f = np.logspace(np.log10(spec.band_hz[0]), np.log10(spec.band_hz[1]), spec.points)
    sys = system.closed_loop() if spec.closed else system.open_loop
    outputs = list(sys.output_labels)
    if spec.target not in outputs:
        raise ModelError(f"no output named {spec.target}", file=spec.source_file, key="target",
                         expected="an output of the model (idwb signals MODEL)")
    for src in spec.sources:
        missing = [i for i in src.inputs if i not in sys.input_labels]
        if missing:
            raise ModelError(f"no input named {', '.join(missing)}", file=spec.source_file,
                             key=f"sources.{src.name}.inputs", expected="inputs of the model")
    inputs = list(dict.fromkeys(i for src in spec.sources for i in src.inputs))
    every = system.response(inputs, spec.target, f, closed=spec.closed)[:, 0, :]   # one solve for all
    terms = {}
    for src in spec.sources:
        h = every[:, [inputs.index(i) for i in src.inputs]]
        if src.spectrum is not None:
            asd = np.tile(src.spectrum(f)[:, None], (1, len(src.inputs)))
        else:
            asd = np.column_stack([_input_noise(system, i)(f) for i in src.inputs])
        terms[src.name] = np.sqrt(np.sum(np.abs(h * asd) ** 2, axis=1))
    total = np.sqrt(np.sum([v ** 2 for v in terms.values()], axis=0))
    unit = next((s.unit for s in system.signals()[1] if s.name == spec.target), "")
    req = spec.requirement(f) if spec.requirement is not None else None
    return Budget(spec.target, unit, f, terms, total, _rms(f, total), req)


# ---------------------------------------------------------------------------------------
def _spectrum(table: dict, key: str, source: str, folder: Path) -> Spectrum:
    """A spectrum from its table: a model, a file, or a file extended by a model."""
    model = _model_spectrum(table, key, source)
    if "file" not in table:
        if model is None:
            raise ModelError("no spectrum", file=source, key=key,
                             expected="asd (with corner_hz, slope), standard, or file")
        return Spectrum(model)
    f, asd = read_asd(table, key, source, folder)
    return Spectrum(model, freq_hz=f, asd=asd)


def _model_spectrum(table: dict, key: str, source: str):
    """The model part of a spectrum table (None when it has none): ``asd`` with
    ``corner_hz`` and ``slope``, or ``standard`` (a ground model of
    :mod:`idworkbench.analysis.ground`, m/rtHz) times ``asd`` (default 1). A file's
    ``scale`` and ``integrate`` apply to the file only."""
    if "standard" in table:
        name = table["standard"]
        if name not in GROUND_MODELS:
            raise ModelError(f"no standard spectrum {name!r}", file=source, key=f"{key}.standard",
                             expected=" | ".join(f'"{m}"' for m in GROUND_MODELS))
        times = table.get("asd", 1.0)
        if isinstance(times, bool) or not isinstance(times, (int, float)) or not times > 0:
            raise ModelError(f"bad factor {times!r}", file=source, key=f"{key}.asd",
                             expected="with standard, asd is a positive factor on the model")
        return lambda f: float(times) * ground_displacement_asd(name, f)
    if "asd" not in table:
        return None
    try:
        return NoiseModel(float(table["asd"]), float(table.get("corner_hz", 0.0)), float(table.get("slope", 0.0)))
    except (TypeError, ValueError) as err:
        raise ModelError(f"bad spectrum: {err}", file=source, key=key, expected="numbers") from err


def read_budget_spec(path: str | Path, system: System) -> BudgetSpec:
    path = Path(path)
    source = str(path)
    data = read_toml(path, "budget")
    if "target" not in data:
        raise ModelError("missing", file=source, key="target", expected="an output name, e.g. tst_x")
    if not data.get("sources"):
        raise ModelError("missing or empty", file=source, key="sources", expected="[sources.NAME] tables")
    sensor_noise = [f"{n}_noise" for n in system.sensors]
    actuator_noise = [f"{n}_noise" for n in system.actuators]
    sources = []
    for name, table in data["sources"].items():
        key = f"sources.{name}"
        extra = set(table) - SOURCE_KEYS
        if extra:
            raise ModelError(f"unknown key(s) {', '.join(sorted(extra))}", file=source, key=key,
                             expected=", ".join(sorted(SOURCE_KEYS)))
        inputs = table.get("inputs")
        if inputs == "sensor noise":
            inputs = sensor_noise
        elif inputs == "actuator noise":
            inputs = actuator_noise
        if not (isinstance(inputs, list) and inputs and all(isinstance(i, str) for i in inputs)):
            raise ModelError("inputs must be a list of input names", file=source, key=f"{key}.inputs",
                             expected='["structure_x", "pos*_noise", ...], "sensor noise" or "actuator noise"')
        inputs = _expand(inputs, system, source, f"{key}.inputs")
        own = all(i in sensor_noise + actuator_noise for i in inputs)
        has_spectrum = bool({"asd", "file", "standard"} & set(table))
        if not has_spectrum and not own:
            raise ModelError("needs a spectrum (asd or file): only sensor and actuator noise inputs "
                             "have their own", file=source, key=key)
        sources.append(Source(name, inputs, _spectrum(table, key, source, path.parent) if has_spectrum else None))
    band = data.get("band_hz", [0.1, 100.0])
    if not (isinstance(band, list) and len(band) == 2 and all(isinstance(b, (int, float)) and not isinstance(b, bool)
                                                               and 0 < b < np.inf for b in band) and band[0] < band[1]):
        raise ModelError(f"band_hz = {str(band)[:40]}", file=source, key="band_hz",
                         expected="[low, high] in Hz, 0 < low < high")
    points = data.get("points", 400)
    if isinstance(points, bool) or not isinstance(points, int) or not 2 <= points <= MAX_POINTS:
        raise ModelError(f"points = {str(points)[:40]}", file=source, key="points",
                         expected=f"a whole number of frequencies from 2 to {MAX_POINTS}")
    closed = data.get("closed", True)
    if not isinstance(closed, bool):
        raise ModelError(f"closed = {str(closed)[:40]}", file=source, key="closed", expected="true or false")
    return BudgetSpec(data["target"], sources, closed, (float(band[0]), float(band[1])), points,
                      _requirement(data["requirement"], source, path.parent) if "requirement" in data else None,
                      source)


def _requirement(table: dict, source: str, folder: Path) -> Spectrum:
    """The requirement curve, NaN outside [from_hz, to_hz] (where it does not apply)."""
    if not isinstance(table, dict):
        raise ModelError("is not a table", file=source, key="requirement", expected="[requirement]")
    band = {k: table.get(k) for k in ("from_hz", "to_hz")}
    for k, v in band.items():
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0):
            raise ModelError(f"{v!r} is not a frequency", file=source, key=f"requirement.{k}", expected="Hz > 0")
    curve = _spectrum({k: v for k, v in table.items() if k not in band}, "requirement", source, folder)
    low, high = band["from_hz"] or 0.0, band["to_hz"] or np.inf
    return Spectrum(lambda f: np.where((f >= low) & (f <= high), curve(f), np.nan))


def _expand(patterns: list[str], system: System, source: str, key: str) -> list[str]:
    """Input names, with shell patterns (``pos1_*_noise``) matched against the model's
    inputs in their order; a pattern that matches nothing is an error."""
    names = system.input_names()
    out: list[str] = []
    for pattern in patterns:
        if not any(c in pattern for c in "*?["):
            out.append(pattern)
            continue
        matched = [n for n in names if fnmatchcase(n, pattern)]
        if not matched:
            raise ModelError(f"the pattern {pattern!r} matches no input", file=source, key=key,
                             expected="a pattern of input names (idwb signals MODEL)")
        out += [n for n in matched if n not in out]
    return out


def builtin_budget(model_name: str) -> Path | None:
    return builtin.path("budgets", model_name)
