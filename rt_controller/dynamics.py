"""Lagrangian equations of motion M(q) q̈ + a(q, q̇) = F of the 7-DOF crane, and ȧ.

7-DOF paper (../shared/seeds/000_b9ee4bbc174662ee.txt), eqs. (50)-(56), with the
winch and sheave spin of eqs. (8)-(12) and the slew motor of eq. (53). The Lagrangian
is built from the dual-quaternion kinematics (App. D) as CasADi expressions and
differentiated exactly by automatic differentiation (never finite differences):

    M  = ∂²K/∂q̇²                      (K is quadratic in q̇)
    a  = Ṁ q̇ − ∂K/∂q + ∂U/∂q          (Lagrange, eq. (55), all but M q̈)
    Ṁ, ȧ = total time derivatives along (q̇, q̈, ship roll/pitch rates), needed by the SMC (eqs. (90)-(93))

Inputs: q = [θ0, d1, d2, d3, θw, θ6, θ7], q̇, q̈ (SI), rp = [roll, pitch] (rad) and
their rates. As in the paper (section 3.3) the deck is the reference frame and the
ship's motion enters through gravity (eq. (42)) and the fall angle θ5 (eq. (49));
roll and pitch are parameters of K and U, not generalized coordinates.

Evaluation is generated C compiled once and cached (keyed by a hash of the
parameters, this file, kinematics.py and the CasADi version); without a C compiler it
falls back to CasADi's virtual machine with a warning.
"""
from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from . import kinematics as kin
from .params import CraneParams

log = logging.getLogger(__name__)

N_DOF = 7
SPIN_RADIUS = {"winch": "r_w", "s0": "r_0", "s1": "r_1", "s2": "r_2"}
"""Bodies that also spin about their own z axis at θ̇w r_w / r_i, eqs. (9)-(12)."""


def lagrangian_terms(p: CraneParams, q, qd, rp):
    """Kinetic and potential energy (J) as CasADi expressions, eqs. (50)-(54)."""
    Q, _ = kin.frames_dq(p, q, rp[0], rp[1], kin.SYM)
    up = kin.gravity_up(rp[0], rp[1], kin.SYM)
    K = 0.5 * p.J_a * (p.N * qd[0]) ** 2                                 # (53)
    U = 0
    for body in kin.BODY_NAMES:
        Qb = Q["cog_" + body]
        m = p.masses[body]
        pos = kin.dq_position(Qb, kin.SYM)                               # (31)
        vel = ca.jtimes(pos, q, qd)                                       # (32)
        K += 0.5 * m * ca.dot(vel, vel)                                   # (51), translation
        U += m * p.g * ca.dot(up, pos)                                    # (54)
        if body == "payload":
            continue                                                      # point mass
        rot = Qb[0:4]
        w = kin.angular_velocity_dq(rot, ca.jtimes(rot, q, qd), kin.SYM)  # (33)-(35), deck frame
        R = kin.dq_rotation(Qb, kin.SYM)                                  # (201)
        w_body = ca.mtimes(R.T, w)
        if body in SPIN_RADIUS:                                           # (9)-(12), (36)
            w_body = w_body + ca.vertcat(0, 0, qd[4] * p.r_w / getattr(p, SPIN_RADIUS[body]))
        I = ca.diag(ca.DM(p.inertias[body]))
        K += 0.5 * ca.dot(w_body, ca.mtimes(I, w_body))                   # (51)-(52), rotation
    return K, U


def projected_terms(p: CraneParams, q, qd, rp):
    """M and a from the bodies' Jacobians (the same equations as Lagrange's eq. (55)).

    For holonomic, time-invariant kinematics, eq. (55) applied to eqs. (50)-(54) equals
    the projection of each body's Newton-Euler equations on the generalized coordinates:
        M = Σ m Jvᵀ Jv + Jωᵀ I_D Jω,    a = Σ m Jvᵀ (J̇v q̇) + Jωᵀ (I_D J̇ω q̇ + ω × I_D ω) + ∂U/∂q,
    with I_D = R I Rᵀ (eq. (52)) and ω including the winch and sheave spin (eqs. (9)-(12);
    exact for spinning bodies because their inertia is axisymmetric, Ixx = Iyy in Table 7).
    This form needs only first derivatives and forward directional derivatives, so
    its expression graph is several times smaller than ∂²L/∂q̇², ∂(Mq̇)/∂q.
    tests/test_model_dynamics.py checks it against the Lagrangian by complex step.
    """
    Q, _ = kin.frames_dq(p, q, rp[0], rp[1], kin.SYM)
    up = kin.gravity_up(rp[0], rp[1], kin.SYM)
    M = ca.SX.zeros(N_DOF, N_DOF)
    a = ca.SX.zeros(N_DOF, 1)
    M[0, 0] += p.J_a * p.N**2                                              # (53)
    U = 0
    for body in kin.BODY_NAMES:
        Qb = Q["cog_" + body]
        m = p.masses[body]
        pos = kin.dq_position(Qb, kin.SYM)                                 # (31)
        Jv = ca.jacobian(pos, q)
        v = ca.mtimes(Jv, qd)                                               # (32)
        M += m * ca.mtimes(Jv.T, Jv)
        a += m * ca.mtimes(Jv.T, ca.jtimes(v, q, qd))
        U += m * p.g * ca.dot(up, pos)                                      # (54)
        if body == "payload":
            continue
        rot = Qb[0:4]
        R = kin.dq_rotation(Qb, kin.SYM)                                    # (201)
        w = kin.angular_velocity_dq(rot, ca.jtimes(rot, q, qd), kin.SYM)    # (33)-(35)
        if body in SPIN_RADIUS:                                             # (9)-(12), (36)
            w = w + R[:, 2] * (qd[4] * p.r_w / getattr(p, SPIN_RADIUS[body]))
        Jw = ca.jacobian(w, qd)
        I_D = ca.mtimes([R, ca.diag(ca.DM(p.inertias[body])), R.T])        # (52)
        M += ca.mtimes([Jw.T, I_D, Jw])
        a += ca.mtimes(Jw.T, ca.mtimes(I_D, ca.jtimes(w, q, qd)) + ca.cross(w, ca.mtimes(I_D, w)))
    a += ca.gradient(U, q)
    return M, a


def build_functions(p: CraneParams) -> dict[str, ca.Function]:
    """CasADi functions: ``dyn`` (q, qd, qdd, rp, rpd) -> (M, a, Mdot, adot), ``Ma`` (q, qd, rp) -> (M, a),
    ``energy`` (q, qd, rp) -> (K, U). All outputs dense."""
    q, qd, qdd = ca.SX.sym("q", N_DOF), ca.SX.sym("qd", N_DOF), ca.SX.sym("qdd", N_DOF)
    rp, rpd = ca.SX.sym("rp", 2), ca.SX.sym("rpd", 2)
    M, a = projected_terms(p, q, qd, rp)
    M = 0.5 * (M + M.T)                                                     # exact symmetry
    x, xd = ca.vertcat(q, qd, rp), ca.vertcat(qd, qdd, rpd)
    a_dot = ca.jtimes(a, x, xd)                                             # for eqs. (90)-(93)
    M_dot = ca.reshape(ca.jtimes(ca.reshape(M, -1, 1), ca.vertcat(q, rp), ca.vertcat(qd, rpd)), N_DOF, N_DOF)
    K, U = lagrangian_terms(p, q, qd, rp)
    # tip of eqs. (81)-(83) over the optimizer's variables x = [θ0, d1, d2, d3] (eq. (79)), its exact
    # Jacobian (eq. (80)) and the cable length l_c (App. C) for the winch setpoint
    x4 = ca.SX.sym("x", 4)
    ang = kin.intermediate_angles(p, x4[1], x4[2], kin.SYM)
    th5 = kin.fall_angle(x4[0], ang["theta1"], ang["theta2"], rp[0], rp[1], kin.SYM)
    tip = kin.tip_closed_form(p, x4[0], ang["theta1"], ang["theta2"], th5, x4[3], kin.SYM)
    l_c = kin.cable_length(p, ang["theta2"], th5, x4[3], kin.SYM)["l_c"]
    th6_p, th7_p = kin.plumb_sway_angles(kin.frame6(p, x4, rp[0], rp[1], kin.SYM)[:3, :3], rp[0], rp[1], kin.SYM)
    # tip, payload (deck frame) and l8 at a full configuration: the stack's feedback
    Qk, der = kin.frames_dq(p, q, rp[0], rp[1], kin.SYM)
    kin7 = [kin.dq_position(Qk["6"], kin.SYM), kin.dq_position(Qk["9"], kin.SYM), der["l8"]]
    opts = {"cse": True}
    dense = ca.densify
    return {
        "dyn": ca.Function("kbc7_dyn", [q, qd, qdd, rp, rpd], [dense(M), dense(a), dense(M_dot), dense(a_dot)],
                           ["q", "qd", "qdd", "rp", "rpd"], ["M", "a", "Mdot", "adot"], opts),
        "Ma": ca.Function("kbc7_Ma", [q, qd, rp], [dense(M), dense(a)], ["q", "qd", "rp"], ["M", "a"], opts),
        "energy": ca.Function("kbc7_energy", [q, qd, rp], [dense(K), dense(U)], ["q", "qd", "rp"], ["K", "U"], opts),
        "tip": ca.Function("kbc7_tip", [x4, rp], [dense(tip), dense(ca.jacobian(tip, x4)), dense(l_c),
                                                   dense(ca.vertcat(th6_p, th7_p))],
                           ["x", "rp"], ["tip", "J", "l_c", "sway_plumb"], opts),
        "kin7": ca.Function("kbc7_kin7", [q, rp], [dense(v) for v in kin7], ["q", "rp"], ["tip", "payload", "l8"],
                            opts),
        # ^D R_6 of the setpoints (for the plumb line of an arbitrary, e.g. apparent, up direction)
        "R6": ca.Function("kbc7_R6", [x4, rp], [dense(kin.frame6(p, x4, rp[0], rp[1], kin.SYM)[:3, :3])],
                          ["x", "rp"], ["R6"], opts),
    }


FUNCTIONS = ("dyn", "Ma", "energy", "tip", "kin7", "R6")     # build_functions' keys, in Dynamics' field order


# --------------------------------------------------------------------------- compiled cache
def cache_key(p: CraneParams) -> str:
    h = hashlib.sha256()
    h.update(repr(p.digest_items()).encode())
    for mod in (__file__, kin.__file__):
        h.update(Path(mod).read_bytes())
    h.update(ca.__version__.encode())
    return h.hexdigest()[:20]


def default_cache_dir() -> Path:
    env = os.environ.get("KBC_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "kbc-antisway"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def compile_functions(funcs: dict[str, ca.Function], key: str, cache_dir: Path,
                      opt: str = "-O1") -> Path | None:
    """Shared library with all ``funcs``, from the cache or freshly built; None without a compiler.

    -O1 by default: measured here, -O2 compiles in 32 s instead of 23 s for about 7%
    faster evaluation (p50 15.8 vs 16.9 us for M, a, Mdot, adot), irrelevant next to a
    1 ms control period; pass opt="-O2" if the extra first-start time is acceptable.
    """
    so = cache_dir / f"kbc7_model_{key}.so"
    if so.exists():
        return so
    cc = _compiler()
    if cc is None:
        return None
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_dir) as tmp:
        gen = ca.CodeGenerator(f"kbc7_model_{key}.c", {"with_header": False})
        for f in funcs.values():
            gen.add(f)
        cfile = gen.generate(tmp + os.sep)
        tmp_so = Path(tmp) / so.name
        log.info("compiling the crane model (%s, %s); cached in %s", cc, opt, so)
        subprocess.run([cc, opt, "-shared", "-fPIC", "-o", str(tmp_so), cfile], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.replace(tmp_so, so)   # atomic: concurrent builders never see a half-written library
    return so


class CFunction:
    """Direct ctypes call of one CasADi-generated C function with preallocated buffers.

    CasADi's own Python call costs 60-80 us per evaluation here (argument conversion,
    DM outputs); calling the generated entry point ``name(arg, res, iw, w, mem)``
    with fixed numpy buffers costs a few us. Outputs are dense, column-major.
    """

    def __init__(self, lib: ctypes.CDLL, f: ca.Function) -> None:
        name = f.name()
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        work = getattr(lib, name + "_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        if work(*[ctypes.byref(x) for x in sz]) != 0:
            raise RuntimeError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (x.value for x in sz)
        self.inputs = [np.zeros(f.size_in(i), order="F") for i in range(f.n_in())]
        self.outputs = [np.zeros(f.size_out(i), order="F") for i in range(f.n_out())]
        self._arg = (ctypes.c_void_p * max(n_arg, 1))(*[a.ctypes.data for a in self.inputs])
        self._res = (ctypes.c_void_p * max(n_res, 1))(*[r.ctypes.data for r in self.outputs])
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        self._call = lambda: self._fn(self._arg, self._res, self._iw, self._w, 0)

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, x in zip(self.inputs, args):
            buf[:, 0] = x
        if self._call() != 0:
            raise RuntimeError("generated model function failed")
        return [o.copy() for o in self.outputs]


class _VMFunction:
    """Same interface over CasADi's interpreter (fallback without a C compiler)."""

    def __init__(self, f: ca.Function) -> None:
        self._f = f

    def __call__(self, *args) -> list[np.ndarray]:
        return [np.asarray(o) for o in self._f(*args)]


@dataclass
class Dynamics:
    """Numerical evaluation of the equations of motion (compiled if possible)."""

    p: CraneParams
    compiled: bool
    _dyn: CFunction | _VMFunction
    _ma: CFunction | _VMFunction
    _energy: CFunction | _VMFunction
    _tip: CFunction | _VMFunction
    _kin7: CFunction | _VMFunction
    _R6: CFunction | _VMFunction
    library: Path | None = None

    @classmethod
    def create(cls, p: CraneParams, compiled: bool = True, cache_dir: Path | None = None) -> "Dynamics":
        funcs = build_functions(p)
        so = None
        if compiled:
            so = compile_functions(funcs, cache_key(p), cache_dir or default_cache_dir())
            if so is None:
                warnings.warn("no C compiler found (gcc/cc/clang): the crane model runs interpreted in "
                              "CasADi's virtual machine, several times slower", RuntimeWarning, stacklevel=2)
        if so is not None:
            lib = ctypes.CDLL(str(so))
            return cls(p, True, *(CFunction(lib, funcs[k]) for k in FUNCTIONS), so)
        return cls(p, False, *(_VMFunction(funcs[k]) for k in FUNCTIONS))

    def M_a(self, q, qd, roll=0.0, pitch=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Mass matrix M (7×7) and nonlinear vector a (7) of eq. (56)."""
        M, a = self._ma(q, qd, (roll, pitch))
        return M, a.ravel()

    def full(self, q, qd, qdd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        """(M, a, Ṁ, ȧ) at one state; q̈ enters ȧ only."""
        M, a, Md, ad = self._dyn(q, qd, qdd, (roll, pitch), (roll_rate, pitch_rate))
        return M, a.ravel(), Md, ad.ravel()

    def energy(self, q, qd, roll=0.0, pitch=0.0) -> tuple[float, float]:
        K, U = self._energy(q, qd, (roll, pitch))
        return float(K.ravel()[0]), float(U.ravel()[0])

    def tip(self, x4, roll=0.0, pitch=0.0) -> tuple[np.ndarray, np.ndarray, float]:
        """Tip position (3, eqs. (81)-(83)), its Jacobian over [θ0, d1, d2, d3] (3×4) and l_c (m)."""
        tip, J, lc, _ = self._tip(x4, (roll, pitch))
        return tip.ravel(), J, float(lc.ravel()[0])

    def kin7(self, q, roll=0.0, pitch=0.0) -> tuple[np.ndarray, np.ndarray, float]:
        """(tip, payload) in the deck frame (m) and l8 (m) at configuration q, in one compiled call."""
        tip, pay, l8 = self._kin7(q, (roll, pitch))
        return tip.ravel(), pay.ravel(), float(l8.ravel()[0])

    def frame6_rotation(self, x4, roll=0.0, pitch=0.0) -> np.ndarray:
        """^D R_6 (3×3) of the tip frame at setpoints [θ0, d1, d2, d3] (kinematics.frame6, compiled)."""
        return self._R6(x4, (roll, pitch))[0]

    def plumb_sway(self, x4, roll=0.0, pitch=0.0) -> np.ndarray:
        """θ6, θ7 (rad) of a rope hanging along the world vertical from the tip of [θ0, d1, d2, d3]."""
        return self._tip(x4, (roll, pitch))[3].ravel()

    def qdd(self, q, qd, F, roll=0.0, pitch=0.0) -> np.ndarray:
        """Joint accelerations M⁻¹(F − a) for generalized forces F (eq. (55): F = [-N τa, Fb, Fc, Fd, τw, 0, 0])."""
        M, a = self.M_a(q, qd, roll, pitch)
        return np.linalg.solve(M, np.asarray(F, dtype=float) - a)


def generalized_forces(p: CraneParams, u) -> np.ndarray:
    """F of eq. (55) from actuator efforts u = [τa, Fb, Fc, Fd, τw] (eq. (61))."""
    return np.array([-p.N * u[0], u[1], u[2], u[3], u[4], 0.0, 0.0])
