"""The files that ship with the package: example models, noise budgets and synthesis
specifications, one folder each, so that the installed ``idwb`` works anywhere."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

KINDS = ("models", "budgets", "specs", "reviews")


def names(kind: str) -> list[str]:
    """The built-in names of one kind (``names("models")``: quad2005, ...)."""
    folder = resources.files(__name__) / kind
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def path(kind: str, name: str) -> Path | None:
    """The built-in file ``kind/name.toml``, or None when there is none."""
    if kind not in KINDS:
        raise ValueError(f"no built-in kind {kind!r}; kinds: {', '.join(KINDS)}")
    if name not in names(kind):          # any text: a name too long for a path is simply not one
        return None
    return Path(str(resources.files(__name__) / kind / f"{name}.toml"))
