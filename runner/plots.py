"""PNG plots of a run directory's ticks.csv: tracking, errors, timing (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path


def _transitions(d):
    """(t, new level) at each change of the supervisor's level (ticks.csv sup_level), if logged."""
    import numpy as np

    if "sup_level" not in (d.dtype.names or ()):
        return []
    lv = d["sup_level"]
    ok = np.isfinite(lv)
    idx = np.flatnonzero(ok[1:] & ok[:-1] & (lv[1:] != lv[:-1])) + 1
    return [(float(d["t"][i]), int(lv[i])) for i in idx]


def _mark(a, transitions) -> None:
    """Supervisor transitions as vertical lines: red down (less authority), green back up."""
    for k, (t, level) in enumerate(transitions):
        before = transitions[k - 1][1] if k else 0
        a.axvline(t, color="C3" if level > before else "C2", lw=0.8, ls="--")


def plots(out: Path) -> list[str]:
    """PNG plots from ticks.csv: payload x, y, z and cable length vs desired; errors (with the
    supervisor's authority and its transitions, dashed: red = fallback, green = return); timing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    d = np.genfromtxt(out / "ticks.csv", delimiter=",", names=True)
    if d.size < 2:
        return []
    made = []
    trans = _transitions(d)
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for a, (act, des, lab) in zip(
        ax,
        (
            ("payload_x", "desired_x", "payload x (m)"),
            ("payload_y", "desired_y", "payload y (m)"),
            ("payload_z", "desired_z", "payload z (m)"),
            ("l8", "l_d", "cable l8 (m)"),
        ),
    ):
        a.plot(d["t"], d[des], "k-", lw=1.5, label="desired")
        a.plot(d["t"], d[act], "C0-", lw=0.8, label="actual")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        _mark(a, trans)
    ax[0].legend(loc="best")
    ax[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "tracking.png", dpi=90)
    made.append("tracking.png")
    fig, ax = plt.subplots(figsize=(9, 4))
    for act, des, lab in (
        ("payload_x", "desired_x", "x"),
        ("payload_y", "desired_y", "y"),
        ("payload_z", "desired_z", "z"),
        ("l8", "l_d", "l"),
    ):
        ax.plot(d["t"], d[act] - d[des], lw=0.8, label=lab)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("error (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    _mark(ax, trans)
    if "sup_authority" in (d.dtype.names or ()) and np.isfinite(d["sup_authority"]).any():
        ax2 = ax.twinx()
        ax2.plot(d["t"], d["sup_authority"], "k:", lw=1.0)
        ax2.set_ylim(-0.05, 1.05)
        ax2.set_ylabel("supervisor authority (dotted)")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=90)
    made.append("errors.png")
    if "s_wf" in (d.dtype.names or ()) and np.nanmax(d["s_wf"]) > 0:  # the 9-DOF stack's frames
        made.append(_frames_plot(plt, np, d, out))
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.5))
    for a, col in zip(ax, ("lateness_us", "compute_us", "state_age_us")):
        v = d[col][np.isfinite(d[col])]
        a.hist(np.clip(v, 0, np.percentile(v, 99.9) if v.size else 1), bins=80, log=True)
        a.set_xlabel(col.replace("_", " "))
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=90)
    made.append("timing.png")
    plt.close("all")
    return made


def _frames_plot(plt, np, d, out: Path) -> str:
    """frames.png: the world-frame strength S_WF (the 9-DOF paper's eqs. (30)-(32); 0 deck frame,
    1 world frame) and the actuators' speeds |ḋ1|, |ḋ2|, |ḋ3| and the cable's (from q, m/s)."""
    t = d["t"]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, d["s_wf"], "k-", lw=1.2)
    ax[0].set_ylabel("S_WF (0 deck, 1 world)")
    ax[0].set_ylim(-0.05, 1.05)
    ax[0].grid(alpha=0.3)
    dt = np.gradient(t)
    for col, lab in (("q_d1", "boom d1"), ("q_d2", "jib d2"), ("q_d3", "extension d3"), ("l8", "cable l8")):
        if col in (d.dtype.names or ()):
            ax[1].plot(t, np.abs(np.gradient(d[col]) / dt), lw=0.7, label=lab)
    ax[1].set_ylabel("actuator speed (m/s)")
    ax[1].set_xlabel("t (s)")
    ax[1].grid(alpha=0.3)
    ax[1].legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "frames.png", dpi=90)
    return "frames.png"
