"""Run by tests/test_fuzz.py in a subprocess: seeded mutations of every built-in model
file, of text and HDF5 measurement files, channel maps, a real DTT file (tests/data/dtt),
plant files, the built-in budget, review and synthesis specifications, a model with
measurement chains (a measured, calibrated loop and a chain resonance) and a blend spec,
each under a time limit. Prints one JSON line per case
whose outcome is neither a success nor the project's own error (or a hang)."""

from __future__ import annotations

import json
import random
import re
import signal
import sys
import tempfile
import traceback
from pathlib import Path

import numpy as np

import idworkbench as iw
from idworkbench import builtin
from idworkbench.errors import user_errors

NASTY = ["0", "-1", "1e300", "-1e300", "nan", "inf", "-inf", "1e-300", "9" * 400, '""', '"x"', "[1, 2]", "true",
         '"design"', '"10**10**10"', '"' + "-" * 5000 + '1"', "{}", '"m_top *"', "[[1, 2], [3]]", '["wire"]',
         '"1/0"', '"sqrt(-1)"', "[]", '"nan"', "1e40", "-0.0"]
LIMIT_S = 10


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


def mutate_text(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    assigned = [k for k, line in enumerate(lines) if re.match(r"\s*[\w\"\.]+\s*=", line)]
    k = rng.choice(assigned)
    choice = rng.random()
    if choice < 0.7:
        key = lines[k].split("=", 1)[0]
        lines[k] = f"{key}= {rng.choice(NASTY)}"
    elif choice < 0.8:
        del lines[k]
    elif choice < 0.9:
        lines.insert(k, lines[k])
    elif any(line.startswith("[") for line in lines):
        headers = [j for j, line in enumerate(lines) if line.startswith("[")]
        j = rng.choice(headers)
        lines[j] = lines[j].replace("]", "x]", 1) if rng.random() < 0.5 else "[" + lines[j]
    return "\n".join(lines) + "\n"


def model_case(path: Path, folder: Path, rng: random.Random):
    text = path.read_text()
    if "extends" in text:          # an extending file is mutated beside its base
        text = text.replace('extends = "', f'extends = "{path.parent}/')
    mutated = folder / f"m{rng.randrange(10**9)}.toml"
    mutated.write_text(mutate_text(text, rng))
    model = iw.load_model(mutated)
    system = iw.build(model)
    system.modes(closed=False)
    return mutated


def data_case(base: iw.TransferData, system, folder: Path, rng: random.Random):
    path = folder / f"d{rng.randrange(10**9)}.txt"
    rows = [f"{f!r} {h.real!r} {h.imag!r} {c!r}" for f, h, c in
            zip(base.frequency_hz, base.response[:, 0, 0], base.coherence[:, 0, 0])]
    header = ["# freq real imag coh", f"# averages: {base.averages}", "# output: geo_v1", "# input: vc_v1"]
    for _ in range(rng.randint(1, 3)):
        k = rng.randrange(len(rows))
        action = rng.random()
        cells = rows[k].split()
        if action < 0.6 and cells:
            cells[rng.randrange(len(cells))] = rng.choice(["nan", "inf", "-1", "0", "1e308", "x", "-0", "1.5", "1e-320"])
            rows[k] = " ".join(cells)
        elif action < 0.75:
            rows.insert(k, rows[k])
        elif action < 0.85:
            del rows[k]
        elif action < 0.95:
            rows[k] = " ".join(cells[:rng.randint(0, 3)])
        else:
            header[1] = rng.choice(["# averages: 0", "# averages: -3", "# averages: x", "# nothing"])
    path.write_text("\n".join(header + rows) + "\n")
    data = iw.load_measurement(path)
    iw.compare(system, data)
    return path


H5_NASTY = [None, "text", b"\xff\xfe", 3.0, float("nan"), -1, np.array([]), np.zeros((2, 2)), np.array([b"a", b"b"]),
            '"x"', "[1]", "{nope", '{"a": 1}', "[]", np.full(3, np.inf), np.array([1e308, -1e308])]
H5_TARGETS = ["frequency_hz", "response", "uncertainty", "coherence", "outputs", "inputs", "metadata", "averages",
              "format", "output_units", "input_units"]


def h5_case(base: iw.TransferData, system, folder: Path, rng: random.Random):
    """A saved measurement with one or two datasets or attributes removed or replaced."""
    import h5py
    path = base.save(folder / f"h{rng.randrange(10**9)}.h5")
    with h5py.File(path, "r+") as h5:
        for _ in range(rng.randint(1, 2)):
            target, value = rng.choice(H5_TARGETS), rng.choice(H5_NASTY)
            for where in (h5, h5.attrs):
                if target in where:
                    del where[target]
            if value is None:
                continue
            try:
                if rng.random() < 0.5:
                    h5.create_dataset(target, data=value)
                else:
                    h5.attrs[target] = value
            except (TypeError, ValueError):      # h5py cannot store it: not a file a user can have
                pass
    iw.compare(system, iw.load_measurement(path))
    return path


MAP = """[channels.coil]
signal = "vc_v1"
gain = 2.0
poles_hz = [10]

[[rules]]
pattern = 'geo(?P<n>\\d)'
signal = "geo_v{n}"
rename = { n = { 7 = "1" } }
gain = 1.0
"""


def map_case(base: iw.TransferData, system, folder: Path, rng: random.Random):
    """A channel map with one line mutated, applied to data recorded as coil -> geo1."""
    from idworkbench.data.channelmap import read_channel_map
    path = folder / f"c{rng.randrange(10**9)}.toml"
    path.write_text(mutate_text(MAP, rng))
    raw = iw.TransferData(base.frequency_hz, base.response, ["geo1"], ["coil"], base.uncertainty, base.coherence,
                          base.averages)
    mapped = read_channel_map(path).apply(raw, system.input_names() + system.output_names())
    iw.compare(system, mapped)
    return path


DTT = Path(__file__).resolve().parent / "data" / "dtt" / "2020-01-03_H1_DARM_OLGTF_LF_SS_5to1100Hz_15min.xml"


def dtt_case(folder: Path, rng: random.Random):
    """The swept-sine DTT file with a number, a stream's characters or a result changed."""
    from idworkbench.data.dtt import read_dtt
    text = DTT.read_text()
    for _ in range(rng.randint(1, 3)):
        action = rng.random()
        if action < 0.4:
            params = list(re.finditer(r'(<Param Name="(?:N|M|Averages|Subtype)" Type="int">)(\d+)(<)', text))
            m = rng.choice(params)
            text = text[:m.start(2)] + rng.choice(["0", "-1", "999999", "3", "x"]) + text[m.end(2):]
        elif action < 0.8:
            streams = [m.start() for m in re.finditer(r'base64">', text)]
            k = rng.choice(streams) + 9 + rng.randrange(200)
            text = text[:k] + rng.choice(["A", "!", "====", "", "AAAA"]) + text[k + rng.randint(0, 4):]
        else:
            names = list(re.finditer(r'ChannelB\[\d\]" Type="string" Unit="channel">([^<]+)<', text))
            m = rng.choice(names)
            text = text[:m.start(1)] + rng.choice(["", "H1:OTHER", "H1:LSC-DARM1_EXC"]) + text[m.end(1):]
    path = folder / f"t{rng.randrange(10**9)}.xml"
    path.write_text(text)
    read_dtt(path)
    return path


PLANT_NASTY = [None, np.full((2, 2), np.nan), np.zeros((3, 3, 3)), np.array(["a", "b"]), np.zeros((0, 2)),
               np.full((2, 2), 1e308), np.eye(7), np.array(3.0)]


def plant_case(folder: Path, rng: random.Random):
    """A small plant file with one matrix removed or replaced, read and checked."""
    from synthesis.plant import check_assumptions, load_plant
    nrng = np.random.default_rng(rng.randrange(2 ** 32))
    n, arrays = 3, {}
    arrays = dict(A=-np.eye(n) + 0.1 * nrng.standard_normal((n, n)), B1=nrng.standard_normal((n, 2)),
                  B2=nrng.standard_normal((n, 1)), C1=nrng.standard_normal((2, n)), C2=nrng.standard_normal((1, n)),
                  D11=np.zeros((2, 2)), D12=np.array([[0.0], [1.0]]), D21=np.array([[0.0, 1.0]]))
    key = rng.choice(sorted(arrays))
    value = PLANT_NASTY[rng.randrange(len(PLANT_NASTY))]
    if value is None:
        del arrays[key]
    else:
        arrays[key] = value
    path = folder / f"p{rng.randrange(10**9)}.npz"
    np.savez(path, **arrays)
    check_assumptions(load_plant(path))
    return path


def spec_case(kind: str, folder: Path, rng: random.Random, systems: dict):
    """A built-in budget, review or synthesis specification with one line mutated,
    read against its model (the budget computed)."""
    from idworkbench.analysis.budget import compute_budget, read_budget_spec
    from idworkbench.analysis.review import read_review_spec
    from idworkbench.controls.spec import read_spec
    name = rng.choice(builtin.names(kind))
    path = folder / f"s{rng.randrange(10**9)}.toml"
    path.write_text(mutate_text(builtin.path(kind, name).read_text(), rng))
    if kind == "budgets":
        system = systems.setdefault(name, iw.build(iw.load_model(name)))
        compute_budget(system, read_budget_spec(path, system))
    elif kind == "reviews":
        read_review_spec(path)
    else:
        read_spec(path)
    return path


CHAINED = f"""[model]
extends = "quad2005_damped"

[chains.l1_exc]
signal = "uim_x_force"
gain = 5.5e4
gain_uncertainty = 1.0
counts_per_volt = 1638.4
delay_samples = 2
sample_rate_hz = 16384
filter = {{ zeros_hz = [1], poles_hz = [10] }}
stage_zero_hz = 30
stage_pole_hz = 90
leak_signal = "pum_x_force"
leak_gain = 0.01
leak_corner_hz = 300

[resonances.mount]
chain = "l1_exc"
frequency_hz = 92.6
q = 200
antiresonance_hz = 93.4
antiresonance_q = 210

[chains.deltal]
signal = "tst_x"
loop = {{ file = "{DTT.parent / '2020-01-03_H1_DARM_OLGTF_LF_SS_A_DARMIN2_B_DARMIN1_tf.txt'}", sign = -1 }}
loop_calibrated = true
calibration_actuation_error = 0.1
calibration_actuation_delay = 1e-4
"""


def chain_case(folder: Path, rng: random.Random):
    """A model with measurement chains and a chain resonance, one line mutated, built
    and taken through its chains."""
    path = folder / f"n{rng.randrange(10**9)}.toml"
    path.write_text(mutate_text(CHAINED, rng))
    system = iw.build(iw.load_model(path))
    chains = [n for n in ("l1_exc", "deltal") if n in system.signals()]
    inputs = [n for n in chains if n in system.input_names()] or ["uim_x_force"]
    outputs = [n for n in chains if n in system.output_names()] or ["tst_x"]
    system.response(inputs[0], outputs[0], np.geomspace(40, 130, 50))
    return path


BLEND = """objective = "hinf"
weight = { gain = 1e10, zeros_hz = [0.004], poles_hz = [0.06] }
[sensors.pos]
noise = { gain = 1e-10, zeros_hz = [0.1], poles_hz = [100] }
[sensors.geo]
noise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }
weight = { gain = 2 }
"""


def blend_case(folder: Path, rng: random.Random):
    """A blend specification with one line mutated, read and designed."""
    from idworkbench.controls.blends import read_blend_spec
    path = folder / f"b{rng.randrange(10**9)}.toml"
    path.write_text(mutate_text(BLEND, rng))
    read_blend_spec(path).design()
    return path


def main(seed: int, models: int, datas: int) -> None:
    rng = random.Random(seed)
    signal.signal(signal.SIGALRM, _alarm)
    files = [builtin.path("models", n) for n in builtin.names("models")]
    platform = iw.build(iw.load_model("stanford_platform"))
    from idworkbench.data.simulate import simulate_measurement
    base = simulate_measurement(platform, ["vc_v1"], ["geo_v1"], band_hz=(2.0, 20.0), averages=4, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        others = datas // 4                     # of each of the other readers
        cases = ([("model", files[k % len(files)]) for k in range(models)] + [("data", None)] * datas
                 + [("h5", None), ("map", None), ("plant", None), ("budgets", None), ("reviews", None),
                    ("specs", None)] * others
                 + [("dtt", DTT)] * others + [("chain", None)] * (others // 2) + [("blend", None)] * (others // 4))
        run = {"model": lambda path, r: model_case(path, folder, r),
               "data": lambda path, r: data_case(base, platform, folder, r),
               "h5": lambda path, r: h5_case(base, platform, folder, r),
               "map": lambda path, r: map_case(base, platform, folder, r),
               "dtt": lambda path, r: dtt_case(folder, r),
               "plant": lambda path, r: plant_case(folder, r),
               "chain": lambda path, r: chain_case(folder, r),
               "blend": lambda path, r: blend_case(folder, r),
               **{kind: (lambda path, r, kind=kind: spec_case(kind, folder, r, systems))
                  for kind in ("budgets", "reviews", "specs")}}
        systems: dict = {}
        for kind, path in cases:
            case_rng = random.Random(rng.randrange(2 ** 32))
            signal.alarm(LIMIT_S)
            try:
                run[kind](path, case_rng)
            except user_errors():
                pass
            except Hang:
                print(json.dumps({"kind": kind, "file": str(path), "outcome": f"no answer in {LIMIT_S} s"}))
            except BaseException as exc:         # anything else is a finding
                print(json.dumps({"kind": kind, "file": str(path), "outcome": type(exc).__name__,
                                  "message": str(exc)[:300], "where": traceback.format_exc(limit=-2)[-600:]}))
            finally:
                signal.alarm(0)
    print(json.dumps({"done": len(cases)}))


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
