"""A measurement file of any kind the workbench reads, by its extension: its own HDF5
(:meth:`~idworkbench.data.measurement.TransferData.save`), text and MATLAB tables
(:mod:`idworkbench.data.readers`), DTT's XML (:mod:`idworkbench.data.dtt`). Here,
outside the readers, so that none of them imports another."""

from __future__ import annotations

from pathlib import Path

from ..errors import DataError
from .dtt import read_dtt
from .measurement import TransferData
from .readers import read_mat, read_text


def load_measurement(path: str | Path) -> TransferData:
    """The measurement in ``path``: .txt, .csv, .dat and .mat tables, .xml (DTT), else
    the workbench's HDF5."""
    if not isinstance(path, (str, Path)):
        raise DataError(f"a measurement is named by a file path, not {type(path).__name__} {path!r}",
                        expected="the path of a measurement file")
    path = Path(path)
    if not path.exists():
        raise DataError("no such measurement file", file=str(path))
    if path.is_dir():
        raise DataError("is a folder", file=str(path), expected="a measurement file")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        return read_mat(path)
    if suffix in (".txt", ".csv", ".dat"):
        return read_text(path)
    if suffix == ".xml":
        return read_dtt(path)
    return TransferData.read_hdf5(path)
