"""The errors a user can cause, located as precisely as the input allows.

:class:`WorkbenchError` is the family: the command line catches it and prints its
one-line message. :class:`ModelError` is bad model (or specification) input,
:class:`DataError` bad measurement input.
"""

from __future__ import annotations

SHOWN_KEY = 200         # characters of a key path an error message shows


class WorkbenchError(ValueError):
    """Bad input or a request that cannot be met, located as precisely as the source
    allows.

    ``file`` is the file (None for input built in Python), ``key`` the dotted key path
    inside it (``stages.top.mass``) or the argument, ``line`` the 1-based line where
    the format has one, and ``expected`` what would have been accepted.
    """

    def __init__(self, message: str, *, key: str | None = None, file: str | None = None,
                 line: int | None = None, expected: str | None = None):
        self.message = message
        self.key = key
        self.file = file
        self.line = line
        self.expected = expected
        super().__init__(self._render())

    def _render(self) -> str:
        where = []
        if self.file:
            where.append(f"{self.file}" + (f":{self.line}" if self.line else ""))
        if self.key:          # a key of 3000 parts is shown by its start, not in 20 kB
            key = self.key if len(self.key) <= SHOWN_KEY else f"{self.key[:SHOWN_KEY]}... ({len(self.key)} characters)"
            where.append(f"at '{key}'")
        text = (" ".join(where) + ": " if where else "") + self.message
        if self.expected:
            text += f" (expected {self.expected})"
        return text

    def located(self, *, file: str | None = None, line: int | None = None,
                key: str | None = None) -> WorkbenchError:
        """The same error with location details filled in where they were missing."""
        return type(self)(self.message, key=self.key or key, file=self.file or file,
                          line=self.line or line, expected=self.expected)


class ModelError(WorkbenchError):
    """Bad model input: a model file, a budget or a synthesis specification."""


class DataError(WorkbenchError):
    """Bad measurement input: a data file, a channel map, or data with nothing to judge.
    ``point`` is the 0-based frequency point it concerns, where there is one (a reader
    turns it into a line of its file)."""

    def __init__(self, message: str, *, point: int | None = None, **where):
        self.point = point
        super().__init__(message, **where)

    def located(self, *, file: str | None = None, line: int | None = None,
                key: str | None = None) -> DataError:
        return DataError(self.message, point=self.point, key=self.key or key, file=self.file or file,
                         line=self.line or line, expected=self.expected)


def unknown_name(what: str, name: str, known, *, file: str | None = None, hint: str = "") -> WorkbenchError:
    """The error for a name that is not among ``known``, suggesting the nearest."""
    import difflib
    near = difflib.get_close_matches(name, list(known), n=4, cutoff=0.3)
    expected = (f"one of the nearest: {', '.join(near)}" if near else f"one of {len(list(known))} names") + \
        (f"; {hint}" if hint else "")
    return WorkbenchError(f"no {what} named {name!r}", file=file, key=name, expected=expected)


def require(name: str, value, types: type | tuple[type, ...], expected: str) -> None:
    """A WorkbenchError naming the argument ``name`` unless ``value`` is of ``types``
    (a wrong-type call to the API had ended deep inside in an AttributeError)."""
    if not isinstance(value, types) or isinstance(value, bool) and bool not in (types if isinstance(types, tuple)
                                                                                 else (types,)):
        raise WorkbenchError(f"{name} is {type(value).__name__} {_short(value)}", key=name, expected=expected)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def user_errors() -> tuple[type[Exception], ...]:
    """Every error a user can cause, across the three packages: what the command line
    reports in one line (any other exception is a bug, and shows its traceback)."""
    from synthesis.errors import SynthesisError
    from sysid.errors import IdentificationError
    return WorkbenchError, SynthesisError, IdentificationError, FileExistsError
