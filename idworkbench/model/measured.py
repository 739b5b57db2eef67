"""A measured frequency response as a chain element: a loop's open-loop gain that
was measured, not modelled, read from a DTT text export (one line per frequency:
frequency in Hz, real part, imaginary part)::

    loop = { file = "2020-01-03_H1_DARM_OLGTF_LF_SS_A_DARMIN2_B_DARMIN1_tf.txt", sign = -1 }

``sign = -1`` where the file holds -G (DTT's IN1 / IN2 of a loop whose excitation is
added between them is -G). Between its lines the response is interpolated in log
frequency, its log-magnitude and its unwrapped phase each linearly (a loop gain is
smooth on a log axis, as its measurement is spaced); beyond its first and last lines
it is held at their values, so the file must span the band it is used over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError


@dataclass(frozen=True)
class MeasuredResponse:
    """A response measured at ``frequency_hz`` (Hz, increasing), times ``sign``."""

    file: str                           # as resolved when read (an absolute path)
    sign: float
    frequency_hz: tuple[float, ...] = field(compare=False, repr=False)
    values: tuple[complex, ...] = field(compare=False, repr=False)

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        """The response at ``freq_hz`` (Hz): interpolated, held beyond the file's ends."""
        f0, h0 = np.asarray(self.frequency_hz), np.asarray(self.values)
        x = np.log(np.clip(np.asarray(freq_hz, dtype=float), f0[0], f0[-1]))
        magnitude = np.interp(x, np.log(f0), np.log(np.abs(h0)))
        phase = np.interp(x, np.log(f0), np.unwrap(np.angle(h0)))
        return self.sign * np.exp(magnitude + 1j * phase)


def read_measured_response(path: str | Path, sign: float = 1.0) -> MeasuredResponse:
    """The response in the text file at ``path`` (Hz, real, imaginary per line; '#'
    starts a comment). Errors name the file and the line, in the caller's terms."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"no measured response {path}", expected="the path of a text file of frequency (Hz), "
                                                                  "real, imaginary (relative to the model file)")
    if isinstance(sign, bool) or sign not in (1, -1):
        raise ModelError(f"sign {sign!r}", expected="1, or -1 where the file holds -G")
    rows = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        text = line.split("#")[0].strip()
        if not text:
            continue
        try:
            row = [float(v) for v in text.split()]
        except ValueError:
            row = []
        if len(row) != 3 or not np.all(np.isfinite(row)) or row[0] <= 0 or row[1:] == [0.0, 0.0]:
            raise ModelError(f"{path}:{number}: {text[:60]!r}",
                             expected="three finite numbers: a frequency > 0 Hz, the real and the imaginary part "
                                      "(not both 0)")
        if rows and row[0] <= rows[-1][0]:
            raise ModelError(f"{path}:{number}: frequency {row[0]:g} Hz after {rows[-1][0]:g} Hz",
                             expected="frequencies increasing line by line")
        rows.append(row)
    if len(rows) < 2:
        raise ModelError(f"{path} has {len(rows)} lines of numbers", expected="at least two frequencies")
    table = np.array(rows)
    return MeasuredResponse(str(path.resolve()), float(sign), tuple(table[:, 0]),
                            tuple(table[:, 1] + 1j * table[:, 2]))
