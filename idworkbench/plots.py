"""Plots a scientist would put in a talk: log-log axes with units, legends, shared axes."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def figure(rows: int = 1, *, height: float = 3.0, sharex: bool = True):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, 1, figsize=(7.0, height * rows), sharex=sharex, squeeze=False,
                             constrained_layout=True)
    return fig, axes[:, 0]


def bode(freqs_hz: np.ndarray, responses: Sequence[np.ndarray], labels: Sequence[str], *,
         unit: str = "", title: str = "", path: str | Path | None = None):
    """Magnitude (log-log) and phase (degrees) of one or more responses on shared axes."""
    fig, (mag, phase) = figure(2, height=2.8)
    for h, label in zip(responses, labels):
        line, = mag.loglog(freqs_hz, np.abs(h), label=label)
        phase.semilogx(freqs_hz, np.degrees(np.angle(h)), color=line.get_color())
    mag.set_ylabel(f"magnitude [{unit}]" if unit else "magnitude")
    phase.set_ylabel("phase [deg]")
    phase.set_yticks([-180, -90, 0, 90, 180])
    phase.set_xlabel("frequency [Hz]")
    for ax in (mag, phase):
        ax.grid(True, which="both", alpha=0.3)
    if title:
        mag.set_title(title)
    mag.legend(loc="best", fontsize="small")
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig
