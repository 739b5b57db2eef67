"""Imports of measured transfer functions from plain text and MATLAB files.

Text: one transfer function in columns, frequency (Hz) then real and imaginary parts,
or magnitude and phase (degrees) when the header says 'mag' and 'phase'; an optional
fourth column is the coherence (with ``# averages: N`` in the header). The header may
name the channels: ``# output: geo_v1`` and ``# input: vc_v1`` (default ``out``,
``in``; a channel map renames them too).

MATLAB: variables ``f`` (or ``freq``, ``frequency_hz``), ``H`` (frequencies x outputs
x inputs, or a column), and optionally ``coherence``, ``averages``, ``outputs`` and
``inputs`` (character arrays or cell arrays of names).

A bad value is reported with the file and the line (text) or the variable (MATLAB).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from .measurement import TransferData, uncertainty_from_coherence

ASSUMED_UNCERTAINTY = 0.01     # relative, for a file without coherence: said in the metadata


def read_text(path: Path) -> TransferData:
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"cannot read the file: {err}", file=str(path)) from None
    header = [line.lstrip("#").strip() for line in text.splitlines() if line.lstrip().startswith("#")]
    words = " ".join(header).lower()
    named = {m.group(1).lower(): m.group(2) for h in header
             if (m := re.match(r"(output|input)\s*:\s*(\S+)", h, re.IGNORECASE))}
    delimiter = "," if path.suffix.lower() == ".csv" else None
    rows, lines = [], []
    for number, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        try:
            rows.append([float(x) for x in (body.split(delimiter) if delimiter else body.split())])
        except ValueError:
            raise DataError(f"not numbers: {body[:60]!r}", file=str(path), line=number,
                            expected="numeric columns: frequency, real, imag [, coherence]") from None
        lines.append(number)
    if not rows:
        raise DataError("holds no data rows", file=str(path), expected="frequency, real, imag [, coherence]")
    widths = {len(r) for r in rows}
    if len(widths) != 1 or min(widths) < 3:
        k = next(k for k, r in enumerate(rows) if len(r) != len(rows[0]) or len(r) < 3)
        raise DataError(f"{len(rows[k])} columns", file=str(path), line=lines[k],
                        expected="the same 3 or 4 columns on every line: frequency, real, imag [, coherence]")
    data = np.array(rows)
    f = data[:, 0]
    if "mag" in words and "phase" in words:
        h = data[:, 1] * np.exp(1j * np.radians(data[:, 2]))
    else:
        h = data[:, 1] + 1j * data[:, 2]
    averages = _averages(text, path)
    coherence = data[:, 3][:, None, None] if data.shape[1] > 3 else None
    if coherence is not None and not averages:
        raise DataError("a coherence column, but no number of averages to weigh it by", file=str(path),
                        expected="a header line '# averages: N' (the averages the coherence was estimated from)")
    if coherence is not None:
        sigma = uncertainty_from_coherence(coherence, averages)
    else:
        sigma = np.full((len(f), 1, 1), ASSUMED_UNCERTAINTY)
    try:
        return TransferData(f, h[:, None, None], [named.get("output", "out")], [named.get("input", "in")], sigma,
                            coherence, averages, metadata={"source": str(path),
                                                           "assumed_uncertainty": coherence is None})
    except DataError as err:
        raise err.located(line=lines[err.point] if err.point is not None else None) from None


def _averages(text: str, path: Path) -> int | None:
    """The ``# averages: N`` header, checked: a header that says averages but no whole
    number of them at least 1 is an error at its line, not a header to ignore."""
    for number, line in enumerate(text.splitlines(), 1):
        comment = line.split("#", 1)[1] if "#" in line else ""
        match = re.match(r"\s*averages\s*:\s*(.*)", comment, re.IGNORECASE)
        if match:
            value = match.group(1).strip()
            if not re.fullmatch(r"\d+", value) or int(value) < 1:
                raise DataError(f"averages {value[:20]!r}", file=str(path), line=number,
                                expected="'# averages: N', a whole number at least 1")
            return int(value)
    return None


def _names(value) -> list[str]:
    """Names from a MATLAB character array or cell array (nested object arrays)."""
    out = []
    for item in np.ravel(value):
        if isinstance(item, np.ndarray):
            out.extend(_names(item) if item.dtype == object else ["".join(map(str, np.ravel(item))).strip()])
        else:
            out.append(str(item).strip())
    return out


def read_mat(path: Path) -> TransferData:
    import scipy.io
    from scipy.io.matlab import MatReadError
    path = Path(path)
    try:
        mat = scipy.io.loadmat(path, squeeze_me=False)
    except (OSError, ValueError, NotImplementedError, MatReadError) as err:
        raise DataError(f"cannot read it as a MATLAB file: {err}", file=str(path)) from None
    f = next((mat[k].ravel() for k in ("f", "freq", "frequency_hz") if k in mat), None)
    h = next((mat[k] for k in ("H", "h", "response") if k in mat), None)
    if f is None or h is None:
        raise DataError("lacks the frequency or response variable", file=str(path),
                        expected="variables f (Hz) and H (frequencies x outputs x inputs)")
    if h.size % max(len(f), 1) or h.shape[0] != len(f):
        raise DataError(f"H has shape {h.shape} for {len(f)} frequencies", file=str(path), key="H",
                        expected="frequencies x outputs x inputs")
    h = h.reshape(len(f), -1, 1) if h.ndim < 3 else h
    outputs = _names(mat["outputs"]) if "outputs" in mat else [f"out{k}" for k in range(h.shape[1])]
    inputs = _names(mat["inputs"]) if "inputs" in mat else [f"in{k}" for k in range(h.shape[2])]
    for key, names, size in (("outputs", outputs, h.shape[1]), ("inputs", inputs, h.shape[2])):
        if len(names) != size:
            raise DataError(f"{len(names)} names for {size} channels", file=str(path), key=key,
                            expected=f"{size} names")
    coherence = mat["coherence"].reshape(h.shape).astype(float) if "coherence" in mat else None
    averages = int(np.ravel(mat["averages"])[0]) if "averages" in mat else None
    sigma = (uncertainty_from_coherence(coherence, averages) if coherence is not None and averages
             else np.full(h.shape, ASSUMED_UNCERTAINTY))
    return TransferData(f.astype(float), h.astype(complex), outputs, inputs, sigma, coherence, averages,
                        metadata={"source": str(path), "assumed_uncertainty": coherence is None})
