"""Scene parameters: declared once with units, defaults and ranges; checked before any solve.

A scene declares its parameters as ``Param`` objects. Values come from the
defaults, then a TOML scene file, then ``--set key=value`` overrides; every
value is converted and range-checked here, and anything wrong (an unknown
key, a wrong type, a value out of range) raises ``ConfigError`` naming the key
before a mesh is built.

A TOML scene file::

    scene = "inflation"          # a built-in scene name
    [parameters]
    h = 1.0                      # mm
    pressure = 0.004             # MPa
"""

from __future__ import annotations

import difflib
import math
import tomllib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """Bad scene input; the message names the offending key."""


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    unit: str = ""
    help: str = ""
    kind: str = "float"  # float | int | str | bool | floats
    min: float | None = None
    max: float | None = None
    min_inclusive: bool = True
    choices: tuple | None = None
    section: str = ""  # the group it is listed in (``fenform list``) and may be given in (TOML)

    def convert(self, value, source: str = ""):
        where = f" (from {source})" if source else ""
        try:
            v = self._coerce(value)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"parameter '{self.name}'{where}: expected {self._kind_text()}, got {value!r}") from err
        values = v if isinstance(v, tuple) else (v,)
        for x in values:
            if isinstance(x, float) and not math.isfinite(x):
                raise ConfigError(f"parameter '{self.name}'{where}: must be finite, got {value!r}")
            if self.min is not None and (x < self.min or (x == self.min and not self.min_inclusive)):
                op = ">=" if self.min_inclusive else ">"
                raise ConfigError(f"parameter '{self.name}'{where}: must be {op} {self.min:g} {self.unit}, got {x!r}")
            if self.max is not None and x > self.max:
                raise ConfigError(f"parameter '{self.name}'{where}: must be <= {self.max:g} {self.unit}, got {x!r}")
        if self.choices is not None and v not in self.choices:
            raise ConfigError(f"parameter '{self.name}'{where}: must be one of {', '.join(map(str, self.choices))}; "
                              f"got {value!r}")
        return v

    def _kind_text(self):
        return {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
                "floats": "a list of numbers (comma separated)"}[self.kind]

    def _coerce(self, value):
        if self.kind == "float":
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if self.kind == "int":
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if self.kind == "bool":
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
                return value.lower() in ("true", "1", "yes")
            raise TypeError
        if self.kind == "str":
            if not isinstance(value, str):
                raise TypeError
            return value
        if self.kind == "floats":
            if isinstance(value, str):
                value = [v for v in value.strip("[]() ").split(",") if v.strip()]
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = [value]
            if not isinstance(value, (list, tuple)) or not value:
                raise TypeError
            return tuple(float(v) for v in value)
        raise ValueError(f"unknown parameter kind {self.kind!r}")


def in_sections(params: list[Param], sections: dict[str, tuple[str, ...]]) -> list[Param]:
    """``params`` with their ``section`` set from {section: names}; every parameter must be in one
    (a ValueError names those that are not or that do not exist), the order of ``params`` kept."""
    where = {name: sec for sec, names in sections.items() for name in names}
    names = {p.name for p in params}
    missing, extra = [p.name for p in params if p.name not in where], sorted(set(where) - names)
    if missing or extra:
        raise ValueError(f"in_sections: not in a section: {missing}; not a parameter: {extra}")
    return [dataclasses.replace(p, section=where[p.name]) for p in params]


def _unknown(key: str, known) -> ConfigError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f"; did you mean '{close[0]}'?" if close else f"; known: {', '.join(sorted(known))}"
    return ConfigError(f"unknown parameter '{key}'{hint}")


def resolve(params: list[Param], file_values: dict | None = None, overrides: list[str] | None = None) -> dict:
    """Defaults <- scene-file values <- ``key=value`` overrides, all checked."""
    spec = {p.name: p for p in params}
    values = {p.name: p.default for p in params}
    for key, raw in (file_values or {}).items():
        if key not in spec:
            raise _unknown(key, spec)
        values[key] = spec[key].convert(raw, "scene file")
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, raw = (s.strip() for s in item.split("=", 1))
        if key not in spec:
            raise _unknown(key, spec)
        values[key] = spec[key].convert(raw, "--set")
    return values


def read_scene_file(path) -> tuple[str, dict, dict]:
    """(scene name, parameter values, {parameter: section it was given in}) from a TOML scene
    file; values may be given in [parameters] or in [parameters.<section>] tables."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as err:
        raise ConfigError(f"scene file {str(path)!r} does not exist") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"scene file {str(path)!r} is not valid TOML: {err}") from err
    extra = set(data) - {"scene", "parameters"}
    if extra:
        raise ConfigError(f"scene file {str(path)!r}: unknown top-level key '{sorted(extra)[0]}' "
                          "(expected 'scene' and a [parameters] table)")
    if "scene" not in data or not isinstance(data["scene"], str):
        raise ConfigError(f"scene file {str(path)!r}: key 'scene' (the built-in scene name) is missing")
    values = data.get("parameters", {})
    if not isinstance(values, dict):
        raise ConfigError(f"scene file {str(path)!r}: 'parameters' must be a table")
    flat, sections = {}, {}
    for key, value in values.items():  # [parameters.<section>] tables: their keys, flattened
        items = value.items() if isinstance(value, dict) else [(key, value)]
        for k, v in items:
            if k in flat:
                raise ConfigError(f"scene file {str(path)!r}: parameter '{k}' is given twice")
            flat[k] = v
            if isinstance(value, dict):
                sections[k] = key
    return data["scene"], flat, sections


def check_sections(params: list[Param], sections: dict[str, str], source: str = ""):
    """Each parameter given in a [parameters.<section>] table must belong to that section
    (``read_scene_file``'s third value); ConfigError naming the parameter and both sections."""
    where = {p.name: p.section for p in params}
    for key, section in sections.items():
        if key in where and where[key] != section:
            known = where[key] or "none (give it under [parameters])"
            raise ConfigError(f"{source}parameter '{key}' is given in section '{section}'; its section is {known}")
