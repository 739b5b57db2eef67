"""Resource limits, named in one place and stated in the errors they raise.

A workbench that reads user files and arguments must not be made to allocate without
bound: ``measure --averages 1000000000000`` or ``--resolution 1e-9`` asked for
arrays of many GiB before any check. Each limit is far above what a real measurement
or model needs.
"""

from __future__ import annotations

import stat
import sys
from pathlib import Path

from .errors import ModelError, WorkbenchError

ARRAY_BYTES = 512 * 2 ** 20      # the largest working array one request may allocate
FILE_BYTES = 256 * 2 ** 20       # the largest file a reader opens (`extends = "/dev/zero"` had read
                                 # until memory ran out: 5.5 GB in 14-29 s)
NESTING = 32                     # tables and arrays in a TOML file nested at most this deep (a model
                                 # file needs 4; 3,000 had ended in a RecursionError)
CHAIN = 200                      # parameters referring to parameters at most this deep
STAGES = 500                     # stages in a model: 3,000 degrees of freedom (5,000 stages had
                                 # taken 24 GB before the machine stopped them)
FILTER_ORDER = 64                # zeros or poles of one filter (2,000 poles had overflowed)
FILTER_STATES = 200              # states of one state-space filter (its a is checked number by number)
BLEND_SENSORS = 16               # sensors blended for one degree of freedom (the design grows as their
                                 # square; a real blend has 2-4)
EXTENDS = 16                     # models in one chain of `extends` (a real one has 2-3)
CONTROLLER_ORDER = 100           # states of a fixed-order controller (tuned nonsmoothly: its cost grows as
                                 # the order squared; a full-order design needs no order)


def check_document(document, what: str, file: str | None) -> None:
    """Refuse a parsed TOML document nested deeper than :data:`NESTING`, or holding a
    whole number no float can hold (TOML's integers are unbounded: float() of one had
    raised OverflowError in four readers), naming the key path (walked without
    recursion)."""
    level = [("", document)]
    for _ in range(NESTING + 1):
        deeper = []
        for key, value in level:
            items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
            for k, v in items:
                path = f"{key}.{k}" if isinstance(value, dict) else f"{key}[{k}]"
                if isinstance(v, (dict, list)):
                    deeper.append((path, v))
                elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > sys.float_info.max:
                    raise WorkbenchError(f"a number of {len(str(abs(v)))} digits is too large", file=file,
                                         key=path.lstrip("."), expected=f"a number below {sys.float_info.max:.3g}")
        if not deeper:
            return
        level = deeper
    raise WorkbenchError(f"the {what} nests tables or arrays deeper than {NESTING} levels "
                         "(idworkbench.limits.NESTING)", file=file, key=level[0][0].lstrip(".") or None,
                         expected="a flatter file")


def check_file(path, what: str) -> Path:
    """``path`` if it is a regular file of at most :data:`FILE_BYTES` (or does not
    exist, or is a folder: the reader says so in its own words); a device, a pipe or
    a file too large is refused before a byte is read."""
    p = Path(path)
    try:
        info = p.stat()
    except OSError:
        return p
    if stat.S_ISDIR(info.st_mode):
        return p
    if not stat.S_ISREG(info.st_mode):
        raise WorkbenchError(f"the {what} is not a regular file (a device or a pipe)", file=str(p),
                             expected="a regular file")
    if info.st_size > FILE_BYTES:
        raise WorkbenchError(f"the {what} is {info.st_size / 2 ** 20:.0f} MiB, over the limit of "
                             f"{FILE_BYTES / 2 ** 20:.0f} MiB (idworkbench.limits.FILE_BYTES)", file=str(p),
                             expected="a smaller file")
    return p


def check_allocation(what: str, count: int, item_bytes: int, *, key: str | None = None, expected: str) -> None:
    """Refuse, before allocating, a working array of ``count`` items of ``item_bytes``
    each over :data:`ARRAY_BYTES`."""
    need = float(count) * item_bytes
    if need > ARRAY_BYTES:
        raise WorkbenchError(f"{what} would need {need / 2 ** 30:.3g} GiB, over the limit of "
                             f"{ARRAY_BYTES / 2 ** 30:.3g} GiB (idworkbench.limits.ARRAY_BYTES)", key=key,
                             expected=expected)


def read_toml(path, what: str) -> dict:
    """A TOML file as a dict; unreadable or invalid files raise ModelError naming the
    file (and the line, where TOML says it). ``what`` names the file's role."""
    import re
    import tomllib

    source = str(path)
    try:
        document = tomllib.loads(check_file(path, what).read_text())
    except RecursionError:
        raise ModelError(f"the {what} nests tables or arrays deeper than TOML's reader can follow", file=source,
                         expected="a flatter file") from None
    except OSError as err:
        raise ModelError(f"cannot read the {what}: {err.strerror}", file=source) from err
    except UnicodeDecodeError as err:
        raise ModelError(f"the {what} is not text (byte {err.start} is not UTF-8)", file=source,
                         expected="a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        match = re.search(r"line (\d+)", str(err))
        raise ModelError(f"not valid TOML: {err}", file=source,
                         line=int(match.group(1)) if match else None) from err
    check_document(document, what, source)
    return document
