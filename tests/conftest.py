from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared() -> Path:
    """The project's read-only shared material, when this checkout has it beside it."""
    if not SHARED.exists():
        pytest.skip("../shared is not present")
    return SHARED
