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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import control
import numpy as np
import scipy.signal

from ..errors import ModelError

FORMAT = "idworkbench.TransferData/1"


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

    def __post_init__(self):
        f, o, i = len(self.frequency_hz), len(self.outputs), len(self.inputs)
        if self.response.shape != (f, o, i):
            raise ValueError(f"response has shape {self.response.shape}, expected (frequencies, outputs, "
                             f"inputs) = {(f, o, i)}")
        if self.uncertainty.shape != (f, o, i):
            raise ValueError(f"uncertainty has shape {self.uncertainty.shape}, expected {(f, o, i)}")

    def __str__(self) -> str:
        f = self.frequency_hz
        return (f"TransferData: {len(self.outputs)} outputs x {len(self.inputs)} inputs, "
                f"{len(f)} frequencies {f.min():.3g}-{f.max():.3g} Hz"
                + (f", {self.averages} averages" if self.averages else "")
                + f"; median uncertainty {np.median(self.uncertainty):.2%}")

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
               band_hz: tuple[float, float] | None = None) -> "TransferData":
        outputs = list(outputs or self.outputs)
        inputs = list(inputs or self.inputs)
        o = [self.outputs.index(n) for n in outputs]
        i = [self.inputs.index(n) for n in inputs]
        keep = np.ones(len(self.frequency_hz), bool) if band_hz is None else \
            (self.frequency_hz >= band_hz[0]) & (self.frequency_hz <= band_hz[1])

        def cut(x):
            return None if x is None else x[keep][:, o][:, :, i]
        units_o = [self.output_units[k] for k in o] if self.output_units else []
        units_i = [self.input_units[k] for k in i] if self.input_units else []
        return TransferData(self.frequency_hz[keep], cut(self.response), outputs, inputs,
                            cut(self.uncertainty), cut(self.coherence), self.averages, units_o, units_i,
                            dict(self.metadata))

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
    def load(cls, path: str | Path) -> "TransferData":
        """Read a file written by :meth:`save`, or import .txt/.csv/.mat/.xml (DTT) by extension."""
        path = Path(path)
        if not path.exists():
            raise ModelError(f"no measurement file {path}", file=str(path))
        if path.suffix.lower() in (".txt", ".csv", ".dat"):
            return read_text(path)
        if path.suffix.lower() == ".mat":
            return read_mat(path)
        if path.suffix.lower() == ".xml":
            return read_dtt(path)
        import h5py
        try:
            with h5py.File(path, "r") as h5:
                if h5.attrs.get("format") != FORMAT:
                    raise ModelError(f"not an idworkbench measurement (format {h5.attrs.get('format')!r})",
                                     file=str(path), expected=FORMAT)
                coherence = h5["coherence"][()] if "coherence" in h5 else None
                averages = int(h5.attrs["averages"]) if "averages" in h5.attrs else None
                names = {k: json.loads(h5.attrs[k]) for k in ("outputs", "inputs", "output_units", "input_units")}
                return cls(h5["frequency_hz"][()], h5["response"][()], names["outputs"], names["inputs"],
                           h5["uncertainty"][()], coherence, averages, names["output_units"],
                           names["input_units"], json.loads(h5.attrs["metadata"]))
        except OSError as exc:
            raise ModelError(f"cannot read {path} as HDF5: {exc}", file=str(path),
                             expected="an HDF5 file written by TransferData.save, or .txt/.csv/.mat") from None


def uncertainty_from_coherence(coherence: np.ndarray, averages: int) -> np.ndarray:
    """Relative standard uncertainty of an H1 estimate (Bendat & Piersol 9.90)."""
    gamma2 = np.clip(coherence, 1e-12, 1.0)
    return np.sqrt((1 - gamma2) / (2 * averages * gamma2))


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
    return TransferData(f[keep], response[keep], list(output_names), list(input_names),
                        uncertainty_from_coherence(coherence[keep], segments), coherence[keep], segments,
                        metadata=dict(metadata or {}, fs=fs, nperseg=nperseg))


def read_time_series(path: str | Path, sample_rate: float, inputs: Sequence[int],
                     outputs: Sequence[int]) -> TransferData:
    """The MIMO H1 estimate from the columns of a time-series matrix (samples x
    channels; a ``.mat`` file holding one matrix, or text). ``inputs`` and ``outputs``
    are 1-based column numbers, as data sets document them; the segment length is the
    largest power of two within one second and an eighth of the record."""
    path = Path(path)
    if path.suffix == ".mat":
        import scipy.io
        mat = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
        if len(mat) != 1:
            raise ModelError(f"holds {len(mat)} variables", file=str(path), expected="one samples x channels matrix")
        series = np.asarray(next(iter(mat.values())))
    else:
        series = np.loadtxt(path, ndmin=2)
    if not inputs or not outputs:
        raise ModelError("time series need input and output columns", file=str(path),
                         expected="1-based column numbers for the inputs and the outputs")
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


def read_text(path: Path, output: str | None = None, input: str | None = None) -> TransferData:
    """A single transfer function from columns: frequency, then real and imaginary
    parts, or magnitude and phase (degrees) if the header says 'mag' / 'phase';
    an optional fourth column is the coherence (with '# averages: N' in the header)."""
    text = path.read_text()
    header = " ".join(line.lstrip("#").strip().lower() for line in text.splitlines() if line.startswith("#"))
    try:
        data = np.loadtxt(path, comments="#", delimiter="," if path.suffix == ".csv" else None, ndmin=2)
    except ValueError as exc:
        raise ModelError(f"cannot read the columns of {path}: {exc}", file=str(path),
                         expected="numeric columns: frequency, real, imag [, coherence]") from None
    if data.shape[1] < 3:
        raise ModelError(f"{path} has {data.shape[1]} columns", file=str(path),
                         expected="frequency, real, imag (or magnitude, phase) [, coherence]")
    f = data[:, 0]
    if "mag" in header and "phase" in header:
        h = data[:, 1] * np.exp(1j * np.radians(data[:, 2]))
    else:
        h = data[:, 1] + 1j * data[:, 2]
    averages = None
    for token in header.split("averages:")[1:]:
        averages = int(token.split()[0])
    coherence = data[:, 3][:, None, None] if data.shape[1] > 3 else None
    if coherence is not None and averages:
        sigma = uncertainty_from_coherence(coherence, averages)
    else:
        sigma = np.full((len(f), 1, 1), 0.01)      # no noise information: 1 % assumed
    return TransferData(f, h[:, None, None], [output or "out"], [input or "in"], sigma, coherence,
                        averages, metadata={"source": str(path), "assumed_uncertainty": coherence is None})


def read_mat(path: Path) -> TransferData:
    """A MATLAB file with variables f (or freq), H (F x O x I, or F x 1), and optionally
    coherence, averages, outputs, inputs."""
    import scipy.io
    mat = scipy.io.loadmat(path, squeeze_me=False)
    f = next((mat[k].ravel() for k in ("f", "freq", "frequency_hz") if k in mat), None)
    h = next((mat[k] for k in ("H", "h", "response") if k in mat), None)
    if f is None or h is None:
        raise ModelError(f"{path} lacks the frequency or response variable", file=str(path),
                         expected="variables f (Hz) and H (frequencies x outputs x inputs)")
    h = h.reshape(len(f), -1, 1) if h.ndim < 3 else h
    outputs = [str(s).strip() for s in np.ravel(mat["outputs"])] if "outputs" in mat else \
        [f"out{k}" for k in range(h.shape[1])]
    inputs = [str(s).strip() for s in np.ravel(mat["inputs"])] if "inputs" in mat else \
        [f"in{k}" for k in range(h.shape[2])]
    coherence = mat["coherence"].reshape(h.shape) if "coherence" in mat else None
    averages = int(np.ravel(mat["averages"])[0]) if "averages" in mat else None
    sigma = (uncertainty_from_coherence(coherence, averages) if coherence is not None and averages
             else np.full(h.shape, 0.01))
    return TransferData(f, h.astype(complex), outputs, inputs, sigma, coherence, averages,
                        metadata={"source": str(path)})


def read_dtt(path: Path) -> TransferData:
    """Transfer functions from a LIGO DTT (diaggui) XML export, through the dttxml
    package: each excitation channel (DTT's channel A) is an input, each response
    channel (B) an output; the coherence and the number of averages give the
    uncertainty. Pairs DTT did not measure are NaN with infinite uncertainty."""
    import dttxml
    try:
        raw = dttxml.dtt_read(str(path))
    except Exception as exc:      # dttxml raises whatever the XML parser or its reader hit
        raise ModelError(f"cannot read {path} as a DTT XML file: {exc}", file=str(path),
                         expected="a diaggui .xml export with transfer-function results") from None
    tfs = raw.results.get("TF", {})
    if not tfs:
        raise ModelError(f"{path} holds no transfer-function results", file=str(path),
                         expected="a DTT swept-sine or broadband transfer-function measurement")
    inputs = sorted(tfs)
    outputs = sorted({b for tf in tfs.values() for b in tf.channelB})
    f = np.asarray(tfs[inputs[0]].FHz, dtype=float)
    response = np.full((len(f), len(outputs), len(inputs)), np.nan, complex)
    coherence = np.full(response.shape, np.nan)
    averages = min(int(tf.averages) for tf in tfs.values())
    for i, name in enumerate(inputs):
        tf = tfs[name]
        if not np.allclose(tf.FHz, f):
            raise ModelError(f"{path}: excitation {name} was measured on other frequencies", file=str(path))
        coh = raw.results.get("COH", {}).get(name)
        for k, out in enumerate(tf.channelB):
            o = outputs.index(out)
            response[:, o, i] = tf.xfer[k]
            if coh is not None and out in coh.channelB_inv:
                coherence[:, o, i] = coh.coherence[coh.channelB_inv[out]]
    measured = np.isfinite(response) & np.isfinite(coherence)
    sigma = np.where(measured, uncertainty_from_coherence(np.nan_to_num(coherence), averages), np.inf)
    return TransferData(f, response, outputs, inputs, sigma, coherence, averages,
                        metadata={"source": str(path), "format": "DTT XML"})
