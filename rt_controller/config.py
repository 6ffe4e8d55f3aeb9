"""The controller's configuration: ``configs/controller.toml`` and a scenario's ``[controller]`` table.

Read through kbc_config (one loader, one ConfigError for both sides); the numbers mean
what rt_controller's stages say they mean. Errors name the file, the key and what was
expected. Not real-time safe (file I/O): called before a run starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kbc_config import SCENARIO, ConfigError, Optional, fail, load, resolve, scenario_path
from protocol.limits import copies_problem
from protocol.models import MODELS

from .acceleration import SOURCES as ACCELERATION_SOURCES
from .stack import MAX_IN_FLIGHT

__all__ = [
    "CONTROLLER_SCHEMA",
    "ConfigError",
    "ScenarioControl",
    "controller_config_path",
    "load_controller_config",
    "load_scenario_control",
    "stack_kind",
    "with_stack",
]

NINEDOF_SCHEMA = {  # the 9-DOF paper's stack (rt_controller/ninedof_stack.py); its section 4.1 values
    "source": ("enum", ("automated", "recorded", "live")),
    "recorded_csv": Optional("str", ""),
    "mode": ("enum", ("off", "static", "selftune")),
    "max_rate_m_s": ("vec", 3),
    "max_accel_m_s2": ("vec", 3),
    "deadman_s": "float",
    "epsilon_1": "float",
    "epsilon_2": "float",
    "epsilon_3": "float",
    "n_i": "int",
    "min_iterations": Optional("int", 0),  # ours: steps before the epsilon_3 stop (jib_extension_optimizer.py)
    "k1": "float",
    "k2": "float",
    "z_r_nominal": "float",
    "l8_min_m": "float",
    "pass1_margin_m": "float",
    "pass2_margin_m": "float",
    "rho_per_s": "float",
    "gamma_per_s": "float",
    "xi_bounds": "range",
    "xi_initial": ("vec", 2),
    "upsilon_limit_m": "float",
    # ours: Υ (15)-(16) integrates the error through a low-pass of this time constant (s; 0: the paper's raw error)
    "upsilon_error_lowpass_s": Optional("float", 0.0),
    "ramp_s": "float",
    "z_thresh_m": "float",
    "automatic_switch": "bool",
    "base_offset_m": ("vec", 3),
    # the world-frame form (rt_controller/world_frame.py WORLD_TERMS): "paper" (18)-(29), "exact" ours
    "world_terms": Optional(("enum", ("paper", "exact")), "paper"),
    # where ξ and Υ adapt (13)-(16): "all" the paper as we read it, "deck" ours (only while S_WF = 0)
    "adapt_frames": Optional(("enum", ("all", "deck")), "all"),
    # ours: the sway damper's gain c (1/s), leak (s) and largest tip offset (m) (trajectory_modifier.SwayDamper)
    "damping_per_s": Optional("float", 0.0),
    "damping_leak_s": Optional("float", 1.0),
    "damping_limit_m": Optional("float", 0.5),
    # ours: the supervisor may step back up while S_WF > 0 (true, as the 7-DOF stack's), or only in deck frame (false)
    "recover_in_world": Optional("bool", False),
    # ours: pass 2's setpoints move at most this fast ([θ0 rad/s, d1, d2, d3 m/s]; 0: no limit, the paper)
    "pass2_max_rate": Optional(("vec", 4), (0.0, 0.0, 0.0, 0.0)),
    # ours: the world-frame part's horizontal and vertical magnitudes at most this (m; 0: no limit, the paper)
    "world_limit_m": Optional("float", 0.0),
}
_GAINS = ("list", "float")  # one per joint of the model (kbc7: 7, kbc9: 9), checked by SmcGains
CONTROLLER_SCHEMA = {
    "trajectory": {
        k: "float"
        for k in ("x_rate", "x_until", "y_rate", "y_until", "z_rate", "z_until", "l_rate", "l_from", "l_until", "scale")
    },
    "modifier": {
        "mode": ("enum", ("off", "static", "selftune")),
        "rho_x_per_s": "float",
        "rho_y_per_s": "float",
        "rho_z_per_s": "float",
        "rho_l_per_s": "float",
        "xi_x_bounds": "range",
        "xi_y_bounds": "range",
        "xi_z_bounds": "range",
        "xi_l_bounds": "range",
        "xi_initial": ("vec", 4),
        "plumb": ("enum", ("tilt", "apparent")),
        "damping_per_s": "float",
        "damping_leak_s": "float",
        "damping_limit_m": "float",
        "xy_law": ("enum", ("sign", "gradient")),
        "gain_xy_per_m_s": "float",
        "gradient_error_limit_m": "float",
        "modification_limit_m": "float",
    },
    "optimizer": {
        "kappa": "float",
        "i_max": "int",
        "delta_max_per_s": ("vec", 4),
        "tolerance_m_per_s": "float",
        "min_iterations": Optional("int", 1),  # ours: steps before the tolerance stop applies (optimizer.py)
        "stroke_margin_m": "float",
    },
    "smc": {
        **{k: _GAINS for k in ("lambda", "k_alpha", "phi_alpha", "k_beta", "phi_beta")},
        "layer_period_s": Optional("float", 0.0),  # ours: the period the layers are sized for (smc.py); 0 = fixed
    },
    "acceleration": {"source": ("enum", ACCELERATION_SOURCES), "bias_time_constant_s": "float"},
    "prediction": {"enabled": "bool", "window": "int", "max_periods": "int"},
    "reference": {"omega": "float", "zeta": "float", "resume_blend_s": "float"},
    "loop": {
        "spin_margin_s": "float",
        "fine_spin_s": "float",
        "trigger": ("enum", ("phase", "state")),
        "state_lead_frac": "float",
        "prime": "bool",
        "prime_lead_frac": "float",
        "prime_min_period_s": "float",
        "phase_offset_frac": "float",
        "phase_offset_max_frac": "float",
        "phase_offset_adaptive": "bool",
        "phase_margin_s": "float",
        "rt_priority": "int",
        "state_timeout_periods": "int",
        "recover_wait_s": "float",
        "start_timeout_s": "float",
        "nonfinite_stop_ticks": "int",
        "swing_fault_rad": Optional("float", 0.8),
        "late_state_grace_frac": "float",
        "align_states": "int",
        "command_copies": "int",
    },
    "supervisor": {
        "enabled": "bool",
        "saturation_s": "float",
        "stroke_margin_m": "float",
        "sway_window_s": "float",
        "sway_growth": "float",
        "sway_growth_windows": "int",
        "sway_floor_m": "float",
        "sway_limit_m": "float",
        "optimizer_error_m": "float",
        "optimizer_error_s": "float",
        "modification_limit_m": "float",
        "blend_s": "float",
        "engage_s": "float",
        "escalate_s": "float",
        "recover_s": "float",
        "tracking_error_m": Optional("float", 0.0),
        "tracking_error_s": Optional("float", 1.0),
    },
    "diagnostics": {
        k: "float" for k in ("warn_lateness_us", "error_lateness_us", "warn_compute_us", "error_compute_us")
    },
    "stack": Optional({"kind": ("enum", ("7dof", "9dof"))}, None),  # None: "7dof" (rt_controller/stacks.py)
    "ninedof": Optional(NINEDOF_SCHEMA, None),
}


def controller_config_path(model: str | None = None, path: str | Path | None = None) -> Path:
    """The controller file of a run: ``path`` if given, else configs/controller-MODEL.toml if there is
    one (kbc9: its 9-row [smc] gains), else configs/controller.toml."""
    if path:
        return resolve(path)
    if model:
        try:
            return resolve(f"controller-{model}.toml")
        except ConfigError:
            pass
    return resolve("controller.toml")


def load_controller_config(
    path: str | Path | None = None, overrides: dict | None = None, model: str | None = None
) -> dict:
    """configs/controller.toml (or ``path``; or, for ``model``, controller_config_path's choice), with
    ``overrides`` (nested tables, kbc_config.load), checked: types, then the ranges the stages need,
    and (``model`` given) one [smc] gain per joint of that model."""
    path = controller_config_path(model, path)
    out = load(path, CONTROLLER_SCHEMA, overrides)
    rows = {k: len(v) for k, v in out["smc"].items() if isinstance(v, list)}
    layer_period = out["smc"]["layer_period_s"]
    if not layer_period >= 0.0:
        raise fail(path, "smc", "layer_period_s", f"must be a period >= 0 s (0: fixed layers), got {layer_period}")
    if len(set(rows.values())) != 1:
        raise fail(path, "smc", None, f"every gain needs the same number of rows (one per joint), got {rows}")
    if model is not None and model in MODELS and rows["lambda"] != MODELS[model].n_dof:
        raise fail(
            path,
            "smc",
            None,
            f"{rows['lambda']} rows of gains, the {model} model has {MODELS[model].n_dof} joints "
            f"({', '.join(MODELS[model].dof_names)})",
        )
    m = out["modifier"]
    for key in ("damping_per_s", "damping_limit_m", "gain_xy_per_m_s"):
        if m[key] < 0:
            raise fail(path, "modifier", key, f"must be >= 0, got {m[key]}")
    for key in ("gradient_error_limit_m", "damping_leak_s", "modification_limit_m"):
        if m[key] <= 0:
            raise fail(path, "modifier", key, f"must be > 0, got {m[key]}")
    if out["optimizer"]["i_max"] < 1:
        raise fail(path, "optimizer", "i_max", "must be >= 1")
    if out["optimizer"]["min_iterations"] < 0:
        raise fail(path, "optimizer", "min_iterations", "must be >= 0")
    if out["reference"]["omega"] <= 0 or out["reference"]["zeta"] <= 0:
        raise fail(path, "reference", "omega" if out["reference"]["omega"] <= 0 else "zeta", "must be > 0")
    for key, v in out["supervisor"].items():
        if key == "tracking_error_m" and v >= 0:  # 0: the tracking alarm off
            continue
        if key != "enabled" and not v > 0:
            raise fail(path, "supervisor", key, f"must be > 0, got {v}")
    pr = out["prediction"]
    if pr["window"] < 1:
        raise fail(path, "prediction", "window", f"must be >= 1, got {pr['window']}")
    if not 0 <= pr["max_periods"] <= MAX_IN_FLIGHT:
        raise fail(path, "prediction", "max_periods", f"expected 0 to {MAX_IN_FLIGHT} periods, got {pr['max_periods']}")
    lp = out["loop"]
    if (why := copies_problem(lp["command_copies"])) is not None:
        raise fail(path, "loop", "command_copies", why)
    for key in ("state_timeout_periods", "nonfinite_stop_ticks", "align_states"):
        if lp[key] < 1:
            raise fail(path, "loop", key, f"must be >= 1, got {lp[key]}")
    if lp["swing_fault_rad"] < 0:
        raise fail(path, "loop", "swing_fault_rad", f"must be >= 0 rad (0: off), got {lp['swing_fault_rad']}")
    if lp["prime_min_period_s"] < 0:
        raise fail(path, "loop", "prime_min_period_s", f"must be >= 0 s, got {lp['prime_min_period_s']}")
    fractions = ("phase_offset_frac", "late_state_grace_frac", "phase_offset_max_frac")
    for key in (*fractions, "state_lead_frac", "prime_lead_frac"):
        if not 0.0 <= lp[key] < 1.0:
            raise fail(path, "loop", key, f"expected a fraction of a period in [0, 1), got {lp[key]}")
    _check_ninedof(path, out)
    out["_path"] = str(path)
    return out


def stack_kind(cfg: dict) -> str:
    """A checked config's [stack] kind: "7dof" (also without a [stack] table) or "9dof" (rt_controller/stacks.py)."""
    return (cfg.get("stack") or {}).get("kind", "7dof")


def with_stack(cfg: dict, kind: str | None) -> dict:
    """``cfg`` with [stack] kind = ``kind`` (a scenario's choice; None: unchanged), checked again."""
    if kind is None:
        return cfg
    out = {**cfg, "stack": {"kind": kind}}
    _check_ninedof(Path(cfg["_path"]), out)
    return out


def _check_ninedof(path: Path, out: dict) -> None:
    """[stack] kind = "9dof" needs a [ninedof] table whose numbers the stages accept."""
    if stack_kind(out) != "9dof":
        return
    n = out.get("ninedof")
    if n is None:
        raise fail(path, "ninedof", None, 'missing section: [stack] kind = "9dof" needs it')
    if n["source"] == "recorded" and not n["recorded_csv"]:
        raise fail(path, "ninedof", "recorded_csv", 'source = "recorded" needs a CSV path (t, xdot, ydot, zdot)')
    positive = ("deadman_s", "epsilon_1", "epsilon_2", "epsilon_3", "k1", "l8_min_m", "ramp_s", "damping_leak_s")
    for key in positive:
        if not n[key] > 0:
            raise fail(path, "ninedof", key, f"must be > 0, got {n[key]}")
    for key in ("max_rate_m_s", "max_accel_m_s2"):
        if min(n[key]) <= 0:
            raise fail(path, "ninedof", key, f"every axis must be > 0, got {n[key]}")
    if not n["epsilon_2"] > n["epsilon_3"]:
        raise fail(path, "ninedof", "epsilon_3", f"must be < epsilon_2 ({n['epsilon_2']}), got {n['epsilon_3']}")
    if not 0 <= n["min_iterations"] <= n["n_i"]:
        raise fail(
            path,
            "ninedof",
            "min_iterations",
            f"expected 0 <= min_iterations <= n_i ({n['n_i']}), got {n['min_iterations']}",
        )
    if n["k2"] <= 1 or n["n_i"] < 1:
        raise fail(path, "ninedof", "k2" if n["k2"] <= 1 else "n_i", "expected k2 > 1 and n_i >= 1")
    for key in (
        "z_r_nominal",
        "pass1_margin_m",
        "pass2_margin_m",
        "rho_per_s",
        "gamma_per_s",
        "upsilon_limit_m",
        "upsilon_error_lowpass_s",
        "damping_per_s",
        "damping_limit_m",
    ):
        if n[key] < 0:
            raise fail(path, "ninedof", key, f"must be >= 0, got {n[key]}")
    if n["pass1_margin_m"] < n["pass2_margin_m"]:
        raise fail(path, "ninedof", "pass1_margin_m", "pass 1's limits lie within pass 2's: >= pass2_margin_m")
    lo, hi = n["xi_bounds"]
    if not lo < 0 < hi:
        raise fail(path, "ninedof", "xi_bounds", f"expected bounds around 0, got {n['xi_bounds']}")


@dataclass(frozen=True)
class ScenarioControl:
    """What the controller takes from a scenario file: its name, duration, RMSE window, trajectory scale
    and (optionally) modifier mode."""

    name: str
    path: str
    description: str
    duration_s: float
    rmse_window: tuple[float, float]
    trajectory_scale: float
    modifier: str | None = None  # None: the controller config's [modifier] mode
    stack: str | None = None  # None: the controller config's [stack] kind (rt_controller/stacks.py)
    payload_mass_kg: float | None = None  # the load the controller's model holds; None: the crane file's


def load_scenario_control(name: str, overrides: dict | None = None) -> ScenarioControl:
    """The [meta] and [controller] tables of configs/scenarios/NAME.toml (or a .toml path); the
    whole file is checked against the shared schema, so a bad [plant] table is caught here too."""
    path = scenario_path(name)
    tbl = load(path, SCENARIO, overrides)
    meta, c = tbl["meta"], tbl["controller"]
    if meta["duration_s"] <= 0:
        raise fail(path, "meta", "duration_s", f"must be > 0, got {meta['duration_s']}")
    if c["payload_mass_kg"] is not None and not c["payload_mass_kg"] > 0:
        raise fail(path, "controller", "payload_mass_kg", f"must be > 0 kg, got {c['payload_mass_kg']}")
    return ScenarioControl(
        meta["name"],
        str(path),
        meta["description"],
        meta["duration_s"],
        tuple(c["rmse_window_s"]),
        c["trajectory_scale"],
        c["modifier"],
        c["stack"],
        c["payload_mass_kg"],
    )
