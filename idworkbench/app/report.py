"""Self-contained HTML reports: every figure embedded as a PNG data URI, no script,
style sheet or font from the network, readable offline.

A :class:`Report` is a list of sections; the section builders below turn the results
of the workbench (a model's modes, a comparison and diagnosis, an identification, a
controller design, a noise budget, a controllability / observability analysis) into
headings, tables and figures. ``reports/`` holds the scripts and ``idwb report`` the
command line that call them.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from ..errors import WorkbenchError

STYLE = """
body { font-family: sans-serif; max-width: 1000px; margin: 2em auto; color: #222; line-height: 1.4; }
h1 { border-bottom: 2px solid #444; } h2 { border-bottom: 1px solid #aaa; margin-top: 2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
figure { margin: 1em 0; } figure img { max-width: 100%; } figcaption { font-size: 0.9em; color: #555; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; }
.verdict { background: #eef6ee; border-left: 4px solid #4a4; padding: 0.5em 1em; }
"""


@dataclass
class Section:
    title: str
    parts: list[str] = field(default_factory=list)

    def text(self, words: str) -> Section:
        self.parts.append(f"<p>{html.escape(words)}</p>")
        return self

    def verdict(self, words: str) -> Section:
        self.parts.append(f'<p class="verdict">{html.escape(words)}</p>')
        return self

    def pre(self, words: str) -> Section:
        self.parts.append(f"<pre>{html.escape(words)}</pre>")
        return self

    def table(self, header: Sequence[str], rows: Sequence[Sequence]) -> Section:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
        body = "".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in rows)
        self.parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        return self

    def figure(self, fig, caption: str) -> Section:
        """Embed a matplotlib figure (closed afterwards) as a PNG data URI."""
        import matplotlib.pyplot as plt
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        data = base64.b64encode(buf.getvalue()).decode("ascii")
        self.parts.append(f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                          f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        return self


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"<td>{value:.4g}</td>"
    if isinstance(value, (int, np.integer)):
        return f"<td>{value}</td>"
    return f'<td class="text">{html.escape(str(value))}</td>'


@dataclass
class Report:
    title: str
    sections: list[Section] = field(default_factory=list)

    def section(self, title: str) -> Section:
        s = Section(title)
        self.sections.append(s)
        return s

    def html(self) -> str:
        stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        toc = "".join(f'<li><a href="#s{i}">{html.escape(s.title)}</a></li>' for i, s in enumerate(self.sections))
        body = "".join(f'<h2 id="s{i}">{html.escape(s.title)}</h2>' + "".join(s.parts)
                       for i, s in enumerate(self.sections))
        return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
                f"<title>{html.escape(self.title)}</title><style>{STYLE}</style></head><body>"
                f"<h1>{html.escape(self.title)}</h1><p>idworkbench report, {stamp}</p>"
                f"<ol>{toc}</ol>{body}</body></html>")

    def write(self, path: str | Path) -> Path:
        """Write the report; an existing file is never overwritten."""
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists; choose another name")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.html(), encoding="utf-8")
        return path


# ---------------------------------------------------------------------------------------
# Section builders
def model_section(report: Report, model, system, *, input: str | None = None, output: str | None = None) -> None:
    from ..physics.mechanics import linearize
    from ..plots import bode
    mech = linearize(model)
    s = report.section(f"Model {model.name}: equilibrium and modes")
    s.text(model.description or "")
    s.text(f"{len(model.stages)} stages, {len(model.springs)} springs, {len(model.sensors)} sensors, "
           f"{len(model.actuators)} actuators, {len(system.loops)} control laws. Equilibrium: "
           f"{mech.equilibrium.iterations} Newton iterations, residual {mech.equilibrium.max_residual:.2g} N.")
    m = mech.modes()
    s.table(["mode", "frequency (Hz)", "damping ratio", "dominant DOF", "share"],
            [(i + 1, float(m.frequency_hz[i]), float(m.damping_ratio[i]), m.dominant[i], float(m.dominant_share[i]))
             for i in range(len(m.frequency_hz))])
    if input and output:
        f = np.logspace(-1, 2, 600)
        curves, labels = [system.response(input, output, f, closed=False)], ["open loop"]
        if system.loops:
            curves.append(system.response(input, output, f))
            labels.append("control laws closed")
        ins, outs = system.signals()
        unit = lambda sigs, name: next((x.unit for x in sigs if x.name == name), "")
        s.figure(bode(f, curves, labels, unit=f"{unit(outs, output)}/{unit(ins, input)}", title=f"{input} -> {output}"),
                 f"Transfer function {input} to {output}.")


def budget_section(report: Report, budget) -> None:
    s = report.section(f"Noise budget at {budget.target}")
    s.pre(str(budget))
    s.figure(budget.plot(), f"Noise budget at {budget.target}: each term, the total (black), the requirement "
                            "(dashed) and the cumulative RMS (dotted).")
    s.table(["term", f"RMS ({budget.unit})"],
            [(n, v) for n, v in budget.to_dict()["terms_rms"].items()] + [("total", float(budget.cumulative_rms[0]))])


def observability_section(report: Report, result) -> None:
    s = report.section("Controllability and observability")
    s.verdict(result.answer())
    groups_a, groups_s = list(result.actuator_groups), list(result.sensor_groups)
    s.text("Strength of each mode from each group, relative to the group's best-controlled (best-observed) "
           "mode; PBH rank decisions on the mode's eigenspace.")
    s.table(["mode", "f (Hz)", "DOF"] + [f"ctrl {g}" for g in groups_a] + [f"obs {g}" for g in groups_s],
            [(m.index, m.frequency_hz, m.dof, *[m.controllability[g] for g in groups_a],
              *[m.observability[g] for g in groups_s]) for m in result.modes])


def review_section(report: Report, review) -> None:
    """The design review (idworkbench.analysis.review): the requirement in words, the
    isolation, the global loop and the drives; the budget and reachability follow as
    their own sections."""
    s = report.section(f"Design review of {review.model}")
    s.verdict(review.requirement_sentence())
    s.pre(review.headline())
    rows = [("states (closed loop, filters included)", review.states),
            ("mechanical modes", review.mechanical_modes),
            (f"isolation {review.ground} -> {review.target} at {review.isolation_hz:g} Hz", review.isolation),
            ("... with the platform loops open", review.isolation_open),
            (f"rms {review.target} ({review.budget.unit})", float(review.budget.cumulative_rms[0]))]
    g = review.global_loop
    if g is not None:
        m = g.margins
        rows += [("global loop unity gain (Hz)", m.unity_gain_hz), ("phase margin (deg)", m.phase_margin_deg),
                 ("gain margin (dB)", m.gain_margin_db), ("gain-reduction margin (dB)", m.gain_reduction_margin_db)]
        rows += [(f"rms drive {d}", v) for d, v in g.drive_rms.items()]
    s.table(["quantity", "value"], rows)
    if review.blends is not None and review.blends.budgets:
        s.figure(review.blends.plot(), "The same budget with the blends hand-set and designed: each target's "
                                       "total ASD, its rms in the legend.")
    budget_section(report, review.budget)
    observability_section(report, review.reach)


def comparison_section(report: Report, comparison, diagnosis=None, history=None) -> None:
    import tempfile

    from ..plots import comparison_plots, error_history
    s = report.section("Comparison with the measurement")
    s.text(f"chi2 per point {comparison.chi2_per_point:.4g} over {comparison.data.response.size} points "
           "(1 is as good as the noise allows).")
    s.table(["input", "output", "chi2 per point"],
            [(c.input, c.output, c.chi2_per_point) for c in comparison.worst_channels(8)])
    with tempfile.TemporaryDirectory() as tmp:
        for p in comparison_plots(comparison, Path(tmp), channels=2):
            s.parts.append(_png(p, f"{p.stem.replace('_', ' ')}"))
    if diagnosis is not None:
        d = report.section("Diagnosis: the missing physical effect")
        d.verdict(diagnosis.verdict)
        d.table(["rank", "effect", "chi2 per point after the fit"],
                [(i + 1, c.effect.name, float(c.chi2_after if c.chi2_after is not None else c.predicted_chi2))
                 for i, c in enumerate(diagnosis.candidates[:8])])
    if history:
        h = report.section("The error falling")
        h.figure(error_history(history), "chi2 per point after each added effect.")


def identification_section(report: Report, result) -> None:
    """A :class:`sysid.modal.ModalIdentification` over a range of orders."""
    s = report.section("Identification (frequency-domain subspace)")
    s.text(f"Order {result.order}: relative FRF error {result.frf_relative_error:.3g}.")
    s.figure(result.plot(), "Stabilization diagram: poles by order, physical ones recurring.")
    s.table(["frequency (Hz)", "damping ratio", "physical"],
            [(float(m.frequency_hz), float(m.damping_ratio), "yes" if ok else "no")
             for m, ok in zip(result.modes, result.physical)])


def control_section(report: Report, plant, design, closed_open: tuple | None = None, filters=None) -> None:
    from ..plots import figure
    s = report.section("Controller design")
    s.pre(f"{plant}\n{design}")
    if closed_open is not None:
        f, pairs = closed_open
        fig, (ax,) = figure(1, height=3.5)
        for label, (before, after) in pairs.items():
            line, = ax.loglog(f, np.abs(before), lw=1, ls="--", label=f"{label}, open loop")
            ax.loglog(f, np.abs(after), color=line.get_color(), lw=1.8, label=f"{label}, closed loop")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("magnitude")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
        s.figure(fig, "Closed-loop against open-loop responses, disturbance to performance output.")
    if filters:
        s.table(["output", "input", "sections", "max |error| (%)", "max phase error (deg)"],
                [(x.output, x.input, len(x.sos), 100 * x.max_magnitude_error, x.max_phase_error_deg)
                 for x in filters])


def _png(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


# ---------------------------------------------------------------------------------------
KINDS = ("model", "compare", "identify", "control", "budget", "observability", "review", "all")
IDENTIFY_ORDERS = range(8, 25, 4)     # the stabilization diagram of an identify report (and the demo's)


def standard_report(kind: str, model_name: str | None, *, data: str | None = None, channel_map=None,
                    spec: str | None = None, input: str | None = None, output: str | None = None) -> Report:
    """The report of one kind (or 'all' the model-only kinds) for a model and, for
    'compare' and 'identify', a measurement file (through ``channel_map``, a
    :class:`idworkbench.data.channelmap.ChannelMap`, when given)."""
    from ..analysis.budget import builtin_budget, compute_budget, read_budget_spec
    from ..analysis.observability import reachability
    from ..analysis.review import builtin_review, read_review_spec, review_design
    from ..errors import ModelError
    from ..model.modelfile import load_model
    from ..system.signals import build
    if kind not in KINDS:
        raise WorkbenchError(f"unknown report kind {kind!r} (expected {', '.join(KINDS)})")
    report = Report(f"{model_name or data}: {kind}")
    model = load_model(model_name) if model_name else None
    system = build(model) if model is not None else None
    if kind in ("compare", "identify") and not data:
        raise ModelError(f"a {kind} report needs a measurement", expected="--data FILE")
    if kind in ("model", "all"):
        model_section(report, model, system, input=input, output=output)
    if kind == "compare":
        from ..data.files import load_measurement
        from ..fitting.compare import compare
        from ..fitting.diagnose import diagnose
        measured = load_measurement(data)
        if channel_map:
            measured = channel_map.apply(measured, system.input_names() + system.output_names())
        comparison_section(report, compare(system, measured), diagnose(model, measured), model.history or None)
    if kind == "identify":
        from sysid.modal import identify_modes

        from ..data.files import load_measurement
        measured = load_measurement(data)
        measured = channel_map.apply(measured) if channel_map else measured
        identification_section(report, identify_modes(measured.frequency_hz, measured.response,
                                                      measured.uncertainty, orders=IDENTIFY_ORDERS))
    if kind == "control":
        from synthesis.export import discretize

        from ..controls.design import design_controller
        from ..controls.spec import builtin_spec, read_spec
        spec_path = spec or builtin_spec(model.name)
        if spec_path is None:
            raise ModelError("a control report needs a synthesis specification", file=model_name,
                             expected="--spec FILE")
        result = design_controller(model, read_spec(spec_path))
        control_section(report, result.plant, result.design, None, discretize(result.design.controller))
    review_spec = (spec if kind == "review" and spec else builtin_review(model.name)) \
        if kind in ("review", "all") else None
    if review_spec is not None:        # the review holds the budget and the reachability
        review_section(report, review_design(system, read_review_spec(review_spec)))
        return report
    if kind == "review":
        raise ModelError("a design review needs a specification", file=model_name, expected="--spec FILE")
    if kind in ("budget", "all"):
        budget_spec = spec if kind == "budget" and spec else builtin_budget(model.name)
        if budget_spec is not None:
            budget_section(report, compute_budget(system, read_budget_spec(budget_spec, system)))
        elif kind == "budget":
            raise ModelError("a noise budget needs a specification", file=model_name, expected="--spec FILE")
    if kind in ("observability", "all"):
        observability_section(report, reachability(system))
    return report
