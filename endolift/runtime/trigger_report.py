"""The paper's ex-vivo table ("Quantitative ex-vivo validation ... human-triggered
retraction trials"), computed from a recorded session alone, so it reads the same for a
hand-off demo in the twin and for a real-robot session.

Definitions (per step, commanded action, motor units):
- a trigger is an instruction switch to urgent retraction that carries the time its
  cause began (`onset_s`); human trigger -> switch is `time_s - onset_s`;
- switch -> first Retract: from the switch (event wall time) to the wall time of the
  first later step whose a_fwd is beyond the axial deadband in the retract direction;
- axial-dominant: |a_fwd| beyond the deadband and |a_fwd| / 60 >= max(|a_ud|, |a_lr|) / 150;
- bending-active: bending dominates the step (max(|a_ud|, |a_lr|) / 150 > |a_fwd| / 60)
  and is above `bend_active_units`; pre-trigger counts policy steps under forward
  navigation, post-trigger those under urgent retraction;
- a retraction succeeds when the episode's end record says the tip withdrew into the
  start region (or behind it along the lumen, `twin.tasks`) within its time limit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endolift.stats import clopper_pearson
from teleop.pacing import step_rate
from teleop.sessions.events import LogKind
from teleop.sessions.schema import ACTION_SCALE
from teleop.sessions.reader import SessionReader


@dataclass(frozen=True)
class ReportConfig:
    axial_deadband_units: float = 2.0     # |a_fwd| below this is a hold (as twin.config.TaskConfig)
    bend_active_units: float = 15.0       # 10 % of the bending full scale


def _spread(values: list[float]) -> dict:
    if not values:
        return {"n": 0, "mean": None, "sd": None, "min": None, "max": None, "median": None}
    v = np.asarray(values, dtype=float)
    return {"n": len(v), "mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "median": float(np.median(v))}


def bending_active(action: np.ndarray, cfg: ReportConfig | None = None) -> np.ndarray:
    """[N] bool: steps whose bending command dominates (normalized, over the axial one)
    and is above `bend_active_units`, from actions [N, 3] in motor units."""
    cfg = cfg or ReportConfig()
    action = np.asarray(action, dtype=np.float64).reshape(-1, 3)
    bend = np.abs(action[:, 1:]).max(axis=1)
    return (bend > cfg.bend_active_units) & (bend / ACTION_SCALE[1] > np.abs(action[:, 0]) / ACTION_SCALE[0])


def is_triggered_switch(event: dict) -> bool:
    """An instruction switch to urgent retraction caused by a trigger (it carries the onset)."""
    d = event["data"]
    return event["kind"] == LogKind.INSTRUCTION.value and d.get("mode") == "retract" and "onset_s" in d


def trigger_report(path, cfg: ReportConfig | None = None) -> dict:
    cfg = cfg or ReportConfig()
    with SessionReader(path) as r:
        action = r.column("action")
        mode = r.column("mode")
        source = r.column("source")
        takeover_flags = r.column("human_takeover").astype(bool)
        wall = r.column("wall_time")
        events = r.events()
        hz = float(r.attrs.get("control_hz", 20.0))
    n = len(action)
    a_fwd = action[:, 0]
    bend = np.abs(action[:, 1:]).max(axis=1)
    retract = a_fwd > cfg.axial_deadband_units
    advance = a_fwd < -cfg.axial_deadband_units
    axial_dom = (retract | advance) & (np.abs(a_fwd) / ACTION_SCALE[0] >= bend / ACTION_SCALE[1])
    bending = bending_active(action, cfg)

    switches, trigger_ms, first_ms, first_steps, adv_after = [], [], [], [], 0
    for e in events:
        if not is_triggered_switch(e):
            continue
        d = e["data"]
        k = e["step"]
        trigger_ms.append(1e3 * (d["time_s"] - d["onset_s"]))
        end = next((x["step"] for x in events if x["step"] > k and x["kind"] == LogKind.INSTRUCTION.value), n)
        later = np.flatnonzero(retract[k:end])
        adv_after += int(advance[k:end].sum())
        sw = {"step": k, "reason": d.get("reason", ""), "trigger_to_switch_ms": trigger_ms[-1]}
        if later.size:
            j = k + int(later[0])
            first_ms.append(1e3 * (wall[j] - e["wall_time"]))
            first_steps.append(int(later[0]) + 1)
            sw.update(switch_to_first_retract_ms=first_ms[-1], first_retract_steps=first_steps[-1])
        switches.append(sw)

    outcomes = [o for e in events if e["kind"] == LogKind.EPISODE_END.value for o in e["data"].get("retractions", [])]
    ok = sum(bool(o["retracted"]) for o in outcomes)
    post = mode == "retract"
    policy = source == "policy"
    pre_bend, post_bend = policy & ~post, policy & post
    takeovers = sum(e["kind"] == LogKind.TAKEOVER.value for e in events)
    kinds = [e["kind"] for e in events]
    return {
        "trials": len(outcomes), "successes": ok,
        "success": bool(outcomes) and ok == len(outcomes) and takeovers == 0 and adv_after == 0,
        "success_ci95": list(clopper_pearson(ok, len(outcomes))) if outcomes else None,
        "duration_s": n / hz, "control_steps": n,
        "wall_duration_s": float(wall[-1] - wall[0]) if n else 0.0,
        **step_rate(wall),
        "trigger_to_switch_ms": _spread(trigger_ms)["mean"],
        "trigger_to_switch_ms_stats": _spread(trigger_ms),
        "switch_to_first_retract_ms": _spread(first_ms)["mean"],
        "switch_to_first_retract_ms_stats": _spread(first_ms),
        "switch_to_first_retract_steps_stats": _spread([float(s) for s in first_steps]),
        "advance_steps_after_switch": adv_after,
        "post_trigger_axial_dominant": int((post & axial_dom).sum()),
        "post_trigger_retract": int((post & axial_dom & retract).sum()),
        "bending_active_pre": float(bending[pre_bend].mean()) if pre_bend.any() else None,
        "bending_active_post": float(bending[post_bend].mean()) if post_bend.any() else None,
        "human_takeovers": takeovers, "human_takeover_steps": int(takeover_flags.sum()),
        "interventions": kinds.count(LogKind.INTERVENTION.value), "faults": kinds.count(LogKind.FAULT.value),
        "switches": switches, "retractions": outcomes,
    }


def _ms(s: dict) -> str:
    if not s["n"]:
        return "-"
    return f"{s['mean']:.0f} +- {s['sd']:.0f} ms ({s['min']:.0f}-{s['max']:.0f}), n={s['n']}"


def format_table(rep: dict) -> str:
    """The ex-vivo table's rows, as text."""
    ci = rep["success_ci95"]
    dom, ret = rep["post_trigger_axial_dominant"], rep["post_trigger_retract"]
    pct = lambda x: "-" if x is None else f"{100 * x:.1f}%"   # noqa: E731
    steps = rep["switch_to_first_retract_steps_stats"]
    rows = [
        ("Trial success", f"{rep['successes']}/{rep['trials']}" +
         (f"; exact 95% CI [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]%" if ci else "")),
        ("Total duration / control steps", f"{rep['duration_s']:.1f} s / {rep['control_steps']:,} steps "
                                           f"(wall {rep['wall_duration_s']:.1f} s)"),
        ("Human trigger -> instruction switch", _ms(rep["trigger_to_switch_ms_stats"])),
        ("Instruction switch -> first Retract", _ms(rep["switch_to_first_retract_ms_stats"]) +
         (f"; median on control step {steps['median']:.0f} (1: the switch's own step)" if steps["n"] else "")),
        ("Retract among post-trigger axial-dominant steps",
         f"{ret:,}/{dom:,} = {100 * ret / dom:.1f}%" if dom else "-"),
        ("Advance steps after a switch", str(rep["advance_steps_after_switch"])),
        ("Post-trigger bending activity", f"{pct(rep['bending_active_post'])} ({pct(rep['bending_active_pre'])} pre-trigger)"),
        ("Human takeover", f"{rep['human_takeovers']}; human_takeover={rep['human_takeover_steps']} steps"),
        ("Safety interventions / faults", f"{rep['interventions']} / {rep['faults']}"),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join([f"{'Metric':<{w}}  Result", "-" * (w + 40)] + [f"{k:<{w}}  {v}" for k, v in rows])
