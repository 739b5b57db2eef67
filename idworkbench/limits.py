"""Resource limits, named in one place and stated in the errors they raise.

A workbench that reads user files and arguments must not be made to allocate without
bound: ``measure --averages 1000000000000`` or ``--resolution 1e-9`` asked for
arrays of many GiB before any check. Each limit is far above what a real measurement
or model needs.
"""

from __future__ import annotations

from .errors import WorkbenchError

ARRAY_BYTES = 512 * 2 ** 20      # the largest working array one request may allocate


def check_allocation(what: str, count: int, item_bytes: int, *, key: str | None = None, expected: str) -> None:
    """Refuse, before allocating, a working array of ``count`` items of ``item_bytes``
    each over :data:`ARRAY_BYTES`."""
    need = float(count) * item_bytes
    if need > ARRAY_BYTES:
        raise WorkbenchError(f"{what} would need {need / 2 ** 30:.3g} GiB, over the limit of "
                             f"{ARRAY_BYTES / 2 ** 30:.3g} GiB (idworkbench.limits.ARRAY_BYTES)", key=key,
                             expected=expected)
