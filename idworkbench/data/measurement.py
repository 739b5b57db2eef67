"""Measured MIMO transfer functions: the data type, its files, and the H1 estimate.

A :class:`TransferData` holds ``response[f, output, input]`` with channel names and
units, the coherence, the number of averages and, per point, the relative standard
uncertainty of the estimate, as DTT reports it (Bendat & Piersol, eq. 9.90):

    sigma = sqrt(1 - gamma^2) / (|gamma| sqrt(2 n_avg))

which is the standard deviation of ln|H| and of the phase (rad) alike, for small
errors. It reads and writes HDF5 (self-describing, lossless), and imports plain text
and MATLAB files; :func:`h1_estimate` turns input and output time series into one.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
import scipy.signal

from ..errors import DataError, unknown_name
from ..limits import check_allocation

FORMAT = "idworkbench.TransferData/1"
COHERENCE_RESOLUTION = 1.2e-7   # of a coherence stored in single precision, as DTT stores it


@dataclass(frozen=True)
class TransferData:
    """Transfer functions measured (or simulated) from ``inputs`` to ``outputs``."""

    frequency_hz: np.ndarray          # (F,)
    response: np.ndarray              # (F, O, I) complex, output units per input unit
    outputs: list[str]
    inputs: list[str]
    uncertainty: np.ndarray           # (F, O, I) relative standard uncertainty (1 = 100 %)
    coherence: np.ndarray | None = None   # (F, O, I), 0..1
    averages: int | None = None
    output_units: list[str] = field(default_factory=list)
    input_units: list[str] = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    source: str | None = field(default=None, compare=False, repr=False)   # the file it was read from

    def __post_init__(self):
        """Data that cannot be judged is refused here, for every reader alike; a
        point with a non-finite or zero response, or an infinite uncertainty, is kept
        but unusable (:attr:`usable`)."""
        file = self.source or self.metadata.get("source")
        for name in ("frequency_hz", "response", "uncertainty", "coherence"):
            if getattr(self, name) is not None:
                value = np.asarray(getattr(self, name))
                if value.dtype.kind not in "biufc":
                    raise DataError(f"{name} holds {value.dtype.kind == 'U' and 'text' or value.dtype} values",
                                    file=file, key=name, expected="numbers")
                object.__setattr__(self, name, value)
        for key, names in (("outputs", self.outputs), ("inputs", self.inputs)):
            if not all(isinstance(n, str) for n in names):
                raise DataError(f"{key} holds a name that is not text: {next(n for n in names if not isinstance(n, str))!r}",
                                file=file, key=key, expected="channel names as text")
            twice = sorted({n for n in names if list(names).count(n) > 1})
            if twice:
                raise DataError(f"channel {twice[0]!r} appears more than once in the {key}", file=file, key=key,
                                expected="each channel once (a second column of one channel would be fitted twice)")
        f = self.frequency_hz.astype(float)
        if f.ndim != 1 or len(f) == 0:
            raise DataError(f"no frequencies (an array of shape {f.shape})" if f.ndim != 1 else "no frequencies",
                            file=file, key="frequency_hz", expected="at least one frequency, in a 1-d array")
        shape = (len(f), len(self.outputs), len(self.inputs))
        for name in ("response", "uncertainty", "coherence"):
            value = getattr(self, name)
            if value is not None and value.shape != shape:
                raise DataError(f"{name} has shape {value.shape}", file=file, key=name,
                                expected=f"(frequencies, outputs, inputs) = {shape}")
        bad = np.flatnonzero(~np.isfinite(f) | (f <= 0))
        if len(bad):
            raise DataError(f"frequency point {bad[0] + 1} of {len(f)} is {f[bad[0]]:g} Hz", file=file,
                            key="frequency_hz", expected="finite, positive frequencies", point=int(bad[0]))
        back = np.flatnonzero(np.diff(f) <= 0)
        if len(back):
            k = back[0]
            raise DataError(f"frequency point {k + 2} ({f[k + 1]:g} Hz) does not follow point {k + 1} "
                            f"({f[k]:g} Hz)", file=file, key="frequency_hz",
                            expected="strictly increasing frequencies (sorted, no duplicates)", point=int(k + 1))
        sigma = self.uncertainty
        wrong = np.isnan(sigma) | (sigma <= 0)
        if wrong.any():
            raise DataError(f"uncertainty {sigma[wrong][0]:g} {self._at(wrong)}", file=file, key="uncertainty",
                            expected="positive relative uncertainties (inf for an unmeasured point)",
                            point=int(np.nonzero(wrong)[0][0]))
        if self.coherence is not None:
            c = self.coherence
            wrong = (np.isfinite(c) & ((c <= 0) | (c > 1))) | (np.isnan(c) & np.isfinite(sigma)) | np.isinf(c)
            if wrong.any():
                raise DataError(f"coherence {c[wrong][0]:g} {self._at(wrong)}", file=file, key="coherence",
                                expected="coherence in (0, 1] (unknown, NaN, only where a point is unmeasured)",
                                point=int(np.nonzero(wrong)[0][0]))
        if self.averages is not None and not self.averages >= 1:
            raise DataError(f"{self.averages} averages", file=file, key="averages", expected="at least 1")

    def _at(self, mask: np.ndarray) -> str:
        """Where the first True of a (F, O, I) mask is, in words."""
        k, o, i = (int(x[0]) for x in np.nonzero(mask))
        return f"at {self.frequency_hz[k]:g} Hz (point {k + 1}), channel {self.outputs[o]} <- {self.inputs[i]}"

    @property
    def usable(self) -> np.ndarray:
        """(F, O, I) True where a point carries information: a finite, nonzero
        response with a finite uncertainty."""
        h = self.response
        return np.isfinite(h) & (h != 0) & np.isfinite(self.uncertainty)

    def __str__(self) -> str:
        f = self.frequency_hz
        return (f"TransferData: {len(self.outputs)} outputs x {len(self.inputs)} inputs, "
                f"{len(f)} frequencies {f.min():.3g}-{f.max():.3g} Hz"
                + (f", {self.averages} averages" if self.averages else "")
                + f"; median uncertainty {np.median(self.uncertainty):.2%}"
                + (" (assumed: the file gives no coherence and averages)"
                   if self.metadata.get("assumed_uncertainty") else "")
                + (f"; {self.metadata['coherence_above_1_points']} lines with a coherence above 1, unused"
                   if self.metadata.get("coherence_above_1_points") else ""))

    def frd(self) -> control.FrequencyResponseData:
        """The measured response as python-control frequency-response data with the
        channel names (frequencies in rad/s, as python-control keeps them)."""
        return control.FrequencyResponseData(np.moveaxis(self.response, 0, -1), 2 * np.pi * self.frequency_hz,
                                             inputs=list(self.inputs), outputs=list(self.outputs))

    def channel(self, output: str, input: str) -> tuple[np.ndarray, np.ndarray]:
        """(response, uncertainty) of one output / input pair."""
        o, i = self.outputs.index(output), self.inputs.index(input)
        return self.response[:, o, i], self.uncertainty[:, o, i]

    def select(self, outputs: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
               band_hz: tuple[float, float] | None = None) -> TransferData:
        outputs = list(outputs or self.outputs)
        inputs = list(inputs or self.inputs)
        for what, names, known in (("output", outputs, self.outputs), ("input", inputs, self.inputs)):
            missing = [n for n in names if n not in known]
            if missing:
                raise unknown_name(f"{what} in the data", missing[0], known, file=self.source or self.metadata.get("source"))
        o = [list(self.outputs).index(n) for n in outputs]
        i = [list(self.inputs).index(n) for n in inputs]
        keep = np.ones(len(self.frequency_hz), bool) if band_hz is None else \
            (self.frequency_hz >= band_hz[0]) & (self.frequency_hz <= band_hz[1])

        def cut(x):
            return None if x is None else x[keep][:, o][:, :, i]
        units_o = [self.output_units[k] for k in o] if self.output_units else []
        units_i = [self.input_units[k] for k in i] if self.input_units else []
        return TransferData(self.frequency_hz[keep], cut(self.response), outputs, inputs,
                            cut(self.uncertainty), cut(self.coherence), self.averages, units_o, units_i,
                            dict(self.metadata), self.source)

    # --- files -----------------------------------------------------------------------
    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write an HDF5 file (never over an existing file unless ``overwrite``)."""
        import h5py
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; choose a new name (measurements are never overwritten)")
        with h5py.File(path, "w") as h5:
            h5.attrs["format"] = FORMAT
            h5.attrs["metadata"] = json.dumps(self.metadata)
            h5["frequency_hz"] = self.frequency_hz
            h5["response"] = self.response
            h5["uncertainty"] = self.uncertainty
            if self.coherence is not None:
                h5["coherence"] = self.coherence
            if self.averages is not None:
                h5.attrs["averages"] = self.averages
            for key in ("outputs", "inputs", "output_units", "input_units"):
                h5.attrs[key] = json.dumps(getattr(self, key))
        return path

    @classmethod
    def read_hdf5(cls, path: Path) -> TransferData:
        """Read a file written by :meth:`save` (any kind of file:
        :func:`idworkbench.data.files.load_measurement`)."""
        import h5py
        try:
            with h5py.File(path, "r") as h5:
                stated = h5.attrs.get("format")
                if not (isinstance(stated, str) and stated == FORMAT):
                    raise DataError(f"not an idworkbench measurement (format {str(stated)[:40]!r})",
                                    file=str(path), expected=FORMAT)
                missing = [k for k in ("frequency_hz", "response", "uncertainty") if k not in h5] + \
                          [k for k in ("outputs", "inputs", "output_units", "input_units", "metadata")
                           if k not in h5.attrs]
                if missing:
                    raise DataError(f"lacks {', '.join(missing)}", file=str(path),
                                    expected="an HDF5 file written by TransferData.save")
                arrays = {k: _h5_array(h5, k, path) for k in ("frequency_hz", "response", "uncertainty", "coherence")
                          if k in h5}
                names = {k: _h5_json(h5, k, path, list) for k in ("outputs", "inputs", "output_units", "input_units")}
                return cls(arrays["frequency_hz"], arrays["response"], names["outputs"], names["inputs"],
                           arrays["uncertainty"], arrays.get("coherence"), _h5_averages(h5, path),
                           names["output_units"], names["input_units"], _h5_json(h5, "metadata", path, dict),
                           source=str(path))
        except OSError as exc:
            raise DataError(f"cannot read {path} as HDF5: {exc}", file=str(path),
                             expected="an HDF5 file written by TransferData.save, or .txt/.csv/.mat") from None


def _h5_array(h5, name: str, path: Path) -> np.ndarray:
    """A numeric dataset, its size checked before it is read (a compressed dataset of a
    few KB can expand to GiB: a 6.7 KB file had asked for 7.45 GiB)."""
    import h5py
    item = h5[name]
    if not isinstance(item, h5py.Dataset) or item.dtype.kind not in "biufc":
        raise DataError(f"'{name}' is {'a group' if isinstance(item, h5py.Group) else f'of type {item.dtype}'}",
                        file=str(path), key=name, expected="a numeric dataset, as TransferData.save writes")
    check_allocation(f"dataset '{name}' of {path}", item.size, item.dtype.itemsize, key=name,
                     expected="a measurement of a size a workbench can hold")
    return item[()]


def _h5_json(h5, name: str, path: Path, kind: type):
    """A JSON attribute of the expected kind (a list of names, or the metadata table)."""
    try:
        value = json.loads(h5.attrs[name])
    except (TypeError, ValueError) as err:
        raise DataError(f"attribute '{name}' is not JSON text: {type(err).__name__}", file=str(path), key=name,
                        expected="the JSON TransferData.save writes") from None
    if not isinstance(value, kind) or (kind is list and not all(isinstance(v, str) for v in value)):
        held = "a list holding more than names" if isinstance(value, list) else f"JSON {type(value).__name__}"
        raise DataError(f"attribute '{name}' is {held}", file=str(path), key=name,
                        expected="a list of names (text)" if kind is list else "a JSON object")
    return value


def _h5_averages(h5, path: Path) -> int | None:
    if "averages" not in h5.attrs:
        return None
    value = h5.attrs["averages"]
    if not (np.ndim(value) == 0 and np.issubdtype(np.asarray(value).dtype, np.integer) and value >= 1):
        raise DataError(f"attribute 'averages' is {str(value)[:40]!r}", file=str(path), key="averages",
                        expected="a whole number of averages, at least 1")
    return int(value)


def uncertainty_from_coherence(coherence: np.ndarray, averages: int) -> np.ndarray:
    """Relative standard uncertainty of an H1 estimate (Bendat & Piersol 9.90); a
    point without coherence (NaN or 0: nothing was excited there) is unmeasured, inf.
    A coherence of 1 (a digital channel against its own drive) is known only to
    :data:`COHERENCE_RESOLUTION`, which bounds the uncertainty from below."""
    gamma2 = np.asarray(coherence, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.sqrt(np.maximum(1 - gamma2, COHERENCE_RESOLUTION) / (2 * averages * gamma2))
    return np.where(np.isfinite(gamma2) & (gamma2 > 0), sigma, np.inf)


def h1_estimate(inputs: np.ndarray, outputs: np.ndarray, fs: float, *, nperseg: int,
                input_names: Sequence[str], output_names: Sequence[str], excited: Sequence[int] | None = None,
                window: str = "hann", overlap: float = 0.5, metadata: dict | None = None) -> TransferData:
    """H1 = S_yx / S_xx and coherence from records (samples x channels), Welch-averaged
    (Hann windows, 50 % overlap by default; for periodic excitation one-period
    rectangular segments without overlap are exact); ``excited[k]`` is the index of
    the input that record k drives (one injection at a time, as DTT does).

    ``inputs`` has shape (records, samples, n_inputs), ``outputs`` (records, samples,
    n_outputs); with one record that drives all inputs at once, pass excited=None and
    the estimate is the MIMO H1 (S_yx S_xx^-1)."""
    records = inputs.shape[0]
    n_in, n_out = inputs.shape[2], outputs.shape[2]
    noverlap = int(round(overlap * nperseg))
    spectral = dict(fs=fs, nperseg=nperseg, noverlap=noverlap, window=window)
    f, _ = scipy.signal.welch(inputs[0, :, 0], **spectral)
    response = np.zeros((len(f), n_out, n_in), complex)
    coherence = np.zeros((len(f), n_out, n_in))
    segments = (inputs.shape[1] - noverlap) // (nperseg - noverlap)
    with np.errstate(divide="ignore", invalid="ignore"):      # unexcited lines: 0 / 0
        for k in range(records):
            if excited is None:
                _mimo_h1(inputs[k], outputs[k], spectral, response, coherence)
                continue
            i = excited[k]
            x = inputs[k, :, i]
            _, sxx = scipy.signal.welch(x, **spectral)
            for o in range(n_out):
                _, syx = scipy.signal.csd(x, outputs[k, :, o], **spectral)
                _, syy = scipy.signal.welch(outputs[k, :, o], **spectral)
                response[:, o, i] = syx / sxx          # scipy's csd(x, y) is conj(X) Y: S_yx
                coherence[:, o, i] = np.abs(syx) ** 2 / (sxx * syy)
    keep = f > 0
    # an unexcited line has no coherence (0 / 0); rounding can put a perfect one above 1
    coherence = np.where(np.isfinite(coherence) & (coherence > 0), np.minimum(coherence, 1.0), np.nan)[keep]
    return TransferData(f[keep], response[keep], list(output_names), list(input_names),
                        uncertainty_from_coherence(coherence, segments), coherence, segments,
                        metadata=dict(metadata or {}, fs=fs, nperseg=nperseg))


def read_time_series(path: str | Path, sample_rate: float, inputs: Sequence[int],
                     outputs: Sequence[int]) -> TransferData:
    """The MIMO H1 estimate from the columns of a time-series matrix (samples x
    channels; a ``.mat`` file holding one matrix, or text). ``inputs`` and ``outputs``
    are 1-based column numbers, as data sets document them; the segment length is the
    largest power of two within one second and an eighth of the record."""
    path = Path(path)
    if not path.is_file():
        raise DataError("no such time-series file", file=str(path))
    if path.suffix == ".mat":
        import scipy.io
        from scipy.io.matlab import MatReadError
        try:
            mat = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
        except (ValueError, MatReadError) as err:
            raise DataError(f"cannot read it as a MATLAB file: {err}", file=str(path)) from None
        if len(mat) != 1:
            raise DataError(f"holds {len(mat)} variables", file=str(path), expected="one samples x channels matrix")
        series = np.asarray(next(iter(mat.values())))
    else:
        try:
            series = np.loadtxt(path, ndmin=2)
        except ValueError as err:
            raise DataError(f"cannot read the columns: {err}", file=str(path), expected="numeric columns") from None
    if not inputs or not outputs:
        raise DataError("time series need input and output columns", file=str(path),
                         expected="1-based column numbers for the inputs and the outputs")
    bad = [c for c in list(inputs) + list(outputs) if not 1 <= int(c) <= series.shape[1]]
    if bad:
        raise DataError(f"no column {bad[0]}: the file has {series.shape[1]} columns", file=str(path), key="columns",
                        expected=f"1-based columns from 1 to {series.shape[1]}")
    if len(series) < 64:
        raise DataError(f"{len(series)} samples", file=str(path), expected="at least 64 samples per channel")
    u, y = series[:, [int(c) - 1 for c in inputs]], series[:, [int(c) - 1 for c in outputs]]
    nperseg = min(len(series) // 8, int(sample_rate))
    return h1_estimate(u[None], y[None], sample_rate, nperseg=2 ** int(np.log2(nperseg)),
                       input_names=[f"col{c}" for c in inputs], output_names=[f"col{c}" for c in outputs])


def _mimo_h1(x: np.ndarray, y: np.ndarray, spectral: dict, response: np.ndarray, coherence: np.ndarray) -> None:
    """H1 = S_yx S_xx^-1 for inputs driven together; the coherence stored for every
    input of an output is that output's multiple coherence (S_yx S_xx^-1 S_xy / S_yy)."""
    n_in, n_out = x.shape[1], y.shape[1]
    sxx = np.stack([np.stack([scipy.signal.csd(x[:, a], x[:, b], **spectral)[1] for b in range(n_in)], -1)
                    for a in range(n_in)], -2)                    # f x in x in, [a, b] = E conj(Xa) Xb
    syx = np.stack([np.stack([scipy.signal.csd(x[:, a], y[:, o], **spectral)[1] for a in range(n_in)], -1)
                    for o in range(n_out)], -2)                   # f x out x in
    syy = np.stack([scipy.signal.welch(y[:, o], **spectral)[1] for o in range(n_out)], -1)
    # S_yx[o, a] = sum_b H[o, b] S_xx[a, b], i.e. S_xx H^T = S_yx^T
    h = np.linalg.solve(sxx, np.swapaxes(syx, -1, -2)).swapaxes(-1, -2)
    response[:] = h
    explained = np.real(np.einsum("foi,foi->fo", h, np.conj(syx)))
    coherence[:] = (explained / syy)[:, :, None]
