"""A hand-off session on one page: insertion depth with who was in control and which
instruction was in force, the commanded axial action, and the simulated vital signs,
with every trigger and instruction switch marked."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from teleop.sessions.events import Source
from teleop.sessions.reader import SessionReader

SOURCE_COLORS = {Source.TELEOP.value: "#9e9e9e", Source.DEMONSTRATOR.value: "#6a9f58", Source.POLICY.value: "#4c72b0"}


def _spans(mask: np.ndarray):
    """(start, end) index pairs of the runs where mask is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))


def timeline_figure(session: str | Path, vitals_csv: str | Path | None, out: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with SessionReader(session) as r:
        t = r.column("timestamp")
        depth, action = r.column("depth"), r.column("action")
        source, mode = r.column("source"), r.column("mode")
        events = r.events()
    vitals = []
    if vitals_csv and Path(vitals_csv).is_file():
        with Path(vitals_csv).open() as fh:
            vitals = list(csv.DictReader(fh))
    fig, axes = plt.subplots(3 if vitals else 2, 1, figsize=(11, 7 if vitals else 5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1.4] + ([1.6] if vitals else [])})
    ax = axes[0]
    for s, e in _spans(mode == "retract"):
        for a in axes:
            a.axvspan(t[s], t[min(e, len(t) - 1)], color="#f4a259", alpha=0.18, lw=0)
    for name, color in SOURCE_COLORS.items():
        m = source == name
        if m.any():
            ax.scatter(t[m], depth[m], s=4, color=color, label=f"{name} in control")
    ax.set_ylabel("insertion depth (mm)")
    ax.set_title("hand-off session: shaded = urgent retraction in force")
    axes[1].plot(t, action[:, 0], lw=0.8, color="k")
    axes[1].axhline(0, color="grey", lw=0.5)
    axes[1].set_ylabel("a_fwd (units)\n<0 advance")
    for e in events:
        if e["kind"] in ("monitor", "speech", "instruction", "takeover", "fault", "release", "handoff"):
            when = e["data"].get("time_s", t[min(e["step"], len(t) - 1)])
            style = {"monitor": ("tab:blue", "--"), "speech": ("tab:orange", "--"), "instruction": ("k", "-"),
                     "handoff": ("tab:green", ":")}.get(e["kind"], ("tab:red", "-."))
            for a in axes:
                a.axvline(when, color=style[0], ls=style[1], lw=0.9)
            label = e["kind"] if e["kind"] != "instruction" else e["data"]["instruction"]
            ax.annotate(label, (when, ax.get_ylim()[1]), rotation=90, va="top", ha="right", fontsize=7)
    if vitals:
        vt = np.array([float(v["time_s"]) for v in vitals])
        a3 = axes[2]
        a3.plot(vt, [float(v["spo2"]) for v in vitals], color="tab:blue", label="SpO2 (%)")
        a3.set_ylabel("SpO2 (%)", color="tab:blue")
        a3b = a3.twinx()
        a3b.plot(vt, [float(v["heart_rate"]) for v in vitals], color="tab:red", lw=0.8, label="HR (bpm)")
        a3b.set_ylabel("HR (bpm)", color="tab:red")
    axes[-1].set_xlabel("session time (s)")
    ax.legend(loc="lower right", fontsize=8, markerscale=3)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
