"""The plant's own reading of the TOML configs (it must not import rt_controller).

Reading the crane file independently of the controller is deliberate: the twin and
the controller's model are two interpretations of the same numbers, and their
agreement is tested. A schema maps section -> key -> kind, where kind is one of
"float", "int", "str", "bool", ("vec", n), "range", or a nested schema for a
sub-table. Errors name the file, the key and what was expected.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


class PlantConfigError(ValueError):
    pass


def _num_ok(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _check(path: Path, where: str, v: Any, kind: Any) -> Any:
    def bad(expected: str) -> PlantConfigError:
        return PlantConfigError(f"{path}: {where}: expected {expected}, got {v!r}")

    if isinstance(kind, dict):
        if not isinstance(v, dict):
            raise bad("a table")
        return check_table(path, where, v, kind)
    if kind == "float":
        if not _num_ok(v):
            raise bad("a finite number")
        return float(v)
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("an integer")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise bad("a string")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if kind == "range":
        if not (isinstance(v, list) and len(v) == 2 and all(map(_num_ok, v)) and v[0] < v[1]):
            raise bad("[min, max] with min < max")
        return (float(v[0]), float(v[1]))
    if isinstance(kind, tuple) and kind[0] == "vec":
        n = kind[1]
        if not (isinstance(v, list) and len(v) == n and all(map(_num_ok, v))):
            raise bad(f"an array of {n} finite numbers")
        return tuple(float(x) for x in v)
    raise AssertionError(f"unknown schema kind {kind!r}")


def check_table(path: Path, where: str, tbl: dict, schema: dict, optional: frozenset = frozenset()) -> dict:
    prefix = f"{where}." if where else ""
    unknown = sorted(set(tbl) - set(schema))
    if unknown:
        raise PlantConfigError(f"{path}: {prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(schema))})")
    out = {}
    for key, kind in schema.items():
        if key not in tbl:
            if key in optional:
                continue
            raise PlantConfigError(f"{path}: {prefix}{key}: missing")
        out[key] = _check(path, prefix + key, tbl[key], kind)
    return out


def read_toml(path: str | Path, schema: dict, optional: frozenset = frozenset()) -> dict:
    path = Path(path)
    try:
        with open(path, "rb") as f:
            tbl = tomllib.load(f)
    except FileNotFoundError:
        raise PlantConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise PlantConfigError(f"{path}: not valid TOML: {exc}") from None
    return check_table(path, "", tbl, schema, optional)


def positive(path: Path, where: str, v: float) -> float:
    if not v > 0:
        raise PlantConfigError(f"{path}: {where}: must be > 0, got {v}")
    return v
