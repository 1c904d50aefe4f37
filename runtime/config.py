"""One config system: typed records whose fields carry unit, range and meaning; layered sources.

Every setting of every section (vehicle, EMS, DP, gateway, mode machine, ...) is a field of a
frozen dataclass declared with :func:`setting` (unit, allowed range or choices, and what it
is / where its value comes from). :func:`build` turns raw values into that record, coercing
types and checking ranges, and every error names the SOURCE that set the bad value: a file
and line (``my.toml:12``), an environment variable (``HIL_EMS__SOCL_FRAC``) or a flag
(``--set ems.socl_frac``). Cross-field rules stay with the record (``__post_init__`` or the
section's own builder) and raise :class:`ConfigError` too.

The layering itself (shipped defaults < ``--config FILE`` < environment < ``--set``) is done by
the app (``gateway/app/config.py``), which knows every section; this module knows none.
Pure: no I/O beyond reading the TOML file it is asked to read.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import MISSING, Field, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
ENV_PREFIX = "HIL_"  # HIL_<SECTION>__<KEY>, e.g. HIL_EMS__SOCL_FRAC=0.36


class ConfigError(ValueError):
    """A setting is unknown, of the wrong type or outside its range (the message names its source)."""


@dataclass(frozen=True)
class Spec:
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""  # what it is, and the source of its default (paper section, datasheet, ASSUMPTION)
    # a rule ranges cannot say (an endpoint's shape, a rig name): raises ValueError saying why;
    # run on the whole value, or on each entry of a tuple
    rule: Callable[[Any], None] | None = None

    def describe(self) -> str:
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(c if c else '""' for c in self.choices))
        elif self.lo is not None or self.hi is not None:
            parts.append(f"[{'' if self.lo is None else _num(self.lo)}, {'' if self.hi is None else _num(self.hi)}]")
        if self.unit:
            parts.append(self.unit)
        return " ".join(parts)


def _num(x: float) -> str:
    return f"{x:g}"


def setting(default: Any = MISSING, *, unit: str = "", lo: float | None = None, hi: float | None = None,
            choices: tuple[str, ...] | None = None, doc: str = "",
            rule: Callable[[Any], None] | None = None) -> Any:
    """A dataclass field with its unit, range and meaning (no default: the value comes from a file)."""
    meta = {"setting": Spec(unit, lo, hi, choices, doc, rule)}
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def spec_of(f: Field[Any]) -> Spec:
    return f.metadata.get("setting", Spec())


def setting_fields(cls: type) -> list[Field[Any]]:
    """The fields of a settings record that are settings (nested records are sections of their own)."""
    return [f for f in fields(cls) if "setting" in f.metadata]


Origins = Mapping[str, str] | str  # key -> where it was set, or one label for every key


def where(origins: Origins, key: str) -> str:
    if isinstance(origins, str):
        return origins
    return origins.get(key, "defaults")


def coerce(label: str, annotation: Any, value: Any) -> Any:
    """``value`` as the field's type (int, float, bool, str, tuple of strings or of floats), or
    ConfigError. A tuple of strings (endpoint lists) may be empty, and one string is taken as a
    list of one, so ``--set telemetry.connect=tcp/127.0.0.1:7447`` needs no brackets."""
    kind = annotation if isinstance(annotation, str) else str(annotation)
    if kind.replace(" ", "").startswith("tuple[str"):
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{label}: expected a list of strings, got {value!r}")
        bad = [v for v in value if not isinstance(v, str)]
        if bad:
            raise ConfigError(f"{label}: every entry must be a string, got {bad[0]!r} in {list(value)!r}")
        return tuple(value)
    kind = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    if "tuple" in kind:
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(f"{label}: expected a non-empty list of numbers, got {value!r}")
        if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
            raise ConfigError(f"{label}: every entry must be a number, got {value!r}")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise ConfigError(f"{label}: every entry must be finite, got {value!r}")
        return out
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                or int(value) != value:
            raise ConfigError(f"{label}: expected an integer, got {value!r}")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{label}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{label}: must be finite, got {value!r}")
    return value


def check(label: str, spec: Spec, value: Any) -> None:
    if spec.choices is not None and value not in spec.choices:
        allowed = ", ".join(c if c else '""' for c in spec.choices)
        raise ConfigError(f"{label} = {value!r}; allowed: {allowed}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        lo, hi = spec.lo, spec.hi
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"{label} = {value!r} is outside the allowed range {spec.describe()}")
    if spec.rule is not None:
        for entry in value if isinstance(value, tuple) else (value,):
            try:
                spec.rule(entry)
            except ValueError as exc:
                raise ConfigError(f"{label}: {exc}") from None


def build(cls: type[T], section: str, values: Mapping[str, Any], origins: Origins = "defaults",
          error: type[ConfigError] = ConfigError, **nested: Any) -> T:
    """The record ``cls`` from ``values`` (missing keys take the field default), validated.

    Unknown keys, wrong types and out-of-range values raise ConfigError naming the source;
    ``nested`` passes sub-records (built as sections of their own) straight through;
    ``error`` is the section's own ConfigError subclass.
    """
    try:
        return _build(cls, section, values, origins, nested)
    except ConfigError as exc:
        if isinstance(exc, error):
            raise
        raise error(str(exc)) from None


def _build(cls: type[T], section: str, values: Mapping[str, Any], origins: Origins,
           nested: Mapping[str, Any]) -> T:
    known = {f.name: f for f in setting_fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"{_label(where(origins, unknown[0]), section, unknown[0])}: unknown key "
                          f"(known in [{section}]: {', '.join(sorted(known))})")
    kwargs: dict[str, Any] = dict(nested)  # e.g. GatewayConfig(mode=ModeConfig(...))
    for name, f in known.items():
        if name not in values:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ConfigError(f"{where(origins, name)}: {section}.{name} is missing")
            continue
        label = _label(where(origins, name), section, name)
        value = coerce(label, f.type, values[name])
        check(label, spec_of(f), value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{section}]: {exc}") from None


def validate(record: Any, section: str, error: type[ConfigError] = ConfigError) -> None:
    """Check a record built directly in code (``__post_init__``): types, choices and ranges.
    Records built from sources go through :func:`build`, whose errors also name the source."""
    try:
        for f in setting_fields(type(record)):
            label = f"{section}.{f.name}"
            value = getattr(record, f.name)
            coerce(label, f.type, value)  # raises on a wrong type; the coerced copy is not kept
            check(label, spec_of(f), value)
    except ConfigError as exc:
        if isinstance(exc, error):
            raise
        raise error(str(exc)) from None


def _label(origin: str, section: str, name: str) -> str:
    key = f"{section}.{name}"
    return origin if origin.endswith(key) else f"{origin}: {key}"


def as_dict(record: Any) -> dict[str, Any]:
    """The settings of a record (nested records left out) as plain values."""
    if not is_dataclass(record):
        raise TypeError(f"{record!r} is not a settings record")
    return {f.name: getattr(record, f.name) for f in setting_fields(type(record))}


# -- sources ---------------------------------------------------------------------------------
_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.-]+)\s*\]\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_-]+)\s*=")
# an unquoted word, endpoint (tcp/127.0.0.1:7447, tcp/[::1]:7447) or path (./z.json5, /etc/z.json5)
# or key expression (hil/rig1/**) or output pattern (runs/{rig}.rrd)
_BARE = re.compile(r"[A-Za-z_./~][A-Za-z0-9_.:/~\[\]@+*{}-]*")


def read_toml(path: str | Path, what: str = "config file") -> tuple[dict[str, Any], dict[str, int]]:
    """A TOML file's tables and the line of each ``section.key``; ConfigError naming the file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a {what}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a TOML {what} (not UTF-8 text at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    lines: dict[str, int] = {}
    section = ""
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            section = header.group(1)
            if "." in section:  # a sub-table [a.b] is key b of [a]: its line is the header's
                lines.setdefault(section, number)
            continue
        key = _KEY.match(line)
        if key and section:
            lines.setdefault(f"{section}.{key.group(1)}", number)
    return data, lines


def parse_value(label: str, text: str) -> Any:
    """A value written as TOML (``900``, ``0.36``, ``"ecms"``, ``[1, 2]``, ``true``); bare words,
    endpoints and paths are taken as strings, so ``--set ems.strategy=ecms``,
    ``--set telemetry.connect=tcp/127.0.0.1:7447`` and ``HIL_TELEMETRY__ZENOH_CONFIG=/etc/z.json5``
    work without quotes."""
    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        if _BARE.fullmatch(text.strip()):
            return text.strip()
        raise ConfigError(f"{label}: {text!r} is not a TOML value (a number, string, list or true/false)") from None


def parse_assignment(text: str, flag: str = "--set") -> tuple[str, str, Any]:
    """``section.key=value`` -> (section, key, value)."""
    lhs, sep, rhs = text.partition("=")
    if not sep or "." not in lhs:
        raise ConfigError(f"{flag} {text!r}: expected section.key=value, e.g. vehicle.aux_power_w=900")
    section, key = (part.strip() for part in lhs.split(".", 1))
    return section, key, parse_value(f"{flag} {section}.{key}", rhs)


def env_assignments(environ: Mapping[str, str]) -> list[tuple[str, str, str, Any]]:
    """``HIL_<SECTION>__<KEY>=value`` variables -> (variable, section, key, value), sorted."""
    out = []
    for name in sorted(environ):
        if not name.startswith(ENV_PREFIX) or "__" not in name[len(ENV_PREFIX):]:
            continue
        section, key = name[len(ENV_PREFIX):].lower().split("__", 1)
        out.append((name, section, key, parse_value(name, environ[name])))
    return out
