"""Crane parameters from ``configs/crane/*.toml``: an immutable, typed, validated object.

Table 7 (geometry, inertia), section 4.3 (actuators) and section 4.5 (initial
configuration) of the 7-DOF paper (../shared/seeds/000_b9ee4bbc174662ee.txt).

Strokes are not in the paper; the defaults in kbc7.toml are chosen from the geometry:
the cosine laws of App. B (eqs. (136), (138), (141), (143)) are defined only while the
actuator triangle closes, |b1 - b4| <= d1 + lb2 <= b1 + b4 (boom) and
|c1 - c3| <= d2 + lc2 <= c1 + c3 (jib). With Table 7 that is d1 in [-0.013, 2.223] m and
d2 in [-2.0, 2.123] m; we take the 9-DOF paper's 2 m boom-cylinder stroke [0, 2] for
both cylinders (jib angle theta2 from 93.9 deg folded to 0 deg straight). The
extension body is 2 * lcog3_x = 2 m long; a 1.5 m stroke keeps 0.5 m of it in the jib.

Any missing, unknown or ill-typed key, or impossible value, raises ConfigError naming
the file, the key and what was expected.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from protocol.limits import copies_problem


class ConfigError(ValueError):
    """A configuration file is unusable; the message names file, key and expectation."""


_GEOMETRY = ("l0 l1 l2 l4 lb1_x lb1_z lb4_x lb4_y lc1_x lc1_y lc3_x lc3_y lb2 lc2 lcog0_x lcog0_y lcog1_x "
             "lcog1_y lcog2_x lcog2_y lcog3_x lcog3_y lcog_b1 lcog_b2 lcog_c1 lcog_c2 lw_x lw_y ls0_x ls0_y "
             "ls1_x ls1_y r_w r_0 r_1 r_2").split()
BODIES = ("base", "boom", "jib", "ext", "winch", "s0", "s1", "s2", "b1", "b2", "c1", "c2")
"""Rigid bodies with mass and inertia (the payload is a point mass; the slew motor is J_a)."""
_POSITIVE_GEOMETRY = ("l0", "l1", "l2", "lb2", "lc2", "r_w", "r_0", "r_1", "r_2")


@dataclass(frozen=True)
class CraneParams:
    """All crane constants (SI). ``geometry`` maps Table 7 names (``l0``, ``lb1_x`` ...) to m."""

    name: str
    source_file: str
    geometry: Mapping[str, float]
    masses: Mapping[str, float]            # BODIES + "payload", kg
    inertias: Mapping[str, tuple[float, float, float]]  # BODIES, principal [Ixx, Iyy, Izz], kg m^2
    J_a: float                             # slew motor inertia, kg m^2
    N: float                               # slew gear ratio
    act_b: tuple[float, ...]               # actuator lag constants b_i, 1/s
    act_deadzone: tuple[float, ...]        # N or N m
    act_saturation: tuple[float, ...]      # N or N m
    strokes: Mapping[str, tuple[float, float]]  # d1, d2, d3, l8: (min, max), m
    initial: Mapping[str, float]           # theta0, d1, d2, d3, l8, theta6, theta7
    g: float                               # m/s^2

    def __getattr__(self, name: str) -> float:
        # geometry constants read as attributes: p.l0, p.lb1_x, ...
        geo = self.__dict__.get("geometry")
        if geo is not None and name in geo:
            return geo[name]
        raise AttributeError(name)

    def digest_items(self) -> list[tuple[str, Any]]:
        """Everything that determines the model, for cache keys."""
        out: list[tuple[str, Any]] = []
        for f in fields(self):
            if f.name == "source_file":
                continue
            v = getattr(self, f.name)
            out.append((f.name, sorted(v.items()) if isinstance(v, Mapping) else v))
        return out


def _err(path: Path, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {msg}")


def take_table(path: Path, tbl: dict, section: str, spec: dict[str, str]) -> dict[str, Any]:
    """Check one table against ``spec`` (key -> 'float' | 'int' | 'vec3' | 'vec4' | 'vec5' | 'range' | 'str')."""
    if section not in tbl:
        raise _err(path, f"[{section}]", "missing section")
    sec = tbl[section]
    if not isinstance(sec, dict):
        raise _err(path, f"[{section}]", "expected a table")
    unknown = sorted(set(sec) - set(spec))
    if unknown:
        raise _err(path, f"[{section}] {unknown[0]}", f"unknown key (known: {', '.join(sorted(spec))})")
    out: dict[str, Any] = {}
    for key, kind in spec.items():
        where = f"[{section}] {key}"
        if key not in sec:
            raise _err(path, where, f"missing, expected {kind}")
        v = sec[key]
        if kind == "str":
            if not isinstance(v, str):
                raise _err(path, where, f"expected a string, got {type(v).__name__}")
            out[key] = v
            continue
        if kind == "bool":
            if not isinstance(v, bool):
                raise _err(path, where, f"expected true or false, got {v!r}")
            out[key] = v
            continue
        if kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise _err(path, where, f"expected an integer, got {v!r}")
            out[key] = v
            continue
        if kind == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise _err(path, where, f"expected a finite number, got {v!r}")
            out[key] = float(v)
            continue
        n = {"vec3": 3, "vec4": 4, "vec5": 5, "vec7": 7, "range": 2}[kind]
        if (not isinstance(v, list) or len(v) != n
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
            raise _err(path, where, f"expected an array of {n} finite numbers, got {v!r}")
        vals = tuple(float(x) for x in v)
        if kind == "range" and not vals[0] < vals[1]:
            raise _err(path, where, f"expected [min, max] with min < max, got {v!r}")
        out[key] = vals
    return out


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_crane(path: str | Path) -> CraneParams:
    """Load and validate a crane file (see configs/crane/kbc7.toml)."""
    path = Path(path)
    tbl = _read_toml(path)
    sections = {"meta", "geometry", "inertia", "actuators", "strokes", "initial", "environment"}
    unknown = sorted(set(tbl) - sections)
    if unknown:
        raise _err(path, f"[{unknown[0]}]", f"unknown section (known: {', '.join(sorted(sections))})")
    meta = take_table(path, tbl, "meta", {"name": "str", "source": "str"})
    geo = take_table(path, tbl, "geometry", {k: "float" for k in _GEOMETRY})
    ispec = {f"m_{b}": "float" for b in BODIES} | {f"I_{b}": "vec3" for b in BODIES}
    ispec |= {"m_payload": "float", "J_a": "float", "N": "float"}
    ine = take_table(path, tbl, "inertia", ispec)
    act = take_table(path, tbl, "actuators", {"b": "vec5", "deadzone": "vec5", "saturation": "vec5"})
    strokes = take_table(path, tbl, "strokes", {k: "range" for k in ("d1", "d2", "d3", "l8")})
    init = take_table(path, tbl, "initial", {k: "float" for k in ("theta0", "d1", "d2", "d3", "l8", "theta6", "theta7")})
    env = take_table(path, tbl, "environment", {"g": "float"})

    for k in _POSITIVE_GEOMETRY:
        if geo[k] <= 0:
            raise _err(path, f"[geometry] {k}", f"must be > 0, got {geo[k]}")
    for k in [f"m_{b}" for b in BODIES] + ["m_payload", "J_a", "N"]:
        if ine[k] <= 0:
            raise _err(path, f"[inertia] {k}", f"must be > 0, got {ine[k]}")
    for b in BODIES:
        I = ine[f"I_{b}"]
        # principal moments of a real body: positive and obeying the triangle inequality
        if min(I) <= 0 or I[0] + I[1] < I[2] - 1e-9 or I[1] + I[2] < I[0] - 1e-9 or I[0] + I[2] < I[1] - 1e-9:
            raise _err(path, f"[inertia] I_{b}",
                       f"principal inertia {list(I)} is not positive definite / physically realisable")
    for k, v in act.items():
        if min(v) <= 0 and k != "deadzone" or min(v) < 0:
            raise _err(path, f"[actuators] {k}", f"must be positive, got {list(v)}")
    if env["g"] <= 0:
        raise _err(path, "[environment] g", f"must be > 0, got {env['g']}")

    # App. B: the actuator triangles must close over the whole stroke (arccos arguments in [-1, 1])
    b1 = math.hypot(geo["lb1_x"], geo["l0"] - geo["lb1_z"])     # eq. (134)
    b4 = math.hypot(geo["lb4_x"], geo["lb4_y"])                 # eq. (135)
    c1 = math.hypot(geo["lc1_x"], geo["lc1_y"])                 # eq. (139)
    c3 = math.hypot(geo["lc3_x"], geo["lc3_y"])                 # eq. (140), read as c3 (errata)
    for dk, lk, s1, s2 in (("d1", "lb2", b1, b4), ("d2", "lc2", c1, c3)):
        lo, hi = abs(s1 - s2) - geo[lk], s1 + s2 - geo[lk]
        smin, smax = strokes[dk]
        if smin < lo - 1e-12 or smax > hi + 1e-12:
            raise _err(path, f"[strokes] {dk}",
                       f"stroke [{smin}, {smax}] leaves the range [{lo:.4f}, {hi:.4f}] where the intermediate-angle "
                       f"arccos of App. B is within [-1, 1]")
    for dk in ("d1", "d2", "d3"):
        if not strokes[dk][0] <= init[dk] <= strokes[dk][1]:
            raise _err(path, f"[initial] {dk}", f"{init[dk]} is outside the stroke {list(strokes[dk])}")
    if not strokes["l8"][0] <= init["l8"] <= strokes["l8"][1] or strokes["l8"][0] <= 0:
        raise _err(path, "[initial] l8", f"{init['l8']} outside the positive range {list(strokes['l8'])}")

    masses = {b: ine[f"m_{b}"] for b in BODIES} | {"payload": ine["m_payload"]}
    inertias = {b: ine[f"I_{b}"] for b in BODIES}
    return CraneParams(
        name=meta["name"], source_file=str(path), geometry=MappingProxyType(geo),
        masses=MappingProxyType(masses), inertias=MappingProxyType(inertias), J_a=ine["J_a"], N=ine["N"],
        act_b=act["b"], act_deadzone=act["deadzone"], act_saturation=act["saturation"],
        strokes=MappingProxyType(strokes), initial=MappingProxyType(init), g=env["g"],
    )


CONTROLLER_SCHEMA = {
    "trajectory": {k: "float" for k in ("x_rate", "x_until", "y_rate", "y_until", "z_rate", "z_until", "l_rate",
                                        "l_from", "l_until", "scale")},
    "modifier": {"mode": "str", "rho_x_per_s": "float", "rho_y_per_s": "float", "rho_z_per_s": "float",
                 "rho_l_per_s": "float", "xi_x_bounds": "range", "xi_y_bounds": "range", "xi_z_bounds": "range",
                 "xi_l_bounds": "range", "xi_initial": "vec4", "plumb": "str",
                 "damping_per_s": "float", "damping_leak_s": "float", "damping_limit_m": "float",
                 "xy_law": "str", "gain_xy_per_m_s": "float", "gradient_error_limit_m": "float"},
    "optimizer": {"kappa": "float", "i_max": "int", "delta_max_per_s": "vec4", "tolerance_m_per_s": "float"},
    "smc": {k: "vec7" for k in ("lambda", "k_alpha", "phi_alpha", "k_beta", "phi_beta")},
    "reference": {"omega": "float", "zeta": "float", "resume_blend_s": "float"},
    "loop": {"spin_margin_s": "float", "fine_spin_s": "float", "phase_offset_frac": "float", "phase_offset_max_frac": "float",
             "phase_offset_adaptive": "bool", "phase_margin_s": "float", "rt_priority": "int",
             "state_timeout_periods": "int", "recover_wait_s": "float", "start_timeout_s": "float",
             "nonfinite_stop_ticks": "int", "late_state_grace_frac": "float",
             "align_states": "int", "command_copies": "int"},
    "diagnostics": {k: "float" for k in ("warn_lateness_us", "error_lateness_us", "warn_compute_us", "error_compute_us")},
}


def load_controller_config(path: str | Path | None = None) -> dict:
    """configs/controller.toml, checked like the crane file (file, key and expectation in errors)."""
    path = Path(path) if path else default_config_path().parent.parent / "controller.toml"
    tbl = _read_toml(path)
    unknown = sorted(set(tbl) - set(CONTROLLER_SCHEMA))
    if unknown:
        raise _err(path, f"[{unknown[0]}]", f"unknown section (known: {', '.join(CONTROLLER_SCHEMA)})")
    out = {sec: take_table(path, tbl, sec, spec) for sec, spec in CONTROLLER_SCHEMA.items()}
    if out["modifier"]["mode"] not in ("off", "static", "selftune"):
        raise _err(path, "[modifier] mode", f"expected off, static or selftune, got {out['modifier']['mode']!r}")
    if out["modifier"]["plumb"] not in ("tilt", "apparent"):
        raise _err(path, "[modifier] plumb", f"expected tilt or apparent, got {out['modifier']['plumb']!r}")
    if out["modifier"]["xy_law"] not in ("sign", "gradient"):
        raise _err(path, "[modifier] xy_law", f"expected sign or gradient, got {out['modifier']['xy_law']!r}")
    for key in ("damping_per_s", "damping_limit_m", "gain_xy_per_m_s"):
        if out["modifier"][key] < 0:
            raise _err(path, f"[modifier] {key}", "must be >= 0")
    if out["modifier"]["gradient_error_limit_m"] <= 0:
        raise _err(path, "[modifier] gradient_error_limit_m", "must be > 0 m")
    if out["modifier"]["damping_leak_s"] <= 0:
        raise _err(path, "[modifier] damping_leak_s", "must be > 0 s")
    if out["optimizer"]["i_max"] < 1:
        raise _err(path, "[optimizer] i_max", "must be >= 1")
    if (why := copies_problem(out["loop"]["command_copies"])) is not None:
        raise _err(path, "[loop] command_copies", why)
    return out


def default_config_path() -> Path:
    return Path(__file__).resolve().parent.parent / "configs" / "crane" / "kbc7.toml"


def inertia_matrix(p: CraneParams, body: str) -> np.ndarray:
    return np.diag(p.inertias[body])
