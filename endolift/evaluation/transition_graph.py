"""The action-transition graph of the paper's closed-loop figures: executed actions in
0.5-s windows (10 control steps) become states -- Advance, Retract, Hold or one of the
four bend directions, whichever dominates the window's mean action in scale units --
and consecutive windows of a trial give the edges. Monitor and speech triggers enter
the graph at the state of the first window after the switch they caused. Black arrows:
each state's majority transition; gray: every other observed one; dashed blue/orange:
the monitor/speech interfaces."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from endolift.runtime.trigger_report import is_triggered_switch
from teleop.sessions.schema import ACTION_SCALE
from teleop.sessions.reader import SessionReader

WINDOW_STEPS = 10                    # 0.5 s at 20 Hz
HOLD_BELOW = 0.1                     # |mean action| / scale below this on every axis: Hold
STATES = ("Advance", "Retract", "Hold", "Up", "Down", "Left", "Right")
ENTRIES = ("Monitor", "Speech")


def window_state(actions: np.ndarray) -> str:
    """[n, 3] motor units -> the state of one window."""
    m = actions.mean(axis=0) / np.asarray(ACTION_SCALE)
    k = int(np.argmax(np.abs(m)))
    if abs(m[k]) < HOLD_BELOW:
        return "Hold"
    return [("Retract", "Advance"), ("Up", "Down"), ("Right", "Left")][k][int(m[k] < 0)]


def _states(a: np.ndarray, switches: list[dict], first_row: int = 0) -> tuple[list[str], list[tuple[str, int]]]:
    """Window states of rows `a` (the first at session row `first_row`), and (entry, window)
    for each triggered switch among `switches`."""
    n = len(a) // WINDOW_STEPS
    states = [window_state(a[i * WINDOW_STEPS:(i + 1) * WINDOW_STEPS]) for i in range(n)]
    entries = []
    for e in switches:
        cause = "Speech" if str(e["data"].get("reason", "")).startswith("speech") else "Monitor"
        w = min(-(-(e["step"] - first_row) // WINDOW_STEPS), n - 1)     # first window starting at or after it
        if w >= 0:
            entries.append((cause, w))
    return states, entries


def session_states(path) -> tuple[list[str], list[tuple[str, int]]]:
    """Window states of a session, and (entry, window) for each triggered switch."""
    with SessionReader(path) as r:
        return _states(r.column("action"), list(filter(is_triggered_switch, r.events())))


def _count(counts: Counter, states: list[str], entries: list[tuple[str, int]]) -> None:
    for a, b in zip(states, states[1:]):
        if a != b:
            counts[(a, b)] += 1
    for cause, w in entries:
        counts[(cause, states[w])] += 1


def transition_counts(paths) -> Counter:
    counts: Counter = Counter()
    for p in paths:
        _count(counts, *session_states(p))
    return counts


def instruction_counts(paths) -> dict[str, Counter]:
    """The paper's instruction-stratified graph of recorded episodes: those with a triggered
    switch to urgent retraction apart from the forward-navigation ones, episode by episode."""
    groups = {"forward navigation": Counter(), "urgent retraction": Counter()}
    for p in paths:
        with SessionReader(p) as r:
            a, switches = r.column("action"), list(filter(is_triggered_switch, r.events()))
            for k in range(r.num_episodes):
                lo, hi = r.episode_bounds(k)
                mine = [e for e in switches if lo <= e["step"] < hi]
                states, entries = _states(a[lo:hi], mine, lo)
                if states:
                    _count(groups["urgent retraction" if mine else "forward navigation"], states, entries)
    return groups


_POS = {"Advance": (-1.0, 0.0), "Retract": (1.0, 0.0), "Hold": (0.0, 0.0), "Up": (0.0, 0.9),
        "Down": (0.0, -0.9), "Left": (-0.55, -0.55), "Right": (0.55, 0.55),
        "Monitor": (1.1, 0.95), "Speech": (1.1, -0.95)}


def graph_figure(counts_by_panel: dict[str, Counter], out: str | Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch

    panels = list(counts_by_panel)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.6), squeeze=False)
    for ax, name in zip(axes[0], panels):
        counts = counts_by_panel[name]
        majority = {}
        for (a, b), c in counts.items():
            if a in STATES and c > majority.get(a, ((None, None), 0))[1]:
                majority[a] = ((a, b), c)
        top = max(counts.values(), default=1)
        for (a, b), c in sorted(counts.items(), key=lambda kv: kv[1]):
            if a in ENTRIES:
                color, ls = ("tab:blue" if a == "Monitor" else "tab:orange"), "--"
            else:
                color, ls = ("k" if majority[a][0] == (a, b) else "0.65"), "-"
            ax.add_patch(FancyArrowPatch(_POS[a], _POS[b], arrowstyle="-|>", mutation_scale=12,
                                         lw=0.6 + 3.0 * c / top, color=color, ls=ls, shrinkA=16, shrinkB=16,
                                         connectionstyle="arc3,rad=0.15", zorder=1))
        used = {s for ab in counts for s in ab} | set(STATES)
        for s in used:
            x, y = _POS[s]
            fc = {"Advance": "#cfe3c6", "Retract": "#f8d5b8", "Hold": "#e6e6e6"}.get(s, "#dfe7f3")
            if s in ENTRIES:
                fc = "#d0e1f5" if s == "Monitor" else "#fde0c2"
            ax.scatter([x], [y], s=1300, color=fc, edgecolors="k", zorder=2)
            ax.text(x, y, s, ha="center", va="center", fontsize=8, zorder=3)
        ax.set_xlim(-1.45, 1.55)
        ax.set_ylim(-1.3, 1.3)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"{name} ({sum(counts.values())} transitions)", fontsize=10)
    if title:
        fig.suptitle(f"0.5-s executed-action transitions: {title}", fontsize=11)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
