"""Sliding mode controller through first-order actuators: 7-DOF paper eqs. (87)-(96), Table 8.

Plant model: M q̈ + a = F (eq. (56)), actuators γ̇ = −bγ + u, F = bγ (eqs. (88)-(89)).

    e   = q − q_dm                                   (96)
    s1  = ė + λ e                                    (94)
    u1  = −kα sat(Φα s1)                             (91)
    γ   = b⁻¹ (M q̈_d − M λ ė + a)                    (93)
    s2  = γ_a − (γ + b⁻¹ u1),  γ_a = F_applied / b   (95), our reading
    u2  = −kβ sat(Φβ s2)                             (92)
    u   = γ̇ + b γ + b⁻¹ u̇1 + u2                      (90)

Reading of eq. (95), printed "s2 = −u1": eqs. (90), (91), (93), (94) are the standard
backstepping design through the actuator lag (F* = M q̈_d − Mλė + a + u1 is the virtual
control of s1, γ* = F*/b), whose second surface is the actuator-state error
s2 = γ_a − γ*; with eq. (90) as printed this gives ṡ2 = −b s2 − u1 + u2, which is stable.
The plant reports the applied efforts, so γ_a is measured.

The robust correction is bounded by kβ (a property of (90) as printed, with either reading of
(95)): outside s1's boundary layer (|Φα s1| ≥ 1) u1 is constant, u̇1 = 0, and (90) leaves
u = γ̇ + bγ + u2, so the commanded effort departs from the model's M q̈_d − Mλė + a by |u2| ≤ kβ
per row; kα sets only the damping term b⁻¹u̇1 inside the layer. A disturbance larger than kβ on a
row (a load swinging on a crane, a model error) is not rejected: the error grows until it stops.
Table 8's kβ are the 7-DOF crane's; the kbc9 crane's are ours (configs/controller-kbc9.toml [smc],
docs/design-notes.md §14).

γ̇ = b⁻¹(Ṁ q̈_d + M q⃛_d − Ṁλė − Mλë + ȧ) and u̇1 = −kα Φα ṡ1 inside the boundary layer (0
outside), with ṡ1 = ë + λė and ë = q̈ − q̈_d. q̈ is the model's estimate M⁻¹(F_applied − a) as the
stack's acceleration observer corrects it (``qdd_of``; rt_controller/acceleration.py gives the
three readings, model, measured and observer, and why the default is the observer); the paper does
not say where its q̈ came from (its twin's feedback over TCP). The model's estimate alone is wrong
by M⁻¹ ΔF whenever the crane's masses differ from the model's (Table 5's ±20%), and through −Mλë
and u̇1 it becomes a force feedback −(λ/b + kαΦα M⁻¹/b) ΔF that cancels the very correction the
robust terms make: with Table 8's gains the effort could then depart from the model's by at most
about kβ/(1 + λ/b), a third of kβ, less than 20% of the boom cylinder's gravity load, and a crane
20% heavier (or lighter) than the model sank into (rose to) its d1 end stop even when holding
still.
All vectors are generalized (one row per joint of the model; kbc7: 7):
the model maps efforts to generalized forces and back (kbc7: the slew joint sees −N τa,
eq. (55)); the pendulum rows are unactuated and dropped. Pure: inputs in, efforts out;
the model supplies M, a, Ṁ and ȧ = ȧ0 + (∂a/∂q̇) q̈ in one call (``smc_terms``). Real-time safe.

At a 100 Hz loop, Table 8's boundary layers make the commands a relay (docs/design-notes.md §15):
inside its layer the s2 loop runs at b + kβΦβ ≈ 1e9 /s with Φβ = 1e4 (u2 = ±kβ), and the s1 loop
at kαΦα/M_ii, 25-30 /s on the slew and boom rows but 365-480 /s on the jib and extension rows, far
beyond the ~2/T a sampled loop can hold. Layers sized to rates the loop holds, Φα_i = K1 M_ii/kα_i
and Φβ_i = K2/kβ_i (K1 = 10 /s, K2 = 50 /s, M at the initial pose: configs/controller.toml; Table 8's
are the seas family's variant ``table8``), keep the law and kα, kβ as printed. These layers are a
continuous-time design (loops at K1, K2 whatever the sampling), and a 1 kHz loop with them gives
the 100 Hz loop's payload RMSE. [smc] layer_period_s = T0 > 0 reads them as sized for period T0
instead and scales Φα, Φβ by T0/T (``SmcGains.at_period``): at 1 kHz the joints then track 10×
tighter but the payload RMSE is 3-8 % worse (design-notes §15); not the default. The kbc9 crane's
layers are sized the same way on its M and kβ, with a stroke reserve for the softer jib
(design-notes §16; its family variant ``relay`` keeps Table 8's).

The law after the model's terms (``law``) is written once over a math namespace: numpy evaluates
it (the reference, and the path without a C compiler) and CasADi generates it to C, called through
rt_controller/models/compiled.py (``smc_law<n>_<key>.so``, the key hashing this file): the tick's
forty-odd small numpy operations cost more than the model's terms (bench/README.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np

from .linalg import solve
from .models.compiled import load_functions, pin_sources, source_hash

pin_sources(__file__)  # the law's library key hashes the code imported (compiled.source_bytes)


def sat(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -1.0, 1.0)


# the law's two nonlinear operations, numerically and symbolically (for code generation)
_NUM = SimpleNamespace(sat=sat, inside=lambda z, x: np.where(np.abs(z) < 1.0, x, 0.0))
_SYM = SimpleNamespace(
    sat=lambda x: ca.fmin(ca.fmax(x, -1.0), 1.0), inside=lambda z, x: ca.if_else(ca.fabs(z) < 1.0, x, 0.0)
)


@dataclass(frozen=True)
class SmcGains:
    lam: np.ndarray  # λ (n_dof)
    k_alpha: np.ndarray  # kα (n_dof)
    phi_alpha: np.ndarray  # Φα (n_dof)
    k_beta: np.ndarray  # kβ (n_dof)
    phi_beta: np.ndarray  # Φβ (n_dof)
    b: np.ndarray  # actuator constants b_i per row (1/s); pendulum rows unused
    layer_period_s: float = 0.0  # the control period Φα, Φβ are sized for (s); 0: fixed at every period

    @classmethod
    def from_config(cls, cfg: dict, model) -> SmcGains:
        """Gains of configs/controller.toml [smc] (one per joint of ``model``); b from the model's
        actuators, padded with 1 for the unactuated rows (unused there)."""
        b = np.concatenate([np.asarray(model.actuator_b, float), np.ones(model.n_dof - model.n_act)])
        gains = [np.asarray(cfg[k], float) for k in ("lambda", "k_alpha", "phi_alpha", "k_beta", "phi_beta")]
        if any(g.shape != (model.n_dof,) for g in gains):
            raise ValueError(f"[smc] gains have {gains[0].size} rows, the {model.name} model has {model.n_dof} joints")
        lam, k_alpha, phi_alpha, k_beta, phi_beta = gains
        layer_period = float(cfg.get("layer_period_s", 0.0))
        if not layer_period >= 0.0:
            raise ValueError(f"[smc] layer_period_s must be a period >= 0 s (0: fixed layers), got {layer_period}")
        return cls(lam, k_alpha, phi_alpha, k_beta, phi_beta, b, layer_period)

    def at_period(self, period_s: float) -> SmcGains:
        """The gains for a loop of period ``period_s`` (s): Φα, Φβ scaled by layer_period_s / period_s,
        so that the linear loops inside the boundary layers run at the same multiple of the loop rate
        (rates kαΦα/M_ii and kβΦβ ∝ 1/T; module docstring); unchanged when layer_period_s is 0."""
        if self.layer_period_s <= 0.0:
            return self
        k = self.layer_period_s / period_s
        return SmcGains(self.lam, self.k_alpha, self.phi_alpha * k, self.k_beta, self.phi_beta * k, self.b, 0.0)

    def columns(self) -> np.ndarray:
        """The gains as an n × 6 matrix, columns λ, kα, Φα, kβ, Φβ, b (the compiled law's input)."""
        return np.column_stack([self.lam, self.k_alpha, self.phi_alpha, self.k_beta, self.phi_beta, self.b])


def law(terms, qdd, q, qd, F_a, q_ref, gains, actuated, o=_NUM):
    """Eqs. (90)-(96) of the 7-DOF paper (000_b9ee4bbc174662ee.txt) after the model's terms, readings
    in the module docstring: (u, s1, s2) of ``terms`` = (M, a, Ṁ, ȧ0, ∂a/∂q̇), the q̈ to use, the
    state q, q̇ and the applied generalized forces F_a, q_ref = (q_d, q̇_d, q̈_d, q⃛_d) and ``gains``
    = (λ, kα, Φα, kβ, Φβ, b); ``actuated`` is 1 on the actuated rows, 0 on the pendulum's.
    ``o``: numpy (``_NUM``) or CasADi (``_SYM``) operations."""
    M, a, Md, ad0, da_dqd = terms
    qdm, qdm_d, qdm_dd, qdm_ddd = q_ref
    lam, k_alpha, phi_alpha, k_beta, phi_beta, b = gains
    ad = ad0 + da_dqd @ qdd  # ȧ, linear in q̈
    e, ed, edd = q - qdm, qd - qdm_d, qdd - qdm_dd  # (96)
    s1 = ed + lam * e  # (94)
    z = phi_alpha * s1
    u1 = -k_alpha * o.sat(z)  # (91)
    s1d = edd + lam * ed
    u1d = o.inside(z, -k_alpha * phi_alpha * s1d)
    gamma = (M @ qdm_dd - M @ (lam * ed) + a) / b  # (93)
    gamma_d = (Md @ qdm_dd + M @ qdm_ddd - Md @ (lam * ed) - M @ (lam * edd) + ad) / b
    s2 = F_a / b - (gamma + u1 / b)  # (95), reading above
    u2 = -k_beta * o.sat(phi_beta * s2)  # (92)
    u = (gamma_d + b * gamma + u1d / b + u2) * actuated  # (90)
    return u, s1, s2


def law_function(n: int) -> ca.Function:
    """``law`` for n joints as a CasADi function: (terms, q̈, q, q̇, F_a, q_ref, gains (n × 6),
    actuated) -> (u, s1, s2)."""
    sym = ca.SX.sym
    M, Md, A1 = sym("M", n, n), sym("Mdot", n, n), sym("da_dqd", n, n)
    a, ad0, qdd, q, qd, F_a = (sym(k, n) for k in ("a", "adot0", "qdd", "q", "qd", "F_a"))
    ref = [sym(k, n) for k in ("q_d", "qd_d", "qdd_d", "qddd_d")]
    G, act = sym("gains", n, 6), sym("actuated", n)
    u, s1, s2 = law((M, a, Md, ad0, A1), qdd, q, qd, F_a, ref, [G[:, j] for j in range(6)], act, _SYM)
    ins = [M, a, Md, ad0, A1, qdd, q, qd, F_a, *ref, G, act]
    return ca.Function(f"smc_law{n}", ins, [u, s1, s2], {"cse": True})


@dataclass
class SmcOutput:
    u_gen: np.ndarray  # generalized actuator inputs (7), eq. (90)
    efforts: np.ndarray  # actuator commands [τa, Fb, Fc, Fd, τw]
    s1: np.ndarray
    s2: np.ndarray
    qdd_est: np.ndarray  # the q̈ used (measured, or the model's estimate)


class SlidingModeController:
    """``compiled``: the law generated to C (cached; built on first use, not real-time safe), else
    numpy; None follows the model (a model built interpreted keeps the SMC interpreted)."""

    def __init__(self, model, gains: SmcGains, compiled: bool | None = None) -> None:
        self.model = model
        self.g = gains
        n = model.n_dof
        self._actuated = np.ones(n)
        self._actuated[model.sway] = 0.0
        self._law = None
        self.period_s: float | None = None  # the period the layers are scaled to (set_period)
        if compiled if compiled is not None else getattr(model, "compiled", True):
            fns, so = load_functions({"law": law_function(n)}, f"smc_law{n}", source_hash([n], [__file__]), True)
            if so is not None:
                self._law = fns["law"]
                self._law.preset(14, self._actuated)
        self._use(gains)

    def _use(self, g: SmcGains) -> None:
        self._gains = (g.lam, g.k_alpha, g.phi_alpha, g.k_beta, g.phi_beta, g.b)
        if self._law is not None:
            self._law.preset(13, g.columns())

    def set_period(self, period_s: float) -> None:
        """Size the boundary layers for a control loop of ``period_s`` (s) (``SmcGains.at_period``).
        Not real-time safe on a change of period; a no-op for the period already set."""
        if period_s != self.period_s:
            self.period_s = period_s
            self._use(self.g.at_period(period_s))

    @property
    def compiled(self) -> bool:
        return self._law is not None

    def gen_from_efforts(self, f) -> np.ndarray:
        """Generalized forces of actuator efforts (eq. (55))."""
        return self.model.generalized_forces(f)

    def step(self, q, qd, f_applied, qd_ref, roll, pitch, roll_rate, pitch_rate, qdd_of=None) -> SmcOutput:
        """Eqs. (90)-(96) of the 7-DOF paper (000_b9ee4bbc174662ee.txt), ``law`` above.
        q_ref = (q_d, q̇_d, q̈_d, q⃛_d), each 7 long (sway rows: π/2, 0 and zeros);
        ``qdd_of``: maps the model's estimate M⁻¹(F_applied − a) to the q̈ to use
        (rt_controller/acceleration.py; None: the estimate itself)."""
        F_a = self.gen_from_efforts(f_applied)
        terms = self.model.smc_terms(q, qd, roll, pitch, roll_rate, pitch_rate)
        qdd = solve(terms[0], F_a - terms[1])  # the model's estimate of q̈ (biased by a model error)
        if qdd_of is not None:
            qdd = np.asarray(qdd_of(qdd), dtype=float)
        if self._law is not None:
            u, s1, s2 = (x.ravel() for x in self._law(*terms, qdd, q, qd, F_a, *qd_ref))
        else:
            u, s1, s2 = law(terms, qdd, q, qd, F_a, qd_ref, self._gains, self._actuated)
        efforts = self.model.efforts_from_generalized(u)
        return SmcOutput(u, efforts, s1, s2, qdd)
