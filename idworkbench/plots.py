"""Plots a scientist would put in a talk: log-log axes with units, legends, shared axes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def figure(rows: int = 1, *, height: float = 3.0, sharex: bool = True):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, 1, figsize=(7.0, height * rows), sharex=sharex, squeeze=False,
                             constrained_layout=True)
    return fig, axes[:, 0]


def _save_and_close(fig, path: Path) -> None:
    """For plots written to files and not returned: an open figure would stay in
    pyplot's registry for the life of the process."""
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=130)
    plt.close(fig)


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


def comparison_plots(comparison, folder: Path, channels: int = 4) -> list[Path]:
    """Bode overlays of the worst channels with their normalized residual, the map of
    chi2 per point over output x input, and chi2 against frequency."""
    import matplotlib.colors
    folder.mkdir(parents=True, exist_ok=True)
    data = comparison.data
    f = data.frequency_hz
    paths = []
    for k, ch in enumerate(comparison.worst_channels(channels)):
        o, i = data.outputs.index(ch.output), data.inputs.index(ch.input)
        fig, (mag, phase, res) = figure(3, height=2.4)
        h_d, h_m = data.response[:, o, i], comparison.model_response[:, o, i]
        sigma = data.uncertainty[:, o, i]
        mag.loglog(f, np.abs(h_d), ".", ms=3, label="data", color="black")
        mag.fill_between(f, np.abs(h_d) * np.exp(-sigma), np.abs(h_d) * np.exp(sigma), color="0.8",
                         label="data +-1 sigma")
        mag.loglog(f, np.abs(h_m), label="model", color="tab:red")
        phase.semilogx(f, np.degrees(np.angle(h_d)), ".", ms=3, color="black")
        phase.semilogx(f, np.degrees(np.angle(h_m)), color="tab:red")
        res.semilogx(f, np.abs(comparison.residual[:, o, i]) / np.sqrt(2), color="tab:blue")
        res.axhline(1.0, color="0.5", ls="--", lw=1, label="noise level")
        res.set_yscale("log")
        unit = f"{data.output_units[o]}/{data.input_units[i]}" if data.output_units else ""
        mag.set_ylabel(f"magnitude [{unit}]" if unit else "magnitude")
        phase.set_ylabel("phase [deg]")
        res.set_ylabel("|residual| / sigma")
        res.set_xlabel("frequency [Hz]")
        mag.set_title(f"{ch.input} -> {ch.output}: chi2/point {ch.chi2_per_point:.3g}")
        for ax in (mag, phase, res):
            ax.grid(True, which="both", alpha=0.3)
        mag.legend(fontsize="small")
        res.legend(fontsize="small")
        path = folder / f"bode_{k + 1}_{ch.input}_to_{ch.output}.png"
        _save_and_close(fig, path)
        paths.append(path)

    chi2 = np.array([[np.mean(np.abs(comparison.residual[:, o, i]) ** 2 / 2)
                      for i in range(len(data.inputs))] for o in range(len(data.outputs))])
    fig, (ax,) = figure(1, height=4.5)
    image = ax.imshow(chi2, norm=matplotlib.colors.LogNorm(vmin=max(chi2.min(), 0.1), vmax=max(chi2.max(), 1.0)),
                      cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(data.inputs)), data.inputs, rotation=45, ha="right")
    ax.set_yticks(range(len(data.outputs)), data.outputs)
    ax.set_xlabel("input")
    ax.set_ylabel("output")
    ax.set_title("chi2 per point, model vs data")
    fig.colorbar(image, ax=ax, label="chi2 per point (1 = noise level)")
    path = folder / "error_map.png"
    _save_and_close(fig, path)
    paths.append(path)

    fig, (ax,) = figure(1, height=3.2)
    per_f = np.mean(np.abs(comparison.residual) ** 2 / 2, axis=(1, 2))
    ax.loglog(f, per_f, color="tab:blue", label="model vs data")
    ax.axhline(1.0, color="0.5", ls="--", label="noise level")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("chi2 per point")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    path = folder / "error_vs_frequency.png"
    _save_and_close(fig, path)
    paths.append(path)
    return paths


def error_history(history, path: str | Path | None = None):
    """chi2 per point after each step of compare - diagnose - add - refit, falling."""
    fig, (ax,) = figure(1, height=3.2, sharex=False)
    steps = [h["step"] for h in history]
    chi2 = [h["chi2_after"] for h in history]
    ax.semilogy(steps, chi2, "o-", color="tab:blue", label="model vs data")
    ax.axhline(1.0, color="0.5", ls="--", label="noise level")
    for h in history[1:]:
        ax.annotate("\n".join(h["effects"]), (h["step"], h["chi2_after"]), textcoords="offset points",
                    xytext=(6, 6), fontsize="x-small")
    ax.set_xticks(steps)
    ax.set_xlabel("fit step (effects added)")
    ax.set_ylabel("chi2 per point")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig
