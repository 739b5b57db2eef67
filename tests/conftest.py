from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared() -> Path:
    """The project's read-only shared material, when this checkout has it beside it."""
    if not SHARED.exists():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture(scope="module")
def pool():
    """A process pool on the local cores, shared by a module's diagnoses and fits."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max(1, os.cpu_count() or 1)) as executor:
        yield executor
