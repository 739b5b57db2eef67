"""Model files (TOML): reading with located errors, writing, and the built-in models.

Layout of a model file::

    [model]            name, description, gravity (m/s^2), extends (a built-in name or a
                       path relative to this file: start from that model, then add or
                       replace parameters and whole elements)
    [parameters]       name = number or "expression in other parameters"
    [stages.NAME]      fields of idworkbench.model.elements.Stage
    [springs.NAME]     kind = "wire" | "blade" | "general", then that kind's fields
    [sensors.NAME]     fields of idworkbench.model.elements.Sensor
    [actuators.NAME]   fields of idworkbench.model.elements.Actuator
    [banks.NAME]       stage, members
    [controls.NAME]    kind = "loop" | "blend" | "correction", then that kind's fields
    [chains.NAME]      fields of idworkbench.model.elements.Chain: a measurement chain on a
                       model signal (delays, DAC or ADC, analog and Foton filters, a loop)
    [resonances.NAME]  fields of idworkbench.model.elements.Resonance: a narrow resonance in
                       a chain
    [mounts.NAME]      model, on, replaces, prefix, position, rotation: a whole model
                       placed under a body of this one (idworkbench.model.mount)

Elements come from the model extended, then the mounted models, then this file, each
adding or replacing whole elements and parameters of the ones before.

Filters are inline tables: ``filter = { gain = 2, poles_hz = [100], resonant_poles = [[30, 5]] }``.

Every error names the file, the key path and the line, and says what was expected.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from .. import builtin
from ..errors import ModelError, WorkbenchError
from ..limits import EXTENDS, FILTER_ORDER, FILTER_STATES, STAGES, check_document, check_file
from . import expressions
from .digital import FotonFilter, read_foton_filter
from .elements import CONTROL_KINDS, DESIGN, SPRING_KINDS, Actuator, Bank, Chain, Resonance, Sensor, Stage, kind_of
from .filters import Filter, StateSpaceFilter
from .measured import MeasuredResponse, read_measured_response
from .model import SECTIONS, Model, Source
from .mount import Mount, mounted

TOP_LEVEL = ("model", "parameters", *SECTIONS, "mounts")
MOUNT_KEYS = ("model", "on", "replaces", "prefix", "position", "rotation")
MODEL_KEYS = ("name", "description", "gravity", "extends", "history")
PLAIN = {"stages": Stage, "sensors": Sensor, "actuators": Actuator, "banks": Bank, "chains": Chain,
         "resonances": Resonance}
KINDED = {"springs": SPRING_KINDS, "controls": CONTROL_KINDS}
FILTER_KEYS = ("gain", "zeros_hz", "poles_hz", "resonant_zeros", "resonant_poles")
STATESPACE_KEYS = ("a", "b", "c", "d")
FOTON_KEYS = ("file", "module", "filters")
MEASURED_KEYS = ("file", "sign")


def builtin_names() -> list[str]:
    return builtin.names("models")


def load_model(source: str | Path, *, relative_to: Path | None = None, extending: tuple[str, ...] = ()) -> Model:
    """A model from a file path, or from the name of a built-in model (``quad2005``).
    ``extending``: the files whose ``extends`` led here, to find a cycle."""
    if not isinstance(source, (str, Path)):
        raise ModelError(f"a model is named by a file path or a built-in name, not {type(source).__name__} {source!r}",
                         expected="a path or one of " + ", ".join(builtin_names()))
    path = Path(source)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    try:
        exists = path.exists()
    except OSError:                # a name too long for the file system is no file
        exists = False
    if not exists:
        builtin_file = builtin.path("models", str(source)) if re.fullmatch(r"\w+", str(source)) else None
        if builtin_file is not None:
            path = builtin_file
        else:
            raise ModelError(f"no model file or built-in model named '{source}'",
                             expected="a path to a .toml file or one of: " + ", ".join(builtin_names()))
    if path.is_dir():
        raise ModelError("is a folder", file=str(path), expected="a model file (.toml) or a built-in model name")
    resolved = str(path.resolve())
    if len(extending) >= EXTENDS:
        raise ModelError(f"extends leads through more than {EXTENDS} models (idworkbench.limits.EXTENDS)",
                         file=str(path), key="model.extends", expected="a shorter chain of models")
    if resolved in extending:
        cycle = " -> ".join(Path(p).name for p in extending[extending.index(resolved):] + (resolved,))
        raise ModelError(f"extends forms a cycle: {cycle}", file=str(path), key="model.extends",
                         expected="a chain of models that ends in one without extends")
    try:
        text = check_file(path, "model file").read_text()
    except OSError as err:
        raise ModelError(f"cannot read the model file: {err.strerror}", file=str(path)) from None
    except UnicodeDecodeError as err:
        raise ModelError(f"the model file is not text (byte {err.start} is not UTF-8)", file=str(path),
                         expected="a TOML model file") from None
    return read_model(text, str(path), extending=extending + (resolved,))


def read_model(text: str, file: str | None = None, *, extending: tuple[str, ...] = ()) -> Model:
    """Parse model text; ``file`` names the source in errors and anchors ``extends``."""
    lines = _key_lines(text)

    def fail(message: str, key: str | None = None, expected: str | None = None):
        return ModelError(message, key=key, file=file, line=Source(file, lines).locate(key)[1] if key else None,
                          expected=expected)

    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise ModelError("the model file nests tables or arrays deeper than TOML's reader can follow",
                         file=file, expected="a flatter file") from None
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise ModelError(f"not valid TOML: {exc}", file=file,
                         line=int(match.group(1)) if match else None) from None
    try:
        check_document(doc, "model file", file)
    except WorkbenchError as exc:
        raise fail(exc.message, exc.key, exc.expected) from None
    _known_keys(doc, TOP_LEVEL, "", fail)
    head = _table(doc.get("model", {}), "model", fail)
    _known_keys(head, MODEL_KEYS, "model", fail)
    base = None
    if "extends" in head:
        if not isinstance(head["extends"], str):
            raise fail("extends is not a name", "model.extends", "a built-in model name or a file path")
        try:
            base = load_model(head["extends"], relative_to=Path(file).parent if file else None, extending=extending)
        except ModelError as exc:
            raise exc.located(file=file, key="model.extends", line=lines.get("model.extends")) from None
    source = Source(file, lines, base.source if base else None)
    params = {}
    for name, raw in _table(doc.get("parameters", {}), "parameters", fail).items():
        if not re.fullmatch(r"[A-Za-z_]\w*", name) or name in expressions.CONSTANTS:
            raise fail(f"'{name}' cannot be a parameter name", f"parameters.{name}",
                       "a name of letters, digits and _, not pi or e")
        params[name] = _value(raw, f"parameters.{name}", (), False, fail)

    tables = {}
    for section in SECTIONS:
        tables[section] = {}
        for name, table in _table(doc.get(section, {}), section, fail).items():
            key = f"{section}.{name}"
            if not re.fullmatch(r"[A-Za-z_]\w*", name):
                raise fail(f"'{name}' cannot name an element: it becomes part of signal names",
                           key, "letters, digits and _, not starting with a digit")
            table = dict(_table(table, key, fail))
            if section in KINDED:
                kinds = KINDED[section]
                kind = table.pop("kind", None)
                if not isinstance(kind, str) or kind not in kinds:
                    raise fail(f"{section[:-1]} kind {kind!r} is not known", f"{key}.kind" if kind else key,
                               "kind = " + " | ".join(f'"{k}"' for k in kinds))
                cls = kinds[kind]
            else:
                cls = PLAIN[section]
            tables[section][name] = _element(cls, table, key, fail, Path(file).parent if file else Path.cwd())

    inherited = ({**base.parameters}, {section: dict(getattr(base, section)) for section in SECTIONS}) \
        if base is not None else ({}, {section: {} for section in SECTIONS})
    host_stages = {**inherited[1]["stages"], **tables["stages"]}
    for name, raw in _table(doc.get("mounts", {}), "mounts", fail).items():
        sub_params, sub_tables = _mount(name, raw, host_stages, file, extending, fail)
        for key in sub_params:
            if key in inherited[0]:
                raise fail(f"mount '{name}' brings parameter '{key}', which the models before it have",
                           f"mounts.{name}.prefix", "a prefix that makes its names new")
        inherited[0].update(sub_params)
        for section in SECTIONS:
            for key in sub_tables[section]:
                if key in inherited[1][section]:
                    raise fail(f"mount '{name}' brings {section}.{key}, which the models before it have",
                               f"mounts.{name}.prefix", "a prefix that makes its names new")
            inherited[1][section].update(sub_tables[section])
    params = {**inherited[0], **params}
    tables = {section: {**inherited[1][section], **tables[section]} for section in SECTIONS}
    if len(tables["stages"]) > STAGES:
        raise fail(f"the model has {len(tables['stages'])} stages, over the limit of {STAGES} "
                   "(idworkbench.limits.STAGES)", "stages", "a model a workbench can solve (6 degrees of freedom "
                   "per stage, dense matrices)")
    default = base if base is not None else Model()
    history = head.get("history", list(default.history))
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise fail("history is not a list of tables", "model.history", "[{ step = 1, ... }, ...]")
    for key in ("name", "description"):
        if key in head and not isinstance(head[key], str):
            raise fail(f"{key} is not text", f"model.{key}", f'{key} = "..."')
    model = Model(name=head.get("name", Path(file).stem if file else default.name),
                  description=head.get("description", default.description),
                  gravity=_value(head.get("gravity", default.gravity), "model.gravity", (), False, fail),
                  parameters=params, **tables, history=tuple(history), source=source)
    model.evaluate()   # every reference, expression and physical check, located
    return model


def _mount(name: str, raw, host_stages: dict, file: str | None, extending: tuple[str, ...], fail):
    """Parameters and elements that ``[mounts.NAME]`` brings, renamed and placed."""
    key = f"mounts.{name}"
    table = _table(raw, key, fail)
    _known_keys(table, MOUNT_KEYS, key, fail)
    for field_name in ("model", "on"):
        if field_name not in table:
            raise fail(f"missing field '{field_name}'", key, f'{field_name} = "..."')
    for field_name in ("model", "on", "replaces", "prefix"):
        if field_name in table and not isinstance(table[field_name], str):
            raise fail(f"{table[field_name]!r} is not a name", f"{key}.{field_name}", "a name in quotes")
    prefix = table.get("prefix", f"{name}_")
    if not re.fullmatch(r"[A-Za-z_]\w*", prefix):
        raise fail(f"'{prefix}' cannot begin element names", f"{key}.prefix", "letters, digits and _")
    rotation = _value(table.get("rotation", [0, 0, 0]), f"{key}.rotation", (3,), False, fail)
    if any(isinstance(v, str) for v in rotation):
        raise fail("the rotation must be numbers", f"{key}.rotation", "[roll, pitch, yaw] in rad")
    mount = Mount(model=table["model"], on=table["on"], prefix=prefix, replaces=table.get("replaces"),
                  position=_value(table.get("position", [0, 0, 0]), f"{key}.position", (3,), False, fail),
                  rotation=rotation)
    try:
        sub = load_model(mount.model, relative_to=Path(file).parent if file else None, extending=extending)
    except ModelError as exc:      # an error inside the mounted model's file is located there
        raise exc.located(file=file, key=f"{key}.model") from None
    try:
        return mounted(sub, mount, host_stages)
    except ModelError as exc:
        raise fail(exc.message, f"{key}.{exc.key}" if exc.key else key, exc.expected) from None


def write_model(model: Model) -> str:
    """TOML text of a model; reading it back gives an equal model."""
    doc: dict[str, Any] = {"model": {"name": model.name, "description": model.description,
                                     "gravity": model.gravity} | ({"history": [dict(h) for h in model.history]}
                                                                  if model.history else {}),
                           "parameters": dict(model.parameters)}
    for section in SECTIONS:
        elements = getattr(model, section)
        if elements:
            doc[section] = {n: ({"kind": kind_of(e)} if section in KINDED else {}) | _fields_of(e)
                            for n, e in elements.items()}
    return tomli_w.dumps(doc)


def save_model(model: Model, path: str | Path, *, replace_own: bool = False) -> Path:
    """Write a model file; refuses to overwrite an existing file. ``replace_own``: the
    file is one this run wrote itself (the loop's model after each step), replaced
    whole in one rename, so that a run stopped while writing leaves the last one."""
    path = Path(path)
    if replace_own:
        partial = path.with_name(f".{path.name}.partial")
        partial.write_text(write_model(model))
        partial.replace(path)
        return path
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
    if isinstance(value, FotonFilter):
        return {"file": value.file, "module": value.module, "filters": list(value.filters)}
    if isinstance(value, MeasuredResponse):
        return {"file": value.file, "sign": value.sign}
    if isinstance(value, StateSpaceFilter):
        return {k: _plain(getattr(value, k)) for k in STATESPACE_KEYS}
    if isinstance(value, Filter):
        return {k: _plain(getattr(value, k)) for k in FILTER_KEYS
                if getattr(value, k) != getattr(Filter(), k)}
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


def _element(cls, table: dict, key: str, fail, folder: Path):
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
        kind = meta["kind"]
        if kind == "bool":
            if not isinstance(raw, bool):
                raise fail(f"{raw!r} is not true or false", where, "true or false")
            values[name] = raw
        elif kind == "int":
            if isinstance(raw, bool) or not isinstance(raw, int) or raw < 1:
                raise fail(f"{raw!r} is not a positive whole number", where, "1, 2, 3 ...")
            values[name] = raw
        elif kind in ("ref", "signal", "text"):
            if not isinstance(raw, str):
                raise fail(f"{raw!r} is not a name", where, f"the name of a {meta.get('target', 'signal')}")
            values[name] = raw
        elif kind == "choice":
            if raw not in meta["choices"]:
                raise fail(f"{raw!r} is not one of the choices", where,
                           " | ".join(f'"{c}"' for c in meta["choices"]))
            values[name] = raw
        elif kind == "names":
            if not isinstance(raw, list) or not raw or not all(isinstance(r, str) for r in raw):
                raise fail(f"{raw!r} is not a list of names", where, '["name1", "name2", ...]')
            values[name] = tuple(raw)
        elif kind == "filter":
            values[name] = _filter(raw, where, fail)
        elif kind == "foton":
            values[name] = _foton(raw, where, folder, fail)
        elif kind == "loop":
            measured = isinstance(raw, dict) and "file" in raw
            values[name] = _measured(raw, where, folder, fail) if measured else _filter(raw, where, fail)
        else:
            values[name] = _value(raw, where, meta["shape"], meta["design"], fail)
    return cls(**values)


def _filter(raw, key: str, fail) -> Filter | StateSpaceFilter:
    table = _table(raw, key, fail)
    if set(table) & set(STATESPACE_KEYS):
        return _statespace_filter(table, key, fail)
    _known_keys(table, FILTER_KEYS, key, fail)

    def roots(name):
        items = table.get(name, [])
        if not isinstance(items, list):
            raise fail(f"{name} is not an array", f"{key}.{name}", "an array of frequencies in Hz")
        return tuple(_value(f, f"{key}.{name}", (), False, fail) for f in items)

    def pairs(name):
        items = table.get(name, [])
        if not isinstance(items, list) or not all(isinstance(p, list) and len(p) == 2 for p in items):
            raise fail(f"{name} is not an array of [f, Q] pairs", f"{key}.{name}", "[[f_Hz, Q], ...]")
        return tuple(_value(p, f"{key}.{name}", (2,), False, fail) for p in items)

    parts = {name: roots(name) for name in ("zeros_hz", "poles_hz")} | \
            {name: pairs(name) for name in ("resonant_zeros", "resonant_poles")}
    for kind in ("zeros", "poles"):
        order = len(parts[f"{kind}_hz"]) + 2 * len(parts[f"resonant_{kind}"])
        if order > FILTER_ORDER:
            raise fail(f"the filter has {order} {kind}, over the limit of {FILTER_ORDER} "
                       "(idworkbench.limits.FILTER_ORDER)", key,
                       "a filter of lower order (a longer one loses its precision in polynomial form)")
    return Filter(_value(table.get("gain", 1.0), f"{key}.gain", (), False, fail), parts["zeros_hz"],
                  parts["poles_hz"], parts["resonant_zeros"], parts["resonant_poles"])


def _foton(raw, key: str, folder: Path, fail) -> FotonFilter:
    table = _table(raw, key, fail)
    _known_keys(table, FOTON_KEYS, key, fail)
    if not isinstance(table.get("file"), str) or not isinstance(table.get("module"), str):
        raise fail("a Foton filter needs its file and module", key,
                   'foton = { file = "H1SUSETMX.txt", module = "NAME", filters = [1, 2] }')
    filters = table.get("filters")
    if not isinstance(filters, list):
        raise fail("filters is not a list of FM numbers", f"{key}.filters", "filters = [1, 2]: the sections on")
    try:
        return read_foton_filter(folder / table["file"], table["module"], tuple(filters))
    except ModelError as exc:
        raise fail(exc.message, key, exc.expected) from None


def _measured(table: dict, key: str, folder: Path, fail) -> MeasuredResponse:
    _known_keys(table, MEASURED_KEYS, key, fail)
    if not isinstance(table["file"], str):
        raise fail("file is not a path", f"{key}.file", 'loop = { file = "olg.txt", sign = -1 }')
    try:
        return read_measured_response(folder / table["file"], table.get("sign", 1))
    except ModelError as exc:
        raise fail(exc.message, key, exc.expected) from None


def _statespace_filter(table: dict, key: str, fail) -> StateSpaceFilter:
    _known_keys(table, STATESPACE_KEYS, key, fail)
    missing = [k for k in STATESPACE_KEYS if k not in table]
    if missing:
        raise fail(f"a state-space filter needs a, b, c and d; missing {', '.join(missing)}", key,
                   "a = [[...]], b = [[...]], c = [[...]], d = [[...]]")
    n = len(table["a"]) if isinstance(table["a"], list) else -1
    if n > FILTER_STATES:
        raise fail(f"the state-space filter has {n} states, over the limit of {FILTER_STATES} "
                   "(idworkbench.limits.FILTER_STATES)", f"{key}.a", "a filter of fewer states")
    shapes = {"a": (n, n), "b": (n, 1), "c": (1, n), "d": (1, 1)}
    out = {}
    for k, (rows, cols) in shapes.items():
        m = table[k]
        ok = (isinstance(m, list) and len(m) == rows and all(isinstance(r, list) and len(r) == cols
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r) for r in m))
        if not ok:
            raise fail(f"{k} is not a {rows}x{cols} array of numbers", f"{key}.{k}",
                       f"{rows} rows of {cols} numbers (SISO: a n x n, b n x 1, c 1 x n, d 1 x 1)")
        out[k] = tuple(tuple(float(v) for v in r) for r in m)
    return StateSpaceFilter(**out)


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
        try:
            return float(raw)
        except OverflowError:
            raise fail(f"the number {str(raw)[:20]}... ({len(str(raw))} digits) is too large", key,
                       "a number within the range of a float (1.8e308)") from None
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
