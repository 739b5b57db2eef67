"""Controllers exported for the real-time system and for other tools.

- :func:`discretize`: each SISO element (control output, measurement) of a controller
  as discrete second-order sections at the sample rate (16384 Hz by default), by the
  bilinear transform with every root pre-warped, with the worst magnitude and phase
  error against the continuous design up to a tenth of the sample rate;
- :func:`write_foton`: a LIGO Foton filter file: per element a module with the
  continuous element as a comment (a zpk string, roots in Hz, Foton's "n"
  normalization), and per filter its SOS coefficient lines with the same sections as
  its ``# DESIGN`` string (what Foton checks the coefficients against), at most 10
  sections per filter (Foton's limit) and the filters FM1..FM10 of a module, further
  modules when larger. An unstable filter, which Foton does not load, is said so in
  the file;
- :func:`write_controller`: JSON, MATLAB ``.mat`` or numpy ``.npz`` with the
  continuous state-space matrices, the signal names and the discrete sections.

Existing files are never overwritten.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
import scipy.linalg as sla
import scipy.signal as sig

from .errors import SynthesisError
from .verify import Controller

SAMPLE_RATE = 16384.0
SECTIONS_PER_FILTER = 10
FILTERS_PER_MODULE = 10
EXTRA_TAPS = 3          # FIR taps that absorb the bilinear warping far above the roots


@dataclass(frozen=True)
class DiscreteFilter:
    """One SISO element as second-order sections (scipy's sos layout: b0 b1 b2 a0 a1 a2)."""

    output: str
    input: str
    sos: np.ndarray
    sample_rate: float
    zeros_s: np.ndarray           # continuous roots (rad/s) of the design
    poles_s: np.ndarray
    gain_s: float
    max_magnitude_error: float    # relative, up to sample_rate / 10
    max_phase_error_deg: float

    def response(self, freq_hz) -> np.ndarray:
        _, h = sig.sosfreqz(self.sos, worN=np.asarray(freq_hz, float), fs=self.sample_rate)
        return h


def element_zpk(k: Controller, out: int, inp: int, rtol: float = 1e-7):
    """Zeros, poles (rad/s) and gain of one element; pole-zero pairs that cancel (the
    states this element does not see) are removed."""
    a, b, c, d = k.A, k.B[:, [inp]], k.C[[out], :], k.D[out, inp]
    n = a.shape[0]
    poles = np.linalg.eigvals(a) if n else np.zeros(0)
    if n:
        pencil_a = np.block([[a, b], [c, np.atleast_2d(d)]])
        pencil_e = sla.block_diag(np.eye(n), 0.0)
        z = sla.eigvals(pencil_a, pencil_e)
        zeros = z[np.isfinite(z) & (np.abs(z) < 1e12 * max(1, np.abs(poles).max()))]
    else:
        zeros = np.zeros(0)
    zeros, poles = list(zeros), list(poles)
    kept_z = []
    for zz in zeros:
        j = min(range(len(poles)), key=lambda i: abs(poles[i] - zz), default=None)
        if j is not None and abs(poles[j] - zz) <= rtol * max(1.0, abs(zz)):
            poles.pop(j)
        else:
            kept_z.append(zz)
    zeros, poles = _conjugate_clean(np.array(kept_z)), _conjugate_clean(np.array(poles))
    # the gain from the response at a frequency away from every root
    w = 0.37 * (np.abs(np.concatenate([zeros, poles, [1.0]])).max() + 1.0)
    h = (c @ np.linalg.solve(1j * w * np.eye(n) - a, b))[0, 0] + d if n else d
    shape = np.prod(1j * w - zeros) / np.prod(1j * w - poles)
    gain = float(np.real(h / shape)) if shape != 0 else 0.0
    return zeros, poles, gain


def _conjugate_clean(r: np.ndarray) -> np.ndarray:
    """Exact conjugate pairs (rounding leaves them slightly unpaired)."""
    real = r[np.abs(r.imag) <= 1e-9 * np.maximum(1, np.abs(r))].real
    upper = r[r.imag > 1e-9 * np.maximum(1, np.abs(r))]
    return np.concatenate([real, upper, upper.conj()]).astype(complex)


def _warp(roots: np.ndarray, fs: float) -> np.ndarray:
    """Pre-warp every root's frequency (as Foton does), so the bilinear transform puts each
    at its own frequency, Q unchanged; roots at or above Nyquist are left as they are."""
    f = np.abs(roots) / (2 * np.pi)
    scale = np.ones_like(f)
    ok = (f > 0) & (f < 0.45 * fs)
    scale[ok] = np.tan(np.pi * f[ok] / fs) / (np.pi * f[ok] / fs)
    return roots * scale


def _bilinear(roots: np.ndarray, fs: float) -> np.ndarray:
    return (1 + roots / (2 * fs)) / (1 - roots / (2 * fs))


def discretize(k: Controller, sample_rate: float = SAMPLE_RATE) -> list[DiscreteFilter]:
    """Every nonzero element of ``k`` as discrete second-order sections.

    Poles and zeros go through the bilinear transform, each pre-warped to its own
    frequency. The bilinear transform would put the zeros of a strictly proper element
    (its excess poles) at Nyquist, which costs about 3 % of
    magnitude per excess pole at a tenth of the sample rate; instead those zeros, and
    the zeros above a tenth of the sample rate, are a polynomial fitted (linear least
    squares on the relative error) to the continuous response up to an eighth of the
    sample rate. The worst errors up to a tenth are reported."""
    fs = sample_rate
    band = np.logspace(-2, np.log10(fs / 10), 600)
    fit_band = np.logspace(-1, np.log10(fs / 8), 400)
    cont = k.response(band)
    cont_fit = k.response(fit_band)
    names_o = k.outputs or tuple(f"u{x}" for x in range(k.C.shape[0]))
    names_i = k.inputs or tuple(f"y{x}" for x in range(k.B.shape[1]))
    out = []
    for i in range(k.C.shape[0]):
        for j in range(k.B.shape[1]):
            if not np.any(np.abs(cont[:, i, j]) > 0):
                continue
            z, p, g = element_zpk(k, i, j)
            # zeros above the band join the fit: pre-warping one at a few kHz moves it by
            # several per cent, which shows as a droop inside the band
            slow = z[np.abs(z) < 2 * np.pi * fs / 10]
            zd, pd = _bilinear(_warp(slow, fs), fs), _bilinear(_warp(p, fs), fs)
            core = _zpk_response(zd, pd, 1.0, fit_band, fs)
            excess = len(p) - len(slow)
            ratio = cont_fit[:, i, j] / core
            # E(z) = sum_q e_q z^(excess - q), q = 0 .. excess + EXTRA_TAPS: the excess zeros
            # plus a short FIR tail (its poles sit at z = 0), which absorbs the warping
            # of the response far above the roots; no delay is added
            zz = np.exp(2j * np.pi * fit_band / fs)
            basis = np.stack([zz ** (excess - q) for q in range(excess + EXTRA_TAPS + 1)],
                             axis=1) / ratio[:, None]
            lhs = np.vstack([basis.real, basis.imag])
            rhs = np.concatenate([np.ones(len(fit_band)), np.zeros(len(fit_band))])
            e = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
            ze = np.roots(e)
            zd_all = np.concatenate([zd, ze])
            pd = np.concatenate([pd, np.zeros(EXTRA_TAPS)])
            kd = float(e[0])
            sos = sig.zpk2sos(zd_all, pd, kd, pairing="nearest") if len(pd) else np.array([[kd, 0, 0, 1, 0, 0]])
            _, hd = sig.sosfreqz(sos, worN=band, fs=fs)
            hc = cont[:, i, j]
            mag = np.abs(np.abs(hd) / np.abs(hc) - 1)
            ph = np.abs(np.degrees(np.angle(hd / hc)))
            out.append(DiscreteFilter(names_o[i], names_i[j], sos, fs, z, p, g,
                                      float(mag.max()), float(ph.max())))
    return out


def _zpk_response(z, p, k, freq_hz, fs):
    w = np.exp(2j * np.pi * np.asarray(freq_hz) / fs)
    return k * np.prod(w[:, None] - z[None, :], axis=1) / np.prod(w[:, None] - p[None, :], axis=1)


# ---------------------------------------------------------------------------------------
def _continuous_design(f: DiscreteFilter) -> str:
    """The continuous element as a zpk string in Foton's conventions, for the reader
    of the file: roots in Hz (a stable root at s = -2 pi f is written f), every
    complex root with its conjugate, the 'n' normalization (each factor unity at DC; a
    root at zero is s / 2 pi), every root, also those at or above Nyquist."""
    all_z, all_p = np.asarray(f.zeros_s, complex), np.asarray(f.poles_s, complex)
    nz, npl = all_z[np.abs(all_z) > 0], all_p[np.abs(all_p) > 0]
    gain = f.gain_s * np.real(np.prod(-nz) / np.prod(-npl))      # of every root: 'n' factors
    gain *= (2 * np.pi) ** ((len(all_z) - len(nz)) - (len(all_p) - len(npl)))
    fmt = lambda roots: ";".join(_hz(r) for r in roots)                           # noqa: E731
    return f'zpk([{fmt(all_z)}],[{fmt(all_p)}],{gain:.10g},"n")'


def _hz(root_s: complex) -> str:
    f = -root_s / (2 * np.pi)          # Foton: a stable root at s = -2 pi f is written f
    if abs(f.imag) < 1e-12 * max(1, abs(f)):
        return f"{f.real:.10g}"
    return f"{f.real:.10g}{'+' if f.imag >= 0 else '-'}i*{abs(f.imag):.10g}"


def _sos_design(gain: float, norm: np.ndarray) -> str:
    """The filter's sections as Foton's design string ``sos(k, [b1; b2; a1; a2; ...])``,
    the same numbers as its coefficient lines: Foton rebuilds exactly these, so it finds
    no mismatch between design and coefficients (an s-plane zpk cannot hold the fitted
    part, and Foton's own discretization of one differs from ours by up to 4.6 deg
    below 1 kHz; a zroots design it re-pairs into other sections, which it calls a
    mismatch)."""
    values = "; ".join(f"{x:.16e}" for sec in norm for x in (sec[1], sec[2], sec[4], sec[5]))
    return f"sos({gain:.16e}, [{values}])"


def check_foton_prefix(prefix: str) -> str:
    """A Foton module name prefix: letters, digits and underscores, from a letter (a
    space or a ';' in a module name breaks the file)."""
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", prefix):
        raise SynthesisError(f"Foton module prefix {prefix!r}: letters, digits and underscores only, "
                             "starting with a letter")
    return prefix


def write_foton(filters: list[DiscreteFilter], path: str | Path, prefix: str = "CTRL") -> Path:
    """A Foton filter file with one module per element (``PREFIX_OUTPUT_INPUT``; other
    characters of the signal names than letters, digits and underscores become
    underscores)."""
    check_foton_prefix(prefix)
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; choose another name")
    if not filters:
        raise SynthesisError("nothing to write: the controller has no nonzero element")
    fs = filters[0].sample_rate
    bases = [re.sub(r"[^A-Z0-9_]", "_", f"{prefix}_{f.output}_{f.input}".upper()) for f in filters]
    for k, base in enumerate(bases):      # "a-b" and "a_b" (or "A" and "a") would be one module twice
        if base in bases[:k]:
            first = filters[bases.index(base)]
            raise SynthesisError(f"elements {first.output} <- {first.input} and {filters[k].output} <- "
                                 f"{filters[k].input} would both be the Foton module {base}: give the signals "
                                 "names that differ in letters or digits, not only in case or punctuation")
    blocks, modules = [], []
    for f, base in zip(filters, bases):
        chunks = [f.sos[i:i + SECTIONS_PER_FILTER] for i in range(0, len(f.sos), SECTIONS_PER_FILTER)]
        for m in range(0, len(chunks), FILTERS_PER_MODULE):
            name = base if m == 0 else f"{base}_{m // FILTERS_PER_MODULE + 1}"
            modules.append(name)
            blocks.append("#" * 80 + f"\n### {name:<74} ###\n" + "#" * 80)
            for slot, sections in enumerate(chunks[m:m + FILTERS_PER_MODULE]):
                b0 = np.where(sections[:, 0] != 0, sections[:, 0], 1.0)
                gain = np.prod(b0 / sections[:, 3])
                norm = np.hstack([sections[:, :3] / b0[:, None], sections[:, 3:] / sections[:, [3]]])
                if m == 0 and slot == 0:     # the continuous element, for the reader
                    blocks.append(f"# CONTINUOUS {name} {_continuous_design(f)}")
                if np.any(np.abs(sig.sos2zpk(sections)[1]) >= 1):
                    blocks.append(f"# {name}: poles outside the unit circle: Foton does not load an unstable "
                                  "filter (design a stable controller)")
                else:
                    blocks.append(f"# DESIGN   {name} {slot} {_sos_design(gain, norm)}")
                lines = []
                for s_i, sec in enumerate(norm):
                    coef = f"{sec[4]:.16e} {sec[5]:.16e} {sec[1]:.16e} {sec[2]:.16e}"
                    if s_i == 0:
                        lines.append(f"{name} {slot} 21 {len(norm)} 0 0 hinf{slot} {gain:.16e} {coef}")
                    else:
                        lines.append(" " * 30 + coef)
                blocks.append("\n".join(lines))
    header = ["# FILTERS FOR ONLINE SYSTEM", "#", f"# MODULES {' '.join(modules)}", "#",
              f"# SAMPLING RATE {fs:g}", "#"]
    path.write_text("\n".join(header + blocks) + "\n")
    return path


def read_foton(path: str | Path) -> dict[str, list[np.ndarray]]:
    """The SOS of each module's filters (a small reader, for checking files we write)."""
    out: dict[str, list[np.ndarray]] = {}
    lines = Path(path).read_text().splitlines()
    i = 0
    while i < len(lines):
        tok = lines[i].split()
        if len(tok) == 12 and not tok[0].startswith("#"):
            name, order, gain = tok[0], int(tok[3]), float(tok[7])
            coefs = [tok[8:12]] + [lines[i + 1 + j].split()[:4] for j in range(order - 1)]
            sos = np.array([[1, float(b1), float(b2), 1, float(a1), float(a2)] for a1, a2, b1, b2 in coefs])
            sos[0, :3] *= gain
            out.setdefault(name, []).append(sos)
            i += order
        else:
            i += 1
    return out


def write_controller(k: Controller, path: str | Path, *, sample_rate: float = SAMPLE_RATE,
                     summary: dict | None = None) -> Path:
    """The controller as ``.json``, ``.mat`` or ``.npz`` (continuous A, B, C, D, names,
    and the discrete sections of each element)."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; choose another name")
    filters = discretize(k, sample_rate)
    data = {"A": k.A, "B": k.B, "C": k.C, "D": k.D, "inputs": list(k.inputs), "outputs": list(k.outputs),
            "sample_rate": sample_rate}
    if path.suffix == ".json":
        path.write_text(json.dumps({
            **{m: np.asarray(data[m]).tolist() for m in "ABCD"}, "inputs": data["inputs"],
            "outputs": data["outputs"], "sample_rate": sample_rate, "design": summary or {},
            "sos": [{"output": f.output, "input": f.input, "sos": f.sos.tolist(),
                     "max_magnitude_error": f.max_magnitude_error,
                     "max_phase_error_deg": f.max_phase_error_deg} for f in filters]}, indent=1))
    elif path.suffix in (".mat", ".npz"):
        sos = {f"sos_{f.output}_{f.input}": f.sos for f in filters}
        arrays = {**{m: np.asarray(data[m]) for m in "ABCD"}, "inputs": np.array(data["inputs"]),
                  "outputs": np.array(data["outputs"]), "sample_rate": sample_rate, **sos}
        if path.suffix == ".mat":
            scipy.io.savemat(path, arrays)
        else:
            np.savez(path, **arrays)
    else:
        raise SynthesisError(f"{path}: unknown controller file type {path.suffix!r} "
                         "(expected .json, .mat or .npz; .txt is a Foton file, see write_foton)")
    return path


FORMATS = ("foton", "json", "mat", "npz")


def export_controller(k: Controller, format: str, path: str | Path, *, sample_rate: float = SAMPLE_RATE,
                      prefix: str = "CTRL", summary: dict | None = None) -> dict:
    """Write the controller in one of :data:`FORMATS` (never over an existing file) and
    return what was written: the file, and for Foton the number of elements and the
    worst magnitude and phase error of the discrete filters."""
    if format not in FORMATS:
        raise SynthesisError(f"unknown export format {format!r}; formats: {', '.join(FORMATS)}")
    warning = ({"warning": f"the controller itself has {k.unstable_poles} unstable pole(s): it diverges whenever "
                           "a loop is opened or saturates" + (", and Foton does not load its unstable filters"
                                                              if format == "foton" else "")
                           + " (design it with a stable controller required: stable_controller=True, "
                              "--stable-controller on the command line)"}
               if k.unstable_poles else {})
    if format == "foton":
        filters = discretize(k, sample_rate)
        write_foton(filters, path, prefix=prefix)
        return {"format": "foton", "file": str(path), "elements": len(filters),
                "max_magnitude_error": max(f.max_magnitude_error for f in filters),
                "max_phase_error_deg": max(f.max_phase_error_deg for f in filters), **warning}
    if Path(path).suffix != f".{format}":
        raise SynthesisError(f"{path}: the {format} export writes a .{format} file")
    write_controller(k, path, sample_rate=sample_rate, summary=summary)
    return {"format": format, "file": str(path), **warning}
