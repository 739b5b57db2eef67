from pathlib import Path

import pytest

TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def test_data() -> Path:
    """Real files the tests read (DTT, COMPleib, DaISy, the LIGO control problems, the quad's
    reference table), copied into the repository with their licences: see data/README.md."""
    return TEST_DATA


@pytest.fixture(scope="module")
def pool():
    """A process pool on the local cores, shared by a module's diagnoses and fits."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max(1, os.cpu_count() or 1)) as executor:
        yield executor
