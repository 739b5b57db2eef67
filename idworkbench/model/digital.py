"""Digital filters of a measurement chain: Foton filter modules, read with python-foton.

A LIGO front end runs each filter module as up to ten switchable sections (FM1 to
FM10), each a cascade of second-order sections at the module's sample rate. A
chain names the file, the module and the sections that were on when the data was
taken::

    foton = { file = "H1SUSETMX.txt", module = "ETMX_L1_COILOUTF_UL", filters = [1, 3] }

The sections are read once, when the model is read, as python-foton gives them (where
a file's design string and the coefficients the front end runs differ, python-foton
takes the coefficients), and evaluated at z = exp(2 pi i f / rate).
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError, unknown_name

SECTIONS = 10          # a Foton module's FM1 ... FM10


@dataclass(frozen=True)
class FotonFilter:
    """The product of a Foton module's chosen sections at its sample rate."""

    file: str                          # as resolved when read (an absolute path)
    module: str
    filters: tuple[int, ...]           # FM numbers, 1 to 10
    rate_hz: float = field(compare=False)
    sos: tuple[tuple[float, ...], ...] = field(compare=False, repr=False)   # rows b0 b1 b2 a0 a1 a2

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        """Complex response at ``freq_hz`` (Hz; below the Nyquist frequency)."""
        zi = np.exp(-2j * np.pi * np.asarray(freq_hz, dtype=float) / self.rate_hz)     # z^-1
        h = np.ones(zi.shape, complex)
        for b0, b1, b2, a0, a1, a2 in self.sos:
            h *= (b0 + zi * (b1 + zi * b2)) / (a0 + zi * (a1 + zi * a2))
        return h


def read_foton_filter(path: str | Path, module: str, filters: tuple[int, ...]) -> FotonFilter:
    """Module ``module`` of the Foton file at ``path`` with sections ``filters`` on.
    Errors say what is wrong (no such file, module or section) in the caller's terms:
    the caller locates them in its model file."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"no Foton file {path}", expected="the path of a Foton filter file (relative to the "
                                                           "model file)")
    bad = [n for n in filters if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= SECTIONS]
    if not filters or bad:
        raise ModelError(f"filters {list(filters)} are not FM numbers", expected=f"FM numbers 1 to {SECTIONS}, "
                                                                              "the sections that were on")
    try:
        import foton
    except ImportError:
        raise ModelError("reading a Foton file needs python-foton (pip install python-foton)") from None
    with _quiet():        # the library prints its own notes about design strings to the terminal
        try:
            file = foton.FilterFile(str(path), create_if_not_exist=False, read_only=True)
            names = list(file.keys())
        except Exception as err:        # a C++ library: its errors have no common type
            raise ModelError(f"python-foton cannot read {path}: {err}", expected="a Foton filter file") from None
        if module not in names:
            err = unknown_name(f"module in the Foton file {path.name}", module, names)
            raise ModelError(err.message, expected=err.expected)
        chosen = file[module]
        rate = float(chosen.rate)
        sos = []
        for n in filters:
            section = chosen[n - 1]
            rows = np.atleast_2d(np.asarray(section.get_sos(), dtype=float))
            if rows.size == 0 or not (section.design or "").strip():
                raise ModelError(f"FM{n} of {module} in {path.name} is empty",
                                 expected="the FM numbers of sections that hold a filter")
            sos.extend(tuple(float(x) for x in row) for row in rows)
    if not (np.isfinite(rate) and rate > 1):
        raise ModelError(f"module {module} of {path.name} has sample rate {rate:g} Hz",
                         expected="a file with its '# SAMPLING RATE' line")
    return FotonFilter(str(path.resolve()), module, tuple(filters), rate, tuple(sos))


@contextlib.contextmanager
def _quiet():
    """Standard output and error of the C++ library sent nowhere while it runs."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(os.devnull, "w") as null:
        try:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
