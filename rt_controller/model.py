"""The controller's model of the 7-DOF crane: kinematics and equations of motion in one object.

    python -m rt_controller.model --config configs/crane/kbc7.toml --q=θ0,d1,d2,d3,θw,θ6,θ7 \\
        [--qd=...] [--roll R] [--pitch P] [--l8 L] --json

prints one JSON object: ``tip`` and ``payload`` (deck frame, m), ``theta1``, ``theta2``,
``theta5`` (rad), ``l_c``, ``l8`` (m), ``M`` (7×7), ``a`` (7), SI units. Use the
``--q=...`` form when the first value is negative. ``--l8`` replaces θw by the winch
angle that gives that cable length (eq. (8)).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import kinematics as kin
from .dynamics import Dynamics, cache_key, default_cache_dir, generalized_forces
from .params import ConfigError, CraneParams, default_config_path, load_crane


class CraneModel:
    """Kinematics (numeric, DH form) and dynamics (compiled CasADi) of one crane."""

    def __init__(self, params: CraneParams, dynamics: str = "compiled", cache_dir: Path | None = None) -> None:
        """``dynamics``: "compiled" (build and cache C if needed), "interpreted", or "auto"
        (compiled if already cached, else interpreted: for one-off tools)."""
        self.p = params
        if dynamics == "auto":
            so = (cache_dir or default_cache_dir()) / f"kbc7_model_{cache_key(params)}.so"
            dynamics = "compiled" if so.exists() else "interpreted"
        self.dyn = Dynamics.create(params, compiled=(dynamics == "compiled"), cache_dir=cache_dir)

    @classmethod
    def from_config(cls, path: str | Path | None = None, **kw) -> "CraneModel":
        return cls(load_crane(path or default_config_path()), **kw)

    # ------------------------------------------------------------- kinematics
    def derived(self, q, roll=0.0, pitch=0.0) -> dict:
        """θ1, θ2, θb*, θc*, θ5 (rad), l_c and its parts, l8 (m) at configuration q."""
        _, d = kin.joint_parameters(self.p, np.asarray(q, dtype=float), roll, pitch, kin.NUM)
        return d

    def frames(self, q, roll=0.0, pitch=0.0) -> dict:
        T, _ = kin.frames_dh(self.p, np.asarray(q, dtype=float), roll, pitch)
        return T

    def tip(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Crane tip (frame 6) in the deck frame, closed form eqs. (81)-(83)."""
        d = self.derived(q, roll, pitch)
        return kin.tip_closed_form(self.p, q[0], d["theta1"], d["theta2"], d["theta5"], q[3])

    def payload(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        return self.frames(q, roll, pitch)["9"][:3, 3]

    def initial_q(self) -> np.ndarray:
        """Section 4.5 initial configuration with θw from l8 (eq. (8), App. C)."""
        i = self.p.initial
        q = np.array([i["theta0"], i["d1"], i["d2"], i["d3"], 0.0, i["theta6"], i["theta7"]])
        q[4] = self.winch_angle(q, i["l8"])
        return q

    def winch_angle(self, q, l8, roll=0.0, pitch=0.0) -> float:
        d = self.derived(q, roll, pitch)
        return kin.winch_angle_for(self.p, l8, d["l_c"])

    # ------------------------------------------------------------- dynamics
    def M_a(self, q, qd, roll=0.0, pitch=0.0):
        return self.dyn.M_a(q, qd, roll, pitch)

    def full(self, q, qd, qdd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        return self.dyn.full(q, qd, qdd, roll, pitch, roll_rate, pitch_rate)

    def qdd(self, q, qd, u, roll=0.0, pitch=0.0) -> np.ndarray:
        """Joint accelerations for actuator efforts u = [τa, Fb, Fc, Fd, τw] (eqs. (55)-(56))."""
        return self.dyn.qdd(q, qd, generalized_forces(self.p, u), roll, pitch)

    def holding_efforts(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Actuator efforts [τa, Fb, Fc, Fd, τw] that hold q still (a at q̇ = 0); sway rows ignored."""
        _, a = self.M_a(q, np.zeros(7), roll, pitch)
        return np.array([-a[0] / self.p.N, a[1], a[2], a[3], a[4]])


def _vec(text: str, n: int, what: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if v.size != n or not np.all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{what}: expected {n} finite comma-separated numbers, got {text!r}")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rt_controller.model", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(default_config_path()), help="crane TOML (default: configs/crane/kbc7.toml)")
    ap.add_argument("--q", help="θ0,d1,d2,d3,θw,θ6,θ7 in rad/m (default: the initial configuration)")
    ap.add_argument("--qd", help="joint rates (default: zero)")
    ap.add_argument("--roll", type=float, default=0.0, help="ship roll, rad (positive port side up)")
    ap.add_argument("--pitch", type=float, default=0.0, help="ship pitch, rad (positive bow down)")
    ap.add_argument("--l8", type=float, help="set θw so that the cable below the sheave is L m")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--dynamics", choices=["auto", "compiled", "interpreted"], default="auto")
    args = ap.parse_args(argv)
    try:
        model = CraneModel.from_config(args.config, dynamics=args.dynamics)
        q = _vec(args.q, 7, "--q") if args.q else model.initial_q()
        qd = _vec(args.qd, 7, "--qd") if args.qd else np.zeros(7)
    except (ConfigError, argparse.ArgumentTypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.l8 is not None:
        q[4] = model.winch_angle(q, args.l8, args.roll, args.pitch)
    p = model.p
    for i, k in ((1, "d1"), (2, "d2"), (3, "d3")):
        lo, hi = p.strokes[k]
        if not lo <= q[i] <= hi:
            print(f"error: --q {k} = {q[i]} is outside its stroke [{lo}, {hi}] ({args.config})", file=sys.stderr)
            return 2
    d = model.derived(q, args.roll, args.pitch)
    M, a = model.M_a(q, qd, args.roll, args.pitch)
    out = {
        "q": q.tolist(), "qd": qd.tolist(), "roll": args.roll, "pitch": args.pitch,
        "tip": model.tip(q, args.roll, args.pitch).tolist(),
        "payload": model.payload(q, args.roll, args.pitch).tolist(),
        "theta1": d["theta1"], "theta2": d["theta2"], "theta5": d["theta5"],
        "l_c": d["l_c"], "l8": d["l8"], "M": M.tolist(), "a": a.tolist(),
        "holding_efforts": model.holding_efforts(q, args.roll, args.pitch).tolist(),
        "compiled": model.dyn.compiled,
    }
    if args.json:
        print(json.dumps(out))
    else:
        deg = math.degrees
        print(f"tip      {np.round(out['tip'], 4)} m (deck frame)\npayload  {np.round(out['payload'], 4)} m")
        print(f"theta1 {deg(d['theta1']):.3f} deg  theta2 {deg(d['theta2']):.3f} deg  theta5 {deg(d['theta5']):.3f} deg")
        print(f"l_c {d['l_c']:.4f} m  l8 {d['l8']:.4f} m")
        print(f"a {np.array2string(a, precision=1)}")
        print(f"holding efforts [tau_a, F_b, F_c, F_d, tau_w] {np.round(out['holding_efforts'], 1)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
