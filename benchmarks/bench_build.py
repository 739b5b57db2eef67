"""Time building, equilibrating and linearizing quad2005, and show where the time goes.

Target (issue 2): the whole path under 0.1 s after import. Run: make benchmark
(or python benchmarks/bench_build.py [MODEL]). Figures, not a pass/fail test.
"""

from __future__ import annotations

import sys
import time

import idworkbench as iw
from idworkbench import builtin
from idworkbench.physics.assembly import assemble
from idworkbench.physics.equilibrium import solve_equilibrium, stiffness


def best_of(fn, repeats: int = 20) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(name: str = "quad2005") -> None:
    text = builtin.path("models", name).read_text() if name in iw.builtin_names() else open(name).read()
    model = iw.read_model(text)
    numbers = model.evaluate()
    assembly = assemble(numbers)
    eq = solve_equilibrium(assembly)
    mech = iw.linearize(model)

    stages = [
        ("read and check the TOML file", lambda: iw.read_model(text)),
        ("evaluate expressions and checks", model.evaluate),
        ("assemble arrays + design preloads", lambda: assemble(numbers)),
        ("one generalized-force evaluation", lambda: assembly.forces(eq.configuration)),
        ("one stiffness (complex step)", lambda: stiffness(assembly, eq.configuration)),
        ("equilibrium (Newton)", lambda: solve_equilibrium(assembly)),
        ("linearize (from model)", lambda: iw.linearize(model)),
        ("state space", mech.statespace),
        ("modes", lambda: iw.linearize(model).modes()),
    ]
    print(f"{name}: {assembly.nbody} bodies, {len(assembly.wires.names)} wires, "
          f"{len(assembly.blades.names)} blades, {len(assembly.generals.names)} general springs; "
          f"{assembly.ndof} coordinates, {len(mech.dofs)} free DOFs; "
          f"Newton iterations {eq.iterations}")
    print(f"{'step':<38} {'time (ms)':>10}")
    for label, fn in stages:
        print(f"{label:<38} {1e3 * best_of(fn):>10.2f}")
    total = best_of(lambda: iw.linearize(iw.read_model(text)).statespace())
    print(f"{'file -> equilibrium -> state space':<38} {1e3 * total:>10.2f}   (target < 100 ms)")

    # The diagnosis path: change one address, rebuild, re-linearize.
    changes = [{"parameters.m_tst": 39.6 * (1 + 1e-3 * i)} for i in range(50)]
    start = time.perf_counter()
    for change in changes:
        iw.linearize(model.with_values(change, recut=True)).modes()
    per = (time.perf_counter() - start) / len(changes)
    print(f"{'change one address + rebuild + modes':<38} {1e3 * per:>10.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:])
