"""Channel maps: from the names and units a measurement was recorded in to a model's
signals, written once as a small TOML file.

::

    # data channel = model signal, with a calibration into the model's units
    [channels."H1:SUS-ETMX_L1_TEST_L_EXC"]
    signal = "uim_x_force"
    gain = "free"                 # unknown (N per count): fitted per transfer function

    [channels."H1:CAL-DELTAL_EXTERNAL_DQ"]
    signal = "tst_x"
    gain = 1.0                    # model units per data unit (here m per m)

    [channels.out]                # a text file's channel
    signal = "geo_v1"
    gain = 2.5e-3                 # a number, or a filter in Hz (the model files' keys):
    poles_hz = [0.5]              # zeros_hz, poles_hz, resonant_zeros, resonant_poles

    [[rules]]                     # many channels at once: a regular expression over data
    pattern = 'H1:SUS-ETMX_(?P<stage>M0|L1|L2|L3)_TEST_(?P<dof>[LPY])_EXC'
    signal = "{stage}_drive_{dof}"                      # the named groups, substituted
    rename = { stage = { M0 = "m0", L1 = "uim", L2 = "pum", L3 = "tst" } }
    gain = 1.0

A channel named in ``[channels]`` wins over the rules; the first matching rule is
used; a channel nothing maps keeps its name. The calibration c converts data units to
model units, so a transfer function becomes H_model = c_out / c_in H_data. A "free"
gain marks each transfer function through that channel as known up to one real
factor: a comparison fits it (its shape is compared), a diagnosis refuses it.
"""

from __future__ import annotations

import dataclasses
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import re2  # linear-time matching: a user's pattern can never take exponential time

from ..errors import DataError, unknown_name
from ..limits import read_toml
from ..model.filters import Filter
from .measurement import TransferData

FREE = "free"
FILTER_KEYS = ("zeros_hz", "poles_hz", "resonant_zeros", "resonant_poles")
CHANNEL_KEYS = {"signal", "gain", *FILTER_KEYS}


@dataclass(frozen=True)
class Calibration:
    """Data units to model units: a gain, a filter (Hz), or an unknown ("free") gain."""

    filter: Filter = field(default_factory=Filter)
    free: bool = False

    def response(self, freq_hz: np.ndarray) -> np.ndarray:
        return self.filter.response(freq_hz)


@dataclass(frozen=True)
class Rule:
    """A regular expression over data channel names (RE2 syntax: matched in time linear
    in the name, so no pattern hangs the reader; '(a+)+b' had taken 2.1 s at 24
    characters and x8 per 2 more with Python's engine) and the model signal it maps to."""

    pattern: re2._Regexp
    template: tuple[tuple[str, str | None], ...]   # (literal text, named group or None), in turn
    rename: Mapping[str, Mapping[str, str]]
    calibration: Calibration

    def signal_for(self, channel: str) -> str | None:
        match = self.pattern.fullmatch(channel)
        if match is None:
            return None
        groups = {k: self.rename.get(k, {}).get(v, v) for k, v in match.groupdict().items()}
        return "".join(text + (groups[name] or "" if name else "") for text, name in self.template)


def _template(signal: str, groups: Sequence[str], source: str, where: str) -> tuple[tuple[str, str | None], ...]:
    """A signal template: text with {group} for a named group of the pattern, nothing
    else (str.format's widths and attributes would let a map ask for a gigabyte:
    '{a:>1000000000}')."""
    try:
        parts = list(string.Formatter().parse(signal))
    except ValueError as err:
        raise DataError(f"the signal template is not text with {{group}} fields: {err}", file=source,
                        key=where) from None
    template = []
    for text, name, spec, conversion in parts:
        if name is not None and (name not in groups or spec or conversion):
            raise DataError(f"the signal template's field {{{name}{'!' + conversion if conversion else ''}"
                            f"{':' + spec if spec else ''}}} is not a named group of the pattern", file=source,
                            key=where, expected="{NAME} for a group (?P<NAME>...) of the pattern: "
                                                + (", ".join(groups) or "it has none"))
        template.append((text, name))
    return tuple(template)


def _rename(table, groups: Sequence[str], source: str, where: str) -> dict[str, dict[str, str]]:
    if not isinstance(table, dict) or not all(isinstance(v, dict) and all(isinstance(x, str) for x in v.values())
                                              for v in table.values()):
        raise DataError("rename is not a table of tables of names", file=source, key=where,
                        expected="rename = { GROUP = { MATCHED = \"new\", ... } }")
    unknown = [g for g in table if g not in groups]
    if unknown:
        raise DataError(f"rename names {', '.join(unknown)}, not a named group of the pattern", file=source,
                        key=where, expected=", ".join(groups) or "a pattern with named groups")
    return table


@dataclass(frozen=True)
class ChannelMap:
    channels: Mapping[str, tuple[str, Calibration]] = field(default_factory=dict)
    rules: tuple[Rule, ...] = ()
    source: str = "<map>"

    def lookup(self, channel: str) -> tuple[str, Calibration]:
        """The model signal and calibration of a data channel."""
        if channel in self.channels:
            return self.channels[channel]
        for rule in self.rules:
            signal = rule.signal_for(channel)
            if signal is not None:
                return signal, rule.calibration
        return channel, Calibration()

    def maps(self, channel: str) -> bool:
        """Whether this map names ``channel`` (by a channel entry or a rule)."""
        return channel in self.channels or any(rule.signal_for(channel) is not None for rule in self.rules)

    def apply(self, data: TransferData, signals: Sequence[str] | None = None) -> TransferData:
        """The data renamed to model signals and calibrated into model units; the
        transfer functions through a free gain are listed in ``metadata["free_gain"]``.

        With the model's ``signals``, a data channel the map does not name and that is
        no model signal is left out (a DTT file records more channels than a map
        cares about: the README's suspension file has three), listed in
        ``metadata["unmapped"]``; channel entries that name no data channel are listed
        in ``metadata["unused_map_entries"]``. :func:`notes` says both in words."""
        if signals is not None:
            known = set(signals)
            left = {what: [c for c in names if not self.maps(c) and c not in known]
                    for what, names in (("outputs", data.outputs), ("inputs", data.inputs))}
            if left["outputs"] or left["inputs"]:
                kept = {what: [c for c in names if c not in left[what]]
                        for what, names in (("outputs", data.outputs), ("inputs", data.inputs))}
                if not kept["outputs"] or not kept["inputs"]:
                    raise DataError(f"the map names none of the data's {'outputs' if not kept['outputs'] else 'inputs'}, "
                                    "and none is a model signal", file=self.source,
                                    expected="an entry or a rule for the channels to compare")
                data = data.select(outputs=kept["outputs"], inputs=kept["inputs"])
                data = dataclasses.replace(data, metadata={**data.metadata, "unmapped": left})
        outs = [self.lookup(o) for o in data.outputs]
        ins = [self.lookup(i) for i in data.inputs]
        for names, what in (([s for s, _ in outs], "outputs"), ([s for s, _ in ins], "inputs")):
            twice = sorted({n for n in names if names.count(n) > 1})
            if twice:
                raise DataError(f"several data {what} map to {', '.join(twice)}", file=self.source,
                                expected="one data channel per model signal")
        f = data.frequency_hz
        scale = np.ones(data.response.shape, complex)
        for o, (_, cal) in enumerate(outs):
            scale[:, o, :] *= cal.response(f)[:, None]
        for i, (_, cal) in enumerate(ins):
            scale[:, :, i] /= cal.response(f)[:, None]
        free = [[so, si] for so, co in outs for si, ci in ins if co.free or ci.free]
        metadata = {**data.metadata, "channel_map": self.source,
                    "channels": {"outputs": dict(zip(data.outputs, (s for s, _ in outs))),
                                 "inputs": dict(zip(data.inputs, (s for s, _ in ins)))}}
        if free:
            metadata["free_gain"] = free
        unused = [c for c in self.channels if c not in data.outputs and c not in data.inputs]
        if unused:
            metadata["unused_map_entries"] = unused
        return TransferData(f, data.response * scale, [s for s, _ in outs], [s for s, _ in ins], data.uncertainty,
                            data.coherence, data.averages, list(data.output_units), list(data.input_units),
                            metadata, data.source)


def notes(data: TransferData) -> list[str]:
    """What a channel map left out or did not use, in words (for the command line)."""
    out = []
    for what, names in data.metadata.get("unmapped", {}).items():
        if names:
            out.append(f"data {what} {', '.join(names)} are neither mapped nor model signals: left out "
                       "(name them in the map to use them)")
    unused = data.metadata.get("unused_map_entries")
    if unused:
        out.append(f"map entries for {', '.join(unused)} name no channel of the data")
    return out


def _calibration(table: Mapping, where: str, source: str) -> Calibration:
    gain = table.get("gain", 1.0)
    for k in ("gain", *FILTER_KEYS):          # true is no number, though Python counts it as 1
        if k in table and any(isinstance(x, bool) for x in _flat(table[k])):
            raise DataError(f"{k} = {str(table[k])[:40]} holds true or false", file=source, key=f"{where}.{k}",
                            expected="numbers" if k != "gain" else 'a finite nonzero number or "free"')
    if gain == FREE:
        if any(k in table for k in FILTER_KEYS):
            raise DataError("a free gain takes no filter", file=source, key=where, expected='gain = "free" alone')
        return Calibration(free=True)
    try:
        for k in FILTER_KEYS:
            entries = table.get(k, [])
            pairs = k.startswith("resonant")
            if not isinstance(entries, list) or not all(
                    isinstance(x, list) and len(x) == 2 if pairs else not isinstance(x, (list, dict, str))
                    for x in entries):
                raise TypeError(f"{k} = {str(entries)[:40]}")
        fil = Filter(float(gain), *(tuple(tuple(float(v) for v in x) if isinstance(x, list) else float(x)
                                          for x in table.get(k, ())) for k in FILTER_KEYS))
        if not all(np.all(np.isfinite(c)) for c in fil.polynomials()):
            raise ValueError("its zeros, poles and gain must be finite numbers")
    except (TypeError, ValueError, OverflowError) as err:
        raise DataError(f"bad calibration: {err}", file=source, key=where,
                        expected='gain = number or "free", zeros_hz / poles_hz = [Hz, ...], '
                                 "resonant_zeros / resonant_poles = [[Hz, Q], ...]") from None
    if not (np.isfinite(fil.gain) and fil.gain != 0):
        raise DataError(f"gain {gain!r}", file=source, key=f"{where}.gain", expected='a finite nonzero number or "free"')
    return Calibration(fil)


def _flat(value) -> list:
    return [x for v in value for x in _flat(v)] if isinstance(value, list) else [value]


def read_channel_map(path: str | Path) -> ChannelMap:
    """A channel map file (the format above); errors name the file and the key."""
    source = str(path)
    data = read_toml(path, "channel map")
    unknown = set(data) - {"channels", "rules"}
    if unknown:
        raise DataError(f"unknown section(s) {', '.join(sorted(unknown))}", file=source, expected="channels, rules")
    for section, kind in (("channels", dict), ("rules", list)):
        if not isinstance(data.get(section, kind()), kind):
            raise DataError(f"{section} is not a {'table' if kind is dict else 'list of tables'}", file=source,
                            key=section, expected="[channels.NAME] tables" if kind is dict else "[[rules]] tables")
    channels = {}
    for name, table in data.get("channels", {}).items():
        where = f"channels.{name}"
        if not isinstance(table, dict) or not isinstance(table.get("signal"), str):
            raise DataError("needs a model signal", file=source, key=where, expected='signal = "NAME"')
        extra = set(table) - CHANNEL_KEYS
        if extra:
            raise DataError(f"unknown key(s) {', '.join(sorted(extra))}", file=source, key=where,
                            expected=", ".join(sorted(CHANNEL_KEYS)))
        channels[name] = (table["signal"], _calibration(table, where, source))
    rules = []
    options = re2.Options()
    options.log_errors = False             # the error is ours to report, located
    for k, table in enumerate(data.get("rules", [])):
        where = f"rules[{k}]"
        if not isinstance(table, dict):
            raise DataError("a rule is not a table", file=source, key=where, expected="[[rules]] with pattern, signal")
        missing = [k for k in ("pattern", "signal") if not isinstance(table.get(k), str)]
        if missing:
            raise DataError(f"needs {', '.join(missing)} as text", file=source, key=where,
                            expected="pattern (a regular expression with named groups) and signal")
        extra = set(table) - CHANNEL_KEYS - {"pattern", "rename"}
        if extra:
            raise DataError(f"unknown key(s) {', '.join(sorted(extra))}", file=source, key=where,
                            expected=", ".join(sorted(CHANNEL_KEYS | {"pattern", "rename"})))
        try:
            pattern = re2.compile(table["pattern"], options)
        except re2.error as err:
            message = err.args[0].decode(errors="replace") if err.args and isinstance(err.args[0], bytes) else err
            raise DataError(f"not a regular expression: {message}", file=source, key=f"{where}.pattern",
                            expected="RE2 syntax (Python's, without backreferences and lookarounds)") from None
        groups = list(pattern.groupindex)
        rules.append(Rule(pattern, _template(table["signal"], groups, source, f"{where}.signal"),
                          _rename(table.get("rename", {}), groups, source, f"{where}.rename"),
                          _calibration({k: v for k, v in table.items() if k not in ("pattern", "signal", "rename")},
                                       where, source)))
    return ChannelMap(channels, tuple(rules), source)


def channel_map(items: Sequence[str] | None) -> ChannelMap | None:
    """The command line's ``--map``: one map file, or DATA=MODEL renames."""
    if not items:
        return None
    if len(items) == 1 and "=" not in items[0]:
        return read_channel_map(items[0])
    pairs = {}
    for item in items:
        data_name, sep, signal = item.partition("=")
        if not sep or not data_name or not signal:
            raise DataError(f"--map takes a map file or DATA=MODEL pairs, not {item!r}", key="--map")
        pairs[data_name] = (signal, Calibration())
    return ChannelMap(pairs, (), "--map")


def check_signals(data: TransferData, inputs: Sequence[str], outputs: Sequence[str]) -> None:
    """Every data channel must be a model signal: else an error naming the channel,
    the file, and the model's nearest signals."""
    for names, pool, what in ((data.outputs, outputs, "output"), (data.inputs, inputs, "input")):
        for name in names:
            if name not in pool:
                raise unknown_name(f"model {what} for the data channel", name, pool,
                                   file=data.source or data.metadata.get("source"),
                                   hint="or a channel map (--map) naming its model signal")
