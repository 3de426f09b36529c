"""One TOML loader for every file the project reads: launch files, wall specs and servo maps.

`read` reads a file and parses it (a missing file, or a TOML error with its line and column, is a
clear error); `build` turns the parsed tables into typed dataclasses: an unknown key names its
section and the known keys, a missing required key (a field without a default) is named, a wrong
type says what was expected, and every dataclass built may check its own values (`check()` for a
section at a fixed place, `check_at(where)` for one whose place the file decides). Every message is
raised as the caller's error class, so each file keeps its own exception type.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

# field metadata: a field the file does not set (the file's own text and path, say)
NOT_IN_FILE: Mapping[str, Any] = {"toml": False}


class ConfigError(ValueError):
    """A configuration file that cannot be used as it is."""


def keyed(types_by_key: Mapping[str, type]) -> Mapping[str, Any]:
    """Field metadata for a `dict[str, X]` table whose keys are a known set, each with its own
    dataclass type: `[section.key]` is built into `types_by_key[key]`, any other key is refused."""
    return {"toml_keyed": dict(types_by_key)}


def read(path: str | Path, what: str, error: type[ConfigError] = ConfigError) -> tuple[str, dict[str, Any]]:
    """The text of a TOML file and its parsed tables; `what` ("config", "servo map") names it in errors."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise error(f"cannot read {what} {p}: {exc.strerror}") from None
    return text, parse(text, str(p), error)


def parse(text: str, source: str, error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """Parsed TOML text; tomllib's message gives the line and column of a syntax error."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {exc}") from None


def load(cls: type[T], path: str | Path, what: str, error: type[ConfigError] = ConfigError) -> tuple[T, str]:
    """`cls` built from the file at `path`, and the file's text; every error starts with the path."""
    text, data = read(path, what, error)
    return build_file(cls, data, str(path), error), text


def build_file(cls: type[T], data: Mapping[str, Any], source: str, error: type[ConfigError] = ConfigError) -> T:
    """`build` of a whole file, its errors (the checks' too) prefixed with `source` and raised as `error`."""
    try:
        return build(cls, data, "", error)
    except ConfigError as exc:
        raise error(f"{source}: {exc}") from None


def build(cls: type[T], data: Mapping[str, Any], where: str, error: type[ConfigError] = ConfigError) -> T:
    """A `cls` dataclass from a parsed table at `where` ("" for the top level, "controller")."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)  # type: ignore[arg-type]  # T: any dataclass
              if f.metadata.get("toml", True)}
    here = where or "top level"
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise error(f"{here}: unknown key(s) {unknown}; " + _known(fields))
    required = [n for n, f in fields.items() if f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING]
    missing = [n for n in required if n not in data]
    if missing:
        raise error(f"{here}: missing key(s) {missing}")
    values = {}
    for k, v in data.items():
        at = f"{where}.{k}" if where else k
        by_key = fields[k].metadata.get("toml_keyed")
        values[k] = _keyed(v, by_key, at, error) if by_key is not None else _coerce(v, hints[k], at, error)
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None:
        check()
    check_at = getattr(obj, "check_at", None)
    if check_at is not None:
        check_at(where)
    return obj


def _known(fields: Mapping[str, object]) -> str:
    return f"known: {sorted(fields)}" if fields else "this section takes no keys"


def _keyed(value: Any, by_key: Mapping[str, type], where: str, error: type[ConfigError]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise error(f"{where} must be a table, not {value!r}")
    unknown = sorted(set(value) - set(by_key))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; " + _known(by_key))
    return {k: _coerce(v, by_key[k], f"{where}.{k}", error) for k, v in value.items()}


def _coerce(value: Any, typ: Any, where: str, error: type[ConfigError]) -> Any:
    origin = typing.get_origin(typ)
    if dataclasses.is_dataclass(typ):
        if not isinstance(value, dict):
            raise error(f"{where} must be a table")
        return build(typing.cast(type, typ), value, where, error)
    if origin is list:
        if not isinstance(value, list):
            raise error(f"{where} must be a list, not {value!r}")
        (item,) = typing.get_args(typ)
        return [_coerce(v, item, f"{where}[{i}]", error) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise error(f"{where} must be a table, not {value!r}")
        _, item = typing.get_args(typ)
        return {k: _coerce(v, item, f"{where}.{k}", error) for k, v in value.items()}
    if isinstance(typ, types.UnionType) or origin is typing.Union:
        # only "X | None": TOML has no null, so a value present is an X
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if len(args) != 1:
            raise error(f"{where}: unsupported union type {typ}")
        return _coerce(value, args[0], where, error)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{where} must be a number, not {value!r}")
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(f"{where} must be an integer, not {value!r}")
        return value
    if typ in (str, bool):
        if not isinstance(value, typ):
            raise error(f"{where} must be a {typ.__name__}, not {value!r}")
        return value
    return value
