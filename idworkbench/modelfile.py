"""Model files (TOML): reading with located errors, writing, and the built-in models.

Layout of a model file::

    [model]            name, description, gravity (m/s^2)
    [parameters]       name = number or "expression in other parameters"
    [stages.NAME]      fields of idworkbench.elements.Stage
    [springs.NAME]     kind = "wire" | "blade" | "general", then that kind's fields

Every error names the file, the key path and the line, and says what was expected.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from . import expressions
from .elements import DESIGN, SPRING_KINDS, Stage, kind_of
from .errors import ModelError
from .model import Model, Source

RESERVED = ("sensors", "actuators", "controls")
TOP_LEVEL = ("model", "parameters", "stages", "springs", *RESERVED)
MODEL_KEYS = ("name", "description", "gravity")


def builtin_names() -> list[str]:
    folder = resources.files("idworkbench") / "models"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def builtin_path(name: str) -> Path:
    return Path(str(resources.files("idworkbench") / "models" / f"{name}.toml"))


def load_model(source: str | Path) -> Model:
    """A model from a file path, or from the name of a built-in model (``quad2005``)."""
    path = Path(source)
    if not path.exists():
        if str(source) in builtin_names():
            path = builtin_path(str(source))
        else:
            raise ModelError(f"no model file or built-in model named '{source}'",
                             expected="a path to a .toml file or one of: " + ", ".join(builtin_names()))
    text = path.read_text()
    return read_model(text, str(path))


def read_model(text: str, file: str | None = None) -> Model:
    """Parse model text; ``file`` is only used to name the source in errors."""
    lines = _key_lines(text)
    source = Source(file, lines)

    def fail(message: str, key: str | None = None, expected: str | None = None):
        return ModelError(message, key=key, file=file, line=source.line_of(key) if key else None,
                          expected=expected)

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise ModelError(f"not valid TOML: {exc}", file=file,
                         line=int(match.group(1)) if match else None) from None
    _known_keys(doc, TOP_LEVEL, "", fail)
    for section in RESERVED:
        if section in doc:
            raise fail(f"[{section}] is reserved for the signal layer, which this version does not read",
                       section, "model, parameters, stages, springs")
    head = _table(doc.get("model", {}), "model", fail)
    _known_keys(head, MODEL_KEYS, "model", fail)
    params = {}
    for name, raw in _table(doc.get("parameters", {}), "parameters", fail).items():
        if not re.fullmatch(r"[A-Za-z_]\w*", name) or name in expressions.CONSTANTS:
            raise fail(f"'{name}' cannot be a parameter name", f"parameters.{name}",
                       "a name of letters, digits and _, not pi or e")
        params[name] = _value(raw, f"parameters.{name}", (), False, fail)

    for section in ("stages", "springs"):
        for name in _table(doc.get(section, {}), section, fail):
            if not re.fullmatch(r"[A-Za-z_]\w*", name):
                raise fail(f"'{name}' cannot name an element: it becomes part of signal names",
                           f"{section}.{name}", "letters, digits and _, not starting with a digit")
    stages = {}
    for name, table in _table(doc.get("stages", {}), "stages", fail).items():
        stages[name] = _element(Stage, _table(table, f"stages.{name}", fail), f"stages.{name}", fail)
    springs = {}
    for name, table in _table(doc.get("springs", {}), "springs", fail).items():
        key = f"springs.{name}"
        table = dict(_table(table, key, fail))
        kind = table.pop("kind", None)
        if kind not in SPRING_KINDS:
            raise fail(f"spring kind {kind!r} is not known", f"{key}.kind" if kind else key,
                       "kind = " + " | ".join(f'"{k}"' for k in SPRING_KINDS))
        springs[name] = _element(SPRING_KINDS[kind], table, key, fail)

    model = Model(name=head.get("name", Path(file).stem if file else "model"),
                  description=head.get("description", ""),
                  gravity=_value(head.get("gravity", 9.81), "model.gravity", (), False, fail),
                  parameters=params, stages=stages, springs=springs, source=source)
    model.evaluate()   # every reference, expression and physical check, located
    return model


def write_model(model: Model) -> str:
    """TOML text of a model; reading it back gives an equal model."""
    doc: dict[str, Any] = {"model": {"name": model.name, "description": model.description,
                                     "gravity": model.gravity},
                           "parameters": dict(model.parameters)}
    doc["stages"] = {n: _fields_of(s) for n, s in model.stages.items()}
    doc["springs"] = {n: {"kind": kind_of(s), **_fields_of(s)} for n, s in model.springs.items()}
    return tomli_w.dumps(doc)


def save_model(model: Model, path: str | Path) -> Path:
    """Write a model file; refuses to overwrite an existing file."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; a model file is never overwritten, choose a new name")
    path.write_text(write_model(model))
    return path


# -----------------------------------------------------------------------------------
def _fields_of(element) -> dict:
    out = {}
    for f in dataclasses.fields(element):
        value = getattr(element, f.name)
        if value is None or value == f.default:
            continue
        out[f.name] = _plain(value)
    return out


def _plain(value):
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def _table(value, key, fail) -> dict:
    if not isinstance(value, dict):
        raise fail(f"is {type(value).__name__}, not a table", key, f"a table [{key}]")
    return value


def _known_keys(table: dict, allowed, key: str, fail) -> None:
    for k in table:
        if k not in allowed:
            raise fail(f"unknown key '{k}'", f"{key}.{k}" if key else k,
                       "one of " + ", ".join(allowed))


def _element(cls, table: dict, key: str, fail):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    _known_keys(table, list(fields), key, fail)
    values = {}
    for name, f in fields.items():
        where = f"{key}.{name}"
        if name not in table:
            if f.default is dataclasses.MISSING:
                raise fail(f"missing field '{name}' ({f.metadata['doc']})", key, f"{name} = ...")
            continue
        raw, meta = table[name], f.metadata
        if meta["kind"] == "bool":
            if not isinstance(raw, bool):
                raise fail(f"{raw!r} is not true or false", where, "true or false")
            values[name] = raw
        elif meta["kind"] == "ref":
            if not isinstance(raw, str):
                raise fail(f"{raw!r} is not a name", where, f"the name of a {meta['target']}")
            values[name] = raw
        else:
            values[name] = _value(raw, where, meta["shape"], meta["design"], fail)
    return cls(**values)


def _value(raw, key: str, shape: tuple, design: bool, fail):
    """A number or expression of the given shape; (6, 6) also accepts its diagonal."""
    if isinstance(raw, str) and raw == DESIGN:
        if not design:
            raise fail("'design' is only allowed for preloads and zero-force lengths", key,
                       "a number or an expression")
        return raw
    if not shape:
        if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
            raise fail(f"{raw!r} is not a number or an expression", key,
                       "a number or an expression string" + (" or 'design'" if design else ""))
        if isinstance(raw, str):
            try:
                expressions.parse(raw)
            except ModelError as exc:
                raise fail(exc.message, key, exc.expected) from None
            return raw
        return float(raw)
    if not isinstance(raw, list):
        raise fail(f"{raw!r} is not an array", key, _shape_text(shape))
    if shape == (6, 6) and len(raw) == 6 and not any(isinstance(r, list) for r in raw):
        raw = [[raw[i] if i == j else 0.0 for j in range(6)] for i in range(6)]
    if len(raw) != shape[0]:
        raise fail(f"has {len(raw)} entries", key, _shape_text(shape))
    return tuple(_value(r, key, shape[1:], False, fail) for r in raw)


def _shape_text(shape) -> str:
    if shape == (6, 6):
        return "a 6x6 array of arrays, or its 6 diagonal entries"
    return f"an array of {shape[0]} numbers or expressions"


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\.\"' ]+?)\s*=")


def _key_lines(text: str) -> dict[str, int]:
    """Line number of each table header and key, by dotted path (first occurrence)."""
    lines: dict[str, int] = {}
    table = ""
    depth = 0   # inside a multi-line array or inline table, keys belong to the outer key
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.split("#", 1)[0]
        if depth == 0:
            header = _HEADER.match(line)
            if header:
                table = header.group(1).replace('"', "").replace("'", "").replace(" ", "")
                lines.setdefault(table, number)
                continue
            key = _KEY.match(stripped)
            if key:
                name = key.group(1).replace('"', "").replace("'", "").replace(" ", "")
                lines.setdefault(f"{table}.{name}" if table else name, number)
        depth += stripped.count("[") + stripped.count("{") - stripped.count("]") - stripped.count("}")
        depth = max(depth, 0)
    return lines
