"""LIGO DTT (diaggui) XML files, read through ``dttxml``'s access layer.

Three kinds of measurement:

- **swept sine**: DTT stores the transfer functions (TF) and coherences (COH);
- **broadband (FFT)**: DTT stores power and cross spectra (PSD, CSD) and coherences;
  the transfer function is CSD(B, A) / PSD(A) (``dttxml.DiagAccess.xfer`` does it);
- **spectra**: PSDs alone, read as amplitude spectral densities (:func:`read_dtt_spectrum`).

For transfer functions the excitations (DTT's A channels: the swept sine's, or for a
broadband measurement the channels named ``..._EXC``, or those asked for) are the
inputs and every other channel an output. Reference traces (``NAME(REF0)`` ...) are
listed in the metadata, never mixed into the data.

Only lines where the excitation was present carry information. A line is marked
unmeasured (infinite uncertainty, so it is neither fitted nor counted) where

- in a broadband measurement, the excitation's own spectrum is below
  :data:`EXCITED_LEVEL` of its 99th percentile (the excitation channel reads back a
  floor 100-1000 times below the injected band), or
- the coherence is below what ``averages`` averages of unrelated signals reach with
  probability :data:`NULL_PROBABILITY` (1 - p^(1 / (n - 1)) for a magnitude-squared
  coherence).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError
from .measurement import TransferData, uncertainty_from_coherence

NULL_PROBABILITY = 0.01
COHERENCE_ROUNDING = 1e-5   # how far above 1 a float32 coherence of a perfect line can round
EXCITED_LEVEL = 0.1
REFERENCE = re.compile(r"\(REF\d+\)$")


def _access(path: Path):
    import dttxml
    if not path.is_file():
        raise DataError("no such DTT file", file=str(path))
    try:
        return dttxml.DiagAccess(str(path))
    except Exception as exc:     # dttxml raises whatever its XML parser or reader hit
        raise DataError(f"cannot read it as a DTT XML file: {exc}", file=str(path),
                        expected="a diaggui .xml export") from None


def _live(names) -> list[str]:
    return sorted(str(n) for n in names if not REFERENCE.search(str(n)))


def references(path: str | Path) -> list[str]:
    """The names of the reference traces a DTT file holds (listed, never read as data)."""
    acc = _access(Path(path))
    return sorted({str(n) for result in acc.results.values() for n in result if REFERENCE.search(str(n))})


def null_coherence(averages: int, probability: float = NULL_PROBABILITY) -> float:
    """The coherence that unrelated signals exceed with ``probability`` after
    ``averages`` averages (magnitude-squared coherence)."""
    return 1.0 - probability ** (1.0 / max(averages - 1, 1))


def read_dtt(path: str | Path, inputs: Sequence[str] | None = None) -> TransferData:
    """Every transfer function of a swept-sine or broadband DTT measurement, from the
    excitations (or ``inputs``) to every other channel."""
    path = Path(path)
    acc = _access(path)
    results = acc.results
    swept = _live(results.get("TF", {}))
    broadband = _live(results.get("CSD", {}))
    if not swept and not broadband:
        kinds = ", ".join(sorted(results)) or "nothing"
        raise DataError(f"holds no transfer-function measurement (it holds {kinds})", file=str(path),
                        expected="a swept-sine (TF) or broadband (PSD, CSD) measurement; "
                                 "spectra alone read with read_dtt_spectrum")
    channels = swept or broadband
    every = set(channels)
    for name in channels:
        every |= set(_live(results["TF" if swept else "CSD"][name].channelB_inv))
    if inputs is None:
        excitations = [c for c in channels if c.endswith("_EXC")]
        inputs = excitations or channels[:1]
    unknown = [c for c in inputs if c not in every]
    if unknown:
        raise DataError(f"no channel {', '.join(unknown)} in the measurement", file=str(path), key="inputs",
                        expected=f"among {', '.join(sorted(every))}")
    outputs = sorted(every - set(inputs))
    f, averages = _frequencies(acc, outputs[0], inputs[0], path)
    keep = f > 0                        # DTT's broadband results start with the DC line
    response = np.full((int(keep.sum()), len(outputs), len(inputs)), np.nan, complex)
    coherence = np.full(response.shape, np.nan)
    for i, name_in in enumerate(inputs):
        for o, name_out in enumerate(outputs):
            h, gamma2, count = _transfer_function(acc, name_out, name_in, f, path)
            response[:, o, i], coherence[:, o, i] = h[keep], gamma2[keep]
            averages = min(averages, count)
    coherence = np.where(np.isfinite(coherence) & (coherence > 0), coherence, np.nan)
    # float32 coherences of a perfect line round above 1 by a few 1e-7; beyond that the
    # value is no coherence (a real DARM loop file reaches 2.0), so the uncertainty of
    # that line is unknown: clipped to 1, it had been given the smallest of all
    impossible = coherence > 1 + COHERENCE_ROUNDING
    coherence = np.where(impossible, np.nan, np.minimum(coherence, 1.0))
    sigma = uncertainty_from_coherence(coherence, averages)
    unmeasured = ~(coherence > null_coherence(averages)) & ~impossible
    if not swept:
        for i, name_in in enumerate(inputs):
            drive = _read(lambda: np.asarray(acc.asd(name_in).asd, dtype=float).ravel(), path,
                          f"the power spectrum of the excitation {name_in}")
            if drive.shape != f.shape:
                raise DataError(f"the power spectrum of {name_in} has {drive.size} points where its transfer "
                                f"functions have {f.size}", file=str(path), key=name_in)
            unmeasured[:, :, i] |= (drive[keep] < EXCITED_LEVEL * np.percentile(drive[keep], 99))[:, None]
    sigma = np.where(unmeasured | impossible, np.inf, sigma)
    return TransferData(f[keep], response, outputs, list(inputs), sigma, coherence, averages,
                        metadata={"source": str(path), "format": "DTT XML",
                                  "kind": "swept sine" if swept else "broadband",
                                  "references": references(path), "unmeasured_points": int(unmeasured.sum()),
                                  "coherence_above_1_points": int(impossible.sum())})


def _read(get, path: Path, what: str):
    """What dttxml returns for ``what``, or an error naming it: a file that lacks a
    result or holds a wrong point count makes dttxml raise KeyError or IndexError."""
    try:
        return get()
    except (KeyError, IndexError, ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise DataError(f"cannot read {what} ({type(exc).__name__}: {str(exc)[:80]})", file=str(path),
                        expected="a complete diaggui export: each result with as many points as its header "
                                 "says, and the coherences (and for broadband the power spectra) beside "
                                 "the transfer functions") from None


def _frequencies(acc, name_out: str, name_in: str, path: Path) -> tuple[np.ndarray, int]:
    first = _read(lambda: acc.xfer(name_out, name_in), path, f"the transfer function {name_out} / {name_in}")
    return (_read(lambda: np.asarray(first.FHz, dtype=float).ravel(), path, f"the frequencies of {name_out} / {name_in}"),
            _read(lambda: int(first.averages), path, f"the averages of {name_out} / {name_in}"))


def _transfer_function(acc, name_out: str, name_in: str, f: np.ndarray, path: Path):
    """Response, coherence and averages of one pair, each checked against ``f``."""
    what = f"the transfer function {name_out} / {name_in}"
    x = _read(lambda: acc.xfer(name_out, name_in), path, what)
    freqs = _read(lambda: np.asarray(x.FHz, dtype=float).ravel(), path, f"the frequencies of {what}")
    if len(freqs) != len(f) or not np.allclose(freqs, f):
        raise DataError(f"{name_out} / {name_in} was measured on other frequencies", file=str(path))
    h = _read(lambda: np.asarray(x.xfer, complex).ravel(), path, what)
    gamma2 = _read(lambda: np.asarray(x.coh, float).ravel(), path, f"the coherence of {name_out} / {name_in}")
    for values, name in ((h, what), (gamma2, f"the coherence of {name_out} / {name_in}")):
        if values.shape != f.shape:
            raise DataError(f"{name} has {values.size} points where its frequencies are {f.size}", file=str(path))
    return h, gamma2, _read(lambda: int(x.averages), path, f"the averages of {what}")


@dataclass(frozen=True)
class MeasuredSpectrum:
    """A measured amplitude spectral density (channel units per sqrt(Hz))."""

    frequency_hz: np.ndarray
    asd: np.ndarray
    channel: str
    metadata: dict = field(default_factory=dict)


def read_dtt_spectrum(path: str | Path, channel: str | None = None) -> MeasuredSpectrum:
    """The ASD of one channel of a DTT file's power spectra (the only one, or
    ``channel``); the DC line is left out."""
    path = Path(path)
    acc = _access(path)
    names = _live(acc.results.get("PSD", {}))
    if not names:
        raise DataError("holds no power spectrum", file=str(path), expected="a DTT spectrum measurement (PSD)")
    if channel is None:
        if len(names) > 1:
            raise DataError(f"holds {len(names)} spectra", file=str(path), key="channel",
                            expected=f"one of {', '.join(names)} named")
        channel = names[0]
    if channel not in names:
        raise DataError(f"no spectrum of {channel}", file=str(path), key="channel",
                        expected=f"one of {', '.join(names)}")
    spectrum = acc.asd(channel)
    f = np.asarray(spectrum.FHz, dtype=float)
    asd = np.asarray(spectrum.asd, dtype=float).ravel()
    keep = f > 0
    return MeasuredSpectrum(f[keep], asd[keep], channel,
                            {"source": str(path), "averages": int(spectrum.averages), "references": references(path)})
