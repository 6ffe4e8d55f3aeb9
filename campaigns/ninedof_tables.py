"""The 9-DOF paper's Tables 2, 3 and 4 (../shared/seeds/001_5b125b843d9ad4a2.txt, sections 4.1-4.3)
for crane-tables: the automated run (scenario kbc9-automated, its stack rt_controller/ninedof_stack.py)
on the campaign engine, beside the paper's printed numbers.

  kbc9-table2  the automated run: sections a-f (deck-frame error a, b, c; world-frame error d, e, f),
               RMSE x, y, z and their average, the improvements of a and c on b and of e on the mean
               of d and f, the actuators' mean speed in each mode; and the same run with the
               compensation off (ours: the paper compares the two modes only).
  kbc9-table3  self-tuning on / frozen ("static": ξ, Υ held at their initial values) x wind off / on x
               heavy 1770 kg / light 450 kg payload: the aggregate RMSE of the sections whose mode is
               the right one (a, c, e) and its change against the control case (self-tuning, no
               wind, heavy; Table 2's run).
  kbc9-table4  with wind: the double pendulum against the single one (the hook's joint locked,
               [plant] lock_hook) for each of self-tuning on / frozen x heavy / light.

The controller's model is told the payload's mass (scenario [controller] payload_mass_kg, as a
load cell would): with the crane file's 1770 kg against a 450 kg payload the automated run diverged
on every seed (docs/design-notes.md §14).

Table 3's aggregate: its 0.0546 m is not the plain mean of Table 2's a, c, e (0.0419 m); we pool the
ticks of a, c and e (rt_controller/frame_sections.py ``active_pooled_m``) and report the plain mean
(``active_mean_m``) beside it. Every cell is a mean over sea seeds; a change against the control case
is taken seed by seed (campaigns/stats.py). The ship motion, the crane's actuators (ours saturate:
[plant] saturation_scale 2 in the scenario) and the sea are ours, so the directions are what we hold
ourselves to, not the metres.
"""

from __future__ import annotations

import math
from collections import defaultdict

from .spec import RunItem, base_spec
from .stats import paired_reduction

PARTS = ("kbc9-table2", "kbc9-table3", "kbc9-table4")
SCENARIO = "kbc9-automated"
PAYLOAD_KG = {"heavy": 1770.0, "light": 450.0}

PAPER = {
    "table2": {
        "a": (0.0136, 0.0305, 0.0053, 0.0164),
        "b": (0.3691, 1.2370, 2.2850, 1.2970),
        "c": (0.0152, 0.0331, 0.0037, 0.0173),
        "d": (0.3357, 1.1281, 2.2772, 1.2470),
        "e": (0.0869, 0.1377, 0.0510, 0.0919),
        "f": (0.3557, 1.1802, 2.2716, 1.2692),
        "improvement_pct": {"a": 98.73, "c": 98.66, "e": 92.70},
        "speed_m_s": {"deck": 0.0254, "world": 0.1365},
    },
    # (self-tuning, wind, payload): RMSE (m), improvement on the control case (%)
    "table3": {
        ("selftune", False, "heavy"): (0.0546, None),
        ("selftune", False, "light"): (0.0503, 7.85),
        ("selftune", True, "heavy"): (0.0545, 0.04),
        ("selftune", True, "light"): (0.0550, -0.73),
        ("static", False, "heavy"): (0.0567, -3.90),
        ("static", False, "light"): (0.0542, 0.71),
        ("static", True, "heavy"): (0.0638, -16.84),
        ("static", True, "light"): (0.1098, -101.17),
    },
    # (self-tuning, payload), with wind: double, single pendulum RMSE (m), difference (%)
    "table4": {
        ("selftune", "heavy"): (0.0545, 0.0543, 0.38),
        ("selftune", "light"): (0.0550, 0.0544, 1.12),
        ("static", "heavy"): (0.0638, 0.0636, 0.22),
        ("static", "light"): (0.1098, 0.1089, 0.80),
    },
}
"""The paper's printed numbers (Tables 2-4 and section 4.1's actuator speeds)."""


def _table8_k_beta() -> list[float]:
    """The 7-DOF paper's Table 8 kβ (configs/controller.toml [smc], the kbc7 crane's rows θ0, d1, d2,
    d3, θw) on the kbc9 rows, the pendulum rows 0 (configs/controller-kbc9.toml ships 4x these)."""
    from rt_controller.config import load_controller_config

    return [float(v) for v in load_controller_config()["smc"]["k_beta"][:5]] + [0.0] * 4


TABLE8_K_BETA = _table8_k_beta()
TABLE8_LAYERS = {  # Table 8's boundary layers on the kbc9 rows (kbc9 shipped them until design-notes §16)
    "phi_alpha": [10.0, 10.0, 10.0, 10.0, 1.0, 0.0, 0.0, 0.0, 0.0],
    "phi_beta": [1.0e4, 1.0e4, 1.0e4, 1.0e4, 1.0e4, 0.0, 0.0, 0.0, 0.0],
}

VARIANTS = {
    "paper": {"ninedof": {"adapt_frames": "all", "world_terms": "paper", "damping_per_s": 0.0}},
    "ours": {},
    "ours-exact": {"ninedof": {"world_terms": "exact"}},
    "ours-table8": {
        "smc": {"k_beta": TABLE8_K_BETA, **TABLE8_LAYERS},
        "ninedof": {"damping_per_s": 0.0, "recover_in_world": True, "pass2_margin_m": 0.08, "min_iterations": 0},
    },
}
"""Controller settings: the paper's stack as we read it (ξ, Υ adapt in both frames, the world terms
(18)-(29), none of our sway damper) on our SMC gains (the 9-DOF paper's actuators are kinematic: it
prints none); ours (configs/controller-kbc9.toml as it is: ξ, Υ adapt in deck frame only, the sway
damper, kβ 4x Table 8's, the SMC's layers sized to loop rates with pass 2's stroke reserve); ours with
the exact world hold (rt_controller/world_frame.py); ours on Table 8's kβ and layers without the damper
(what stop 28 shipped). Table 2 runs all four (``quick``: not the
last), Tables 3-4 the first two."""

CONTROL = ("selftune", False, "heavy", False)  # tuning, wind, payload, single pendulum
OFF = ("off", False, "heavy", False)


def _item(seed: int, engine: str, tuning: str, wind: bool, payload: str, single: bool, variant: str) -> RunItem:
    plant = {
        "ship_seed": seed,
        "payload_mass_kg": PAYLOAD_KG[payload],
        "lock_hook": single,
        "wind": {"enabled": wind},
    }
    spec = base_spec(
        scenario=SCENARIO,
        model="kbc9",
        modifier=tuning,
        engine=engine,
        # the controller is told the load (a load cell): its model holding 1770 kg, the light payload diverged
        scenario_overrides={"plant": plant, "controller": {"payload_mass_kg": PAYLOAD_KG[payload]}},
        controller_overrides={} if tuning == "off" else VARIANTS[variant],
    )
    labels = {
        "table": "kbc9",
        "scenario": SCENARIO,
        "tuning": tuning,
        "wind": wind,
        "payload": payload,
        "pendulum": "single" if single else "double",
        "variant": variant,
        "seed": seed,
    }
    return RunItem(labels, spec)


def cases(only: set[str], quick: bool) -> list[tuple[str, bool, str, bool, str]]:
    """The runs the parts in ``only`` need, each once: (tuning, wind, payload, single pendulum,
    variant). ``quick``: Table 2's runs, and the heavy payload in wind with self-tuning, frozen, and
    on the single pendulum, our settings only. Compensation off does not depend on the variant."""
    want: list[tuple[str, bool, str, bool, str]] = []
    if only & set(PARTS):
        want += [(*CONTROL, "ours"), (*OFF, "ours")]
    if "kbc9-table2" in only:
        want += [(*CONTROL, v) for v in VARIANTS if not (quick and v == "ours-table8")]
    variants = ("ours",) if quick else ("paper", "ours")
    for v in variants:
        if "kbc9-table3" in only or "kbc9-table4" in only:
            want.append((*CONTROL, v))
        if quick:
            if "kbc9-table3" in only:
                want += [("selftune", True, "heavy", False, v), ("static", True, "heavy", False, v)]
            if "kbc9-table4" in only:
                want += [("selftune", True, "heavy", False, v), ("selftune", True, "heavy", True, v)]
        else:
            if "kbc9-table3" in only:
                want += [(t, w, p, False, v) for t in ("selftune", "static") for w in (False, True) for p in PAYLOAD_KG]
            if "kbc9-table4" in only:
                want += [(t, True, p, s, v) for t in ("selftune", "static") for p in PAYLOAD_KG for s in (False, True)]
    return list(dict.fromkeys(want))


def items(only: set[str], seeds: list[int], engine: str, quick: bool) -> list[RunItem]:
    return [_item(seed, engine, *case) for case in cases(only, quick) for seed in seeds]


def _case(r: dict) -> tuple[str, bool, str, bool, str]:
    lb = r["labels"]
    return (lb["tuning"], lb["wind"], lb["payload"], lb["pendulum"] == "single", lb["variant"])


def _t2(r: dict) -> dict | None:
    out = r["outcome"]
    return out["summary"].get("frame_sections", {}).get("table2") if out.get("ok") else None


def _sections(r: dict) -> dict | None:
    out = r["outcome"]
    return out["summary"].get("sections") if out.get("ok") else None


def _mean(v: list[float]) -> float:
    v = [x for x in v if x is not None and math.isfinite(x)]
    return sum(v) / len(v) if v else math.nan


def _table2(variant: str, runs: dict[int, dict], off: dict[int, dict]) -> list[dict]:
    """Table 2's cells for the control case with the settings ``variant``: a-f and the speeds."""
    out: list[dict] = []
    for letter in "abcdef":
        on_s = [s[letter] for s in (_sections(r) for r in runs.values()) if s]
        off_s = [s[letter] for s in (_sections(r) for r in off.values()) if s]
        if not on_s:
            continue
        p = PAPER["table2"][letter]
        cell = {
            "section": letter,
            "variant": variant,
            "frame": on_s[0]["frame"],
            "active": on_s[0]["active"],
            "t_start_s": _mean([s["t_s"][0] for s in on_s]),
            "t_end_s": _mean([s["t_s"][1] for s in on_s]),
            **{f"rmse_{ax}": _mean([s["rmse_m"][i] for s in on_s]) for i, ax in enumerate("xyz")},
            "average": _mean([s["average_m"] for s in on_s]),
            "improvement_pct": _mean([s.get("improvement_pct") for s in on_s]) if letter in "ace" else None,
            "off_average": _mean([s["average_m"] for s in off_s]) if off_s else None,
            "paper_average": p[3],
            "paper_improvement_pct": PAPER["table2"]["improvement_pct"].get(letter),
            "seeds": len(on_s),
        }
        out.append(cell)
    t2s = [t for t in (_t2(r) for r in runs.values()) if t]
    if t2s:
        out.append(
            {
                "section": "speed",
                "variant": variant,
                "speed_deck_m_s": _mean([t["speed_deck_m_s"] for t in t2s]),
                "speed_world_m_s": _mean([t["speed_world_m_s"] for t in t2s]),
                "paper_speed_deck_m_s": PAPER["table2"]["speed_m_s"]["deck"],
                "paper_speed_world_m_s": PAPER["table2"]["speed_m_s"]["world"],
                "seeds": len(t2s),
            }
        )
    return out


def summarise(rows: list[dict]) -> dict[str, list[dict]]:
    """Cells of kbc9-table2, -table3, -table4 (empty lists for parts not run)."""
    by: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        if r["labels"].get("table") == "kbc9":
            by[_case(r)][r["labels"]["seed"]] = r
    out: dict[str, list[dict]] = {"kbc9-table2": [], "kbc9-table3": [], "kbc9-table4": []}
    # Table 2: the control case's sections, each variant, and compensation off beside them (its S_WF
    # switches as the control case's: the same spans)
    off = by.get((*OFF, "ours"), {})
    for v in VARIANTS:
        out["kbc9-table2"] += _table2(v, by.get((*CONTROL, v), {}), off)
    # Table 3: the active sections' aggregate, change against the control case seed by seed
    pooled = lambda r: (_t2(r) or {}).get("active_pooled_m", math.nan)
    plain = lambda r: (_t2(r) or {}).get("active_mean_m", math.nan)
    for v in ("paper", "ours"):
        ctl = by.get((*CONTROL, v), {})
        for key, (p_rmse, p_pct) in PAPER["table3"].items():
            case = (*key, False, v)
            if case not in by or not ctl:
                continue
            seeds = sorted(set(by[case]) & set(ctl))
            pr = paired_reduction([pooled(ctl[s]) for s in seeds], [pooled(by[case][s]) for s in seeds])
            out["kbc9-table3"].append(
                {
                    "variant": v,
                    "tuning": key[0],
                    "wind": key[1],
                    "payload": key[2],
                    "rmse": pr.treatment,
                    "rmse_plain_mean": _mean([plain(by[case][s]) for s in seeds]),
                    "improvement_pct": 100.0 * pr.reduction,
                    "ci_low_pct": 100.0 * pr.ci_low,
                    "ci_high_pct": 100.0 * pr.ci_high,
                    "paper_rmse": p_rmse,
                    "paper_improvement_pct": p_pct,
                    "end_stop_reached": any(r["metrics"]["end_stop_reached"] for r in by[case].values()),
                    "failed": sum(not r["outcome"].get("ok") or bool(r["metrics"]["error"]) for r in by[case].values()),
                    "seeds": pr.n,
                }
            )
    # Table 4: double against single pendulum, with wind
    for v in ("paper", "ours"):
        for key, (p_double, p_single, p_pct) in PAPER["table4"].items():
            dbl, sgl = by.get((key[0], True, key[1], False, v)), by.get((key[0], True, key[1], True, v))
            if not dbl or not sgl:
                continue
            seeds = sorted(set(dbl) & set(sgl))
            d = _mean([pooled(dbl[s]) for s in seeds])
            s_ = _mean([pooled(sgl[s]) for s in seeds])
            out["kbc9-table4"].append(
                {
                    "variant": v,
                    "tuning": key[0],
                    "payload": key[1],
                    "rmse_double": d,
                    "rmse_single": s_,
                    "difference_pct": 100.0 * abs(d - s_) / d if d > 0 else math.nan,
                    "paper_rmse_double": p_double,
                    "paper_rmse_single": p_single,
                    "paper_difference_pct": p_pct,
                    "seeds": len(seeds),
                }
            )
    return out


def _f(v, fmt: str = ".4f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def report_lines(s: dict[str, list[dict]]) -> list[str]:
    """report.md's 9-DOF part."""
    L: list[str] = []
    if not any(s.get(p) for p in PARTS):
        return L
    L += [
        "# The 9-DOF paper's Tables 2-4 (scenario kbc9-automated, the 9-DOF stack)",
        "",
        "Every cell a mean over sea seeds of sea state 6; our ship, sea and actuators (saturation x2, "
        "end stops) differ from the paper's kinematic ones, so hold the directions, not the metres.",
        "",
    ]
    what = {
        "paper": "the paper's stack as we read it (ξ, Υ adapt in both frames; world terms (18)-(29))",
        "ours": (
            "our settings (configs/controller-kbc9.toml: ξ, Υ adapt in deck frame only, sway damper, kβ 4x Table 8's)"
        ),
        "ours-exact": "our settings with the exact world hold (world_terms = exact, rt_controller/world_frame.py)",
        "ours-table8": "our settings on Table 8's kβ, without the sway damper (as stop 28 shipped)",
    }
    for v in VARIANTS:
        t2 = [c for c in s.get("kbc9-table2", []) if c["section"] != "speed" and c["variant"] == v]
        if not t2:
            continue
        L += [
            f"## Table 2: the automated run's sections (RMSE, m), {what[v]}",
            "",
            "| section | error frame | compensation active | span (s) | x | y | z | average | paper average "
            "| improvement | paper improvement | compensation off, average |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for c in t2:
            imp = "" if c["improvement_pct"] is None else f"{c['improvement_pct']:.1f}%"
            pimp = "" if c["paper_improvement_pct"] is None else f"{c['paper_improvement_pct']:.2f}%"
            L.append(
                f"| {c['section']} | {c['frame']} | {c['active']} | {c['t_start_s']:.1f}-{c['t_end_s']:.1f} | "
                f"{_f(c['rmse_x'])} | {_f(c['rmse_y'])} | {_f(c['rmse_z'])} | {_f(c['average'])} | "
                f"{c['paper_average']:.4f} | {imp} | {pimp} | {_f(c['off_average'])} |"
            )
        sp = next((c for c in s["kbc9-table2"] if c["section"] == "speed" and c["variant"] == v), None)
        if sp:
            L += [
                "",
                f"Mean actuator speed (|ḋ1|, |ḋ2|, |ḋ3|, r_w|θ̇w|): deck frame {sp['speed_deck_m_s']:.4f} m/s, "
                f"world frame {sp['speed_world_m_s']:.4f} m/s (paper: {sp['paper_speed_deck_m_s']} and "
                f"{sp['paper_speed_world_m_s']} m/s).",
            ]
        L.append("")
    if s.get("kbc9-table3"):
        L += [
            "## Table 3: wind and payload, self-tuning on and frozen (pooled RMSE of a, c, e; m)",
            "",
            "| settings | self-tuning | wind | payload | RMSE | plain mean of a, c, e | change on the control case "
            "[95% CI] | paper RMSE | paper change | an end stop reached | failed runs |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for c in s["kbc9-table3"]:
            ctl = (c["tuning"], c["wind"], c["payload"]) == CONTROL[:3]
            ch = (
                "control"
                if ctl
                else f"{c['improvement_pct']:+.1f}% [{c['ci_low_pct']:+.1f}, {c['ci_high_pct']:+.1f}]"
                if math.isfinite(c["improvement_pct"])
                else "n/a (failed runs)"
            )
            pc = "—" if c["paper_improvement_pct"] is None else f"{c['paper_improvement_pct']:+.2f}%"
            L.append(
                f"| {c['variant']} | {'yes' if c['tuning'] == 'selftune' else 'no'} | {'yes' if c['wind'] else 'no'} | "
                f"{c['payload']} | "
                f"{_f(c['rmse'])} | {_f(c['rmse_plain_mean'])} | {ch} | {c['paper_rmse']:.4f} | {pc} | "
                f"{'yes' if c['end_stop_reached'] else 'no'} | {c['failed']} |"
            )
        L.append("")
    if s.get("kbc9-table4"):
        L += [
            "## Table 4: double against single pendulum, with wind (pooled RMSE of a, c, e; m)",
            "",
            "| settings | self-tuning | payload | double | single | difference | paper double | paper single "
            "| paper difference |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for c in s["kbc9-table4"]:
            L.append(
                f"| {c['variant']} | {'yes' if c['tuning'] == 'selftune' else 'no'} | {c['payload']} | "
                f"{_f(c['rmse_double'])} | "
                f"{_f(c['rmse_single'])} | {_f(c['difference_pct'], '.2f')}% | {c['paper_rmse_double']:.4f} | "
                f"{c['paper_rmse_single']:.4f} | {c['paper_difference_pct']:.2f}% |"
            )
        L.append("")
    return L
