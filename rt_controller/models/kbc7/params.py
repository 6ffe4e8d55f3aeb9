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

Keys and types are kbc_config's CRANE_KBC7 schema (shared with the plant); the checks of
physical realisability below are the controller's. Any missing, unknown or ill-typed key,
or impossible value, raises kbc_config.ConfigError naming the file, the key and what was
expected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from kbc_config import CRANE_KBC7, fail, load, resolve
from kbc_config.schemas import KBC7_BODIES

BODIES = KBC7_BODIES
_POSITIVE_GEOMETRY = ("l0", "l1", "l2", "lb2", "lc2", "r_w", "r_0", "r_1", "r_2")


@dataclass(frozen=True)
class CraneParams:
    """All crane constants (SI). ``geometry`` maps Table 7 names (``l0``, ``lb1_x`` ...) to m."""

    name: str
    source_file: str
    geometry: Mapping[str, float]
    masses: Mapping[str, float]  # BODIES + "payload" (+ a crane's other point masses, kbc9: "hook"), kg
    inertias: Mapping[str, tuple[float, float, float]]  # BODIES, principal [Ixx, Iyy, Izz], kg m^2
    J_a: float  # slew motor inertia, kg m^2
    N: float  # slew gear ratio
    act_b: tuple[float, ...]  # actuator lag constants b_i, 1/s
    act_deadzone: tuple[float, ...]  # N or N m
    act_saturation: tuple[float, ...]  # N or N m
    strokes: Mapping[str, tuple[float, float]]  # d1, d2, d3, l8: (min, max), m
    initial: Mapping[str, float]  # theta0, d1, d2, d3, l8, theta6, theta7
    g: float  # m/s^2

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


def load_crane(
    path: str | Path | None = None, schema: dict | None = None, default: str = "crane/kbc7.toml"
) -> CraneParams:
    """Load and validate a crane file (default: the packaged configs/crane/kbc7.toml).

    ``schema``/``default``: another crane of the same arm (kbc9: kbc_config.CRANE_KBC9,
    crane/kbc9.toml); its extra ``m_*`` keys are point masses (``masses[name]``), its extra
    geometry keys lengths that must be positive."""
    path = resolve(path or default)
    tbl = load(path, schema or CRANE_KBC7)
    meta, geo, ine, act = tbl["meta"], tbl["geometry"], tbl["inertia"], tbl["actuators"]
    strokes, init, env = tbl["strokes"], tbl["initial"], tbl["environment"]
    extra_geo = [k for k in geo if k not in CRANE_KBC7["geometry"]]
    point_masses = [k[2:] for k in ine if k.startswith("m_") and k[2:] not in BODIES and k != "m_payload"]

    for k in (*_POSITIVE_GEOMETRY, *extra_geo):
        if geo[k] <= 0:
            raise fail(path, "geometry", k, f"must be > 0, got {geo[k]}")
    for k in [f"m_{b}" for b in BODIES] + ["m_payload", "J_a", "N"] + [f"m_{b}" for b in point_masses]:
        if ine[k] <= 0:
            raise fail(path, "inertia", k, f"must be > 0, got {ine[k]}")
    for b in BODIES:
        I = ine[f"I_{b}"]
        # principal moments of a real body: positive and obeying the triangle inequality
        if min(I) <= 0 or I[0] + I[1] < I[2] - 1e-9 or I[1] + I[2] < I[0] - 1e-9 or I[0] + I[2] < I[1] - 1e-9:
            raise fail(
                path,
                "inertia",
                f"I_{b}",
                f"principal inertia {list(I)} is not positive definite / physically realisable",
            )
    for k, v in act.items():
        if (min(v) <= 0 and k != "deadzone") or min(v) < 0:
            raise fail(path, "actuators", k, f"must be positive, got {list(v)}")
    if env["g"] <= 0:
        raise fail(path, "environment", "g", f"must be > 0, got {env['g']}")

    # App. B: the actuator triangles must close over the whole stroke (arccos arguments in [-1, 1])
    b1 = math.hypot(geo["lb1_x"], geo["l0"] - geo["lb1_z"])  # eq. (134)
    b4 = math.hypot(geo["lb4_x"], geo["lb4_y"])  # eq. (135)
    c1 = math.hypot(geo["lc1_x"], geo["lc1_y"])  # eq. (139)
    c3 = math.hypot(geo["lc3_x"], geo["lc3_y"])  # eq. (140), read as c3 (errata)
    for dk, lk, s1, s2 in (("d1", "lb2", b1, b4), ("d2", "lc2", c1, c3)):
        lo, hi = abs(s1 - s2) - geo[lk], s1 + s2 - geo[lk]
        smin, smax = strokes[dk]
        if smin < lo - 1e-12 or smax > hi + 1e-12:
            raise fail(
                path,
                "strokes",
                dk,
                f"stroke [{smin}, {smax}] leaves the range [{lo:.4f}, {hi:.4f}] where the intermediate-angle "
                f"arccos of App. B is within [-1, 1]",
            )
    for dk in ("d1", "d2", "d3"):
        if not strokes[dk][0] <= init[dk] <= strokes[dk][1]:
            raise fail(path, "initial", dk, f"{init[dk]} is outside the stroke {list(strokes[dk])}")
    if not strokes["l8"][0] <= init["l8"] <= strokes["l8"][1] or strokes["l8"][0] <= 0:
        raise fail(path, "initial", "l8", f"{init['l8']} outside the positive range {list(strokes['l8'])}")

    masses = (
        {b: ine[f"m_{b}"] for b in BODIES} | {"payload": ine["m_payload"]} | {b: ine[f"m_{b}"] for b in point_masses}
    )
    inertias = {b: ine[f"I_{b}"] for b in BODIES}
    return CraneParams(
        name=meta["name"],
        source_file=str(path),
        geometry=MappingProxyType(geo),
        masses=MappingProxyType(masses),
        inertias=MappingProxyType(inertias),
        J_a=ine["J_a"],
        N=ine["N"],
        act_b=act["b"],
        act_deadzone=act["deadzone"],
        act_saturation=act["saturation"],
        strokes=MappingProxyType(strokes),
        initial=MappingProxyType(init),
        g=env["g"],
    )


def default_config_path() -> Path:
    """The crane file used when none is given (packaged configs/crane/kbc7.toml, or an override)."""
    return resolve("crane/kbc7.toml")


def inertia_matrix(p: CraneParams, body: str) -> np.ndarray:
    return np.diag(p.inertias[body])


def with_payload_mass(params: CraneParams, payload_mass_kg: float | None) -> CraneParams:
    """``params`` with the payload's mass replaced (None: unchanged): the load a controller is told
    (a load cell, the lift plan). Raises ValueError unless it is > 0."""
    if payload_mass_kg is None:
        return params
    if not payload_mass_kg > 0:
        raise ValueError(f"payload mass: expected > 0 kg, got {payload_mass_kg}")
    return replace(params, masses=MappingProxyType({**params.masses, "payload": float(payload_mass_kg)}))
