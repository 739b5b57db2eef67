"""The end-to-end demonstration behind ``make demo`` / ``idwb demo``, on built-in data.

1. the quad: equilibrium, modes, damping on and off;
2. the Stanford platform "measured" with two hidden effects: compare, diagnose, add
   the effect, refit, and again, until the error reaches the noise level;
3. a measurement model identified from the same data, its poles against the model's;
4. an H-infinity controller for the quad's top mass, verified, exported to Foton;
5. the quad's noise budget and its controllability / observability;
6. the reference design (bsc_reference: the double active stage with the quad hung
   from it, isolated, damped and globally controlled) reviewed;
7. one self-contained HTML report with all of it; its path, then the reference
   design's headline numbers, are printed last.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.budget import builtin_budget, compute_budget, read_budget_spec
from ..analysis.observability import reachability
from ..analysis.review import builtin_review, read_review_spec, review_design
from ..data.simulate import simulate_measurement
from ..fitting.compare import compare
from ..fitting.diagnose import diagnose, fit_effects
from ..model.modelfile import load_model
from ..physics.assembly import freeze_design
from ..system.signals import build
from .report import (
    IDENTIFY_ORDERS,
    Report,
    budget_section,
    comparison_section,
    control_section,
    identification_section,
    model_section,
    observability_section,
    review_section,
)


def fresh(path: Path) -> Path:
    """``path``, or ``name-2.ext``, ``name-3.ext`` ... if it exists: nothing is overwritten."""
    k = 2
    candidate = path
    while candidate.exists():
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
        k += 1
    return candidate


def run(out: Path, progress=None) -> Path:
    """Run the demonstration, print what it finds, return the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    report = Report("idworkbench demonstration: model, compare, diagnose, identify, control, budget, reference design")
    step = lambda k, text: print(f"\nidwb demo {k}/7: {text}", flush=True)

    step(1, "the built-in quad, with top-mass damping")
    quad_model = load_model("quad2005_damped")
    quad = build(quad_model)
    print(quad.mechanics.modes())
    f = np.array([0.44, 1.0, 3.4, 10.0])
    on = np.abs(quad.response("structure_x", "tst_x", f))
    off = np.abs(quad.response("structure_x", "tst_x", f, open=list(quad.loops)))
    print("  ground -> test mass (m/m): " + ", ".join(f"{x:g} Hz {a:.3g} (off {b:.3g})" for x, a, b in zip(f, on, off)))
    model_section(report, quad_model, quad, input="structure_x", output="tst_x")

    step(2, "the Stanford platform measured with two hidden effects: compare, diagnose, fit")
    nominal = load_model("stanford_platform")
    hidden = freeze_design(nominal).with_values({"stages.platform.com.y": 0.008, "sensors.geo_v2.gain": 290.0})
    truth = build(hidden)
    data = simulate_measurement(truth, list(truth.actuators), list(truth.sensors), band_hz=(2, 50),
                                resolution_hz=0.25, averages=10, readout_noise=0.01, seed=4)
    print(f"  simulated: {data} (hidden: com.y = 8 mm, geo_v2 gain +5.1 %)")
    first = compare(build(nominal), data)
    print(f"  the nominal model: chi2 per point {first.chi2_per_point:.3g}; worst channel "
          f"{first.worst_channels(1)[0].input} -> {first.worst_channels(1)[0].output}")
    model, diagnoses = nominal, []
    for k in (1, 2, 3):
        result = diagnose(model, data, progress=progress(f"  step {k}: ranking candidates") if progress else None)
        print(f"  step {k}: {result.verdict}")
        diagnoses.append(result)
        if result.best is None:
            break
        model, _ = fit_effects(model, data, [result.best.effect])
    print("  chi2 per point: " + " -> ".join(f"{h['chi2_after']:.3g}" for h in model.history) + " (noise ~1)")
    comparison_section(report, first, diagnoses[0], model.history)
    report.sections[-1].text("Effects added: " + ", ".join(n for h in model.history for n in h.get("effects", [])))

    step(3, "a measurement model identified from the same data")
    from sysid.modal import identify_modes
    identified = identify_modes(data.frequency_hz, data.response, data.uncertainty, orders=IDENTIFY_ORDERS)
    physical = sorted(c.frequency_hz for c in identified.stabilization.physical())
    fitted = build(model).modes(closed=False)
    print("  recurring poles (Hz): " + ", ".join(f"{x:.3f}" for x in physical))
    print("  refitted model's modes (Hz): " + ", ".join(f"{x:.3f}" for x in fitted.frequency_hz
                                                         if 2 <= x <= 50))
    identification_section(report, identified)

    step(4, "an H-infinity controller for the quad's top mass (L and P), stable by itself (a real-time "
            "system runs it open loop when a loop is off), verified and exported")
    from synthesis.export import discretize, write_foton
    from synthesis.verify import closed_loop

    from ..controls.design import design_controller
    from ..controls.spec import builtin_spec, read_spec
    from ..system.freqresp import frequency_response
    control_model = load_model("quad2005_control")
    result = design_controller(control_model, read_spec(builtin_spec(control_model.name)), stable_controller=True)
    plant, design = result.plant, result.design
    print("  " + str(design).replace("\n", "\n  "))
    filters = discretize(design.controller)
    foton = write_foton(filters, fresh(out / "quad_controller_foton.txt"), prefix="QUAD_M0")
    print(f"  Foton file {foton}: {len(filters)} elements, worst error up to 1638 Hz "
          f"{100 * max(x.max_magnitude_error for x in filters):.3f} % and "
          f"{max(x.max_phase_error_deg for x in filters):.3f} deg")
    if design.controller.unstable_poles:
        print(f"  the controller has {design.controller.unstable_poles} unstable pole(s) of its own: Foton does "
              "not load its filters as they are")
    fr = np.logspace(-1, 1, 800)
    cl = closed_loop(plant, design.controller)
    w, z = plant.disturbances.index("structure_x"), plant.performance.index("tst_x")
    before = frequency_response(plant.A, plant.B1[:, [w]], plant.C1[[z]], plant.D11[[z]][:, [w]], fr)[:, 0, 0]
    after = frequency_response(cl.A, cl.B[:, [w]], cl.C[[z]], cl.D[[z]][:, [w]], fr)[:, 0, 0]
    control_section(report, plant, design, (fr, {"structure_x -> tst_x": (before, after)}), filters)

    step(5, "the quad's noise budget and its controllability / observability")
    budget = compute_budget(quad, read_budget_spec(builtin_budget(quad_model.name), quad))
    print("  " + str(budget).replace("\n", "\n  "))
    budget_section(report, budget)
    reach = reachability(quad)
    print("  " + reach.answer().replace("\n", "\n  "))
    observability_section(report, reach)

    step(6, "the reference design: the double active stage with the quad hung from it")
    reference = load_model("bsc_reference")
    review = review_design(build(reference), read_review_spec(builtin_review(reference.name)))
    print(f"  {reference.description}")
    review_section(report, review)

    step(7, "the report")
    path = report.write(fresh(out / "report.html"))
    print(f"report: {path.resolve()}")
    print("\nthe reference design:\n  " + review.headline().replace("\n", "\n  "))
    return path
