"""What the commands print: strict JSON, progress bars, the libraries' log, a result
with its export."""

from __future__ import annotations

import contextlib
import json
import logging
import sys

import numpy as np


def print_json(record) -> None:
    """Strict JSON (no NaN or Infinity, which strict parsers reject): null instead."""
    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, (float, np.floating)):
            return float(x) if np.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.bool_):
            return bool(x)
        return x
    print(json.dumps(plain(record), indent=1, allow_nan=False))


def progress(label: str):
    from tqdm import tqdm
    bar = None

    def update(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=label, file=sys.stderr, leave=False)
        bar.update(done - bar.n)
        if done == total:
            bar.close()
    return update


@contextlib.contextmanager
def library_log(logger: str, quiet: bool):
    """The library's INFO log (each solve, with its time) on stderr while the command runs."""
    log, level = logging.getLogger(logger), logging.getLogger(logger).level
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("idwb: %(message)s"))
    if not quiet:
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def print_result(args, summary: dict, result) -> None:
    """The result as JSON or as text, and what was exported (its warning on stderr)."""
    if args.json:
        print_json(summary)
    else:
        print(result)
        if args.export:
            print(f"exported: {summary['export']}")
    if args.export and "warning" in summary["export"]:
        print(f"idwb: warning: {summary['export']['warning']}", file=sys.stderr)
