"""Run by tests/test_fuzz.py in a subprocess: seeded mutations of every built-in model
file and of measurement files, each under a time limit. Prints one JSON line per case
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

import idworkbench as iw
from idworkbench import builtin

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
    else:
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
    data = iw.TransferData.load(path)
    iw.compare(system, data)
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
        cases = [("model", files[k % len(files)]) for k in range(models)] + [("data", None)] * datas
        for kind, path in cases:
            case_rng = random.Random(rng.randrange(2 ** 32))
            signal.alarm(LIMIT_S)
            try:
                if kind == "model":
                    model_case(path, folder, case_rng)
                else:
                    data_case(base, platform, folder, case_rng)
            except iw.WorkbenchError:
                pass
            except Hang:
                print(json.dumps({"kind": kind, "file": str(path), "outcome": f"no answer in {LIMIT_S} s"}))
            except BaseException as exc:         # anything else is a finding
                print(json.dumps({"kind": kind, "file": str(path), "outcome": type(exc).__name__,
                                  "message": str(exc)[:300], "where": traceback.format_exc(limit=-2)[-600:]}))
            finally:
                signal.alarm(0)
    print(json.dumps({"done": models + datas}))


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
