"""The `endolift-twin paper` report: the paper's tables with each twin number beside the
paper's value (Markdown and an HTML page), and its figures as PNGs: closed-loop success
per cell, the ModeFlag figure, the open-loop chunk comparison."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from endolift.evaluation import paper_values as P
from endolift.stats import clopper_pearson

STAND_IN = ("Baselines (DINOv2, Qwen3-VL, routers' policy aside) are stand-ins with the papers' designs at CPU "
            "sizes, trained from random init on the twin's demonstrations: not their pretrained representations.")
MOTOR_AXIAL, MOTOR_BEND = 60.0, 150.0        # normalized 1 in motor units (a_fwd; a_ud, a_lr)


def _f(x, digits=3) -> str:
    return "N/A" if x is None or isinstance(x, str) else f"{x:.{digits}f}"


def _ci(point, ci, digits=3) -> str:
    if point is None or isinstance(point, str):
        return "N/A"
    return f"{point:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def _paper(value) -> str:
    if value is None:
        return "N/A"
    if isinstance(value, tuple) and len(value) == 3:
        return f"{value[0]:g} [{value[1]:g}, {value[2]:g}]"
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def _beside(twin: str, paper) -> str:
    return f"{twin} ({_paper(paper)})" if paper is not ... else f"{twin} (-)"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"] + \
           ["| " + " | ".join(r) + " |" for r in rows]


def _pct(x) -> str:
    return "N/A" if x is None or isinstance(x, str) else f"{100 * x:.1f}"


# -- tables ----------------------------------------------------------------------------------
def directional_table(res) -> list[str]:
    rows = []
    ref = res.offline.get(P.NO_VTL)
    for label, r in res.offline.items():
        paper = P.OFFLINE_MAIN.get(label, {})
        dnav = red = "-"
        if ref is not None and label != P.NO_VTL:
            dnav = f"{100 * (r['nav_direction_accuracy'] - ref['nav_direction_accuracy']):+.1f} pp"
            base = ref["critical_advance_rate"]
            red = f"{100 * (1 - r['critical_advance_rate'] / base):.0f}%" if base > 0 else "-"
        elif label == P.NO_VTL:
            dnav = red = "reference"
        rows.append([label, _beside(_ci(r["nav_direction_accuracy"], r["ci95"]["nav_direction_accuracy"]),
                                    paper.get("nav", ...)),
                     _beside(_ci(r["critical_advance_rate"], r["ci95"]["critical_advance_rate"]),
                             paper.get("wrong_advance", ...)), dnav, red])
    return _table(["Method", "Nav. direction (paper)", "Wrong-direction advance (paper)", "Δ nav. vs no-VTL",
                   "Error reduction vs no-VTL"], rows)


def swap_table(res) -> list[str]:
    rows = []
    for label, r in res.offline.items():
        s, paper = r["instruction_swap"], P.OFFLINE_LANGUAGE.get(label, {})
        if isinstance(s, str):
            rows.append([label, "N/A", "N/A", "N/A"])
            continue
        rows.append([label, _beside(_ci(s["shift_motor_units"], s["shift_motor_units_ci95"]), paper.get("shift", ...)),
                     _beside(_f(s["correct_sign_fraction"]), paper.get("csf", ...)),
                     _beside(_f(s["flip_fraction"]), paper.get("flip", ...))])
    return _table(["Method", "Shift, motor units [95% CI] (paper)", "CSF (paper)", "Test-swap flip (paper)"], rows)


def generalization_table(res) -> list[str]:
    rows = []
    for label, r in res.offline.items():
        pool = r["pool"]
        paper = P.INSTRUCTION_GENERALIZATION.get(label)
        held = pool["heldout_ifa"]
        seen = pool.get("seen_canonical_ifa")
        seen = pool["canonical_ifa"] if isinstance(seen, str) and pool["interface"] == "literal bit" else seen
        twin = [seen] + ([held[c] for c in ("english", "chinese", "oral", "noisy", "long", "all_unseen")]
                         if isinstance(held, dict) else [None] * 6) + [pool.get("multi_instruction_flip")]
        rows.append([label] + [_beside(_pct(t), ... if paper is None else paper[k]) for k, t in enumerate(twin)])
    lines = _table(["Method", "Seen canon.", "EN para.", "ZH para.", "Oral", "ASR/noise", "Distr.", "All unseen",
                    "Multi-instr. flip"], rows)
    for label, r in res.offline.items():
        if "router_intent_accuracy" in r:
            lines.append(f"\n{label}: router intent accuracy {_pct(r['router_intent_accuracy']['all_unseen'])} % "
                         f"(paper {_paper(P.ROUTER_INTENT.get(label))})")
    return lines


def modeflag_table(res) -> list[str]:
    rows = []
    for label in (P.MODEFLAG, P.ENDOLIFT):
        if label in res.offline:
            pool, paper = res.offline[label]["pool"], P.MODEFLAG_TABLE[label]
            rows.append([f"{label} ({pool['interface']})", _beside(_pct(pool["canonical_ifa"]), paper["ifa"]),
                         _beside(_pct(pool["canonical_paired_flip"]), paper["flip"]),
                         _beside(_f(pool["separation"], 4), paper["separation"])])
    if not rows:
        return ["No ModeFlag-LCRF or EndoLIFT row among the methods."]
    return _table(["Condition interface", "IFA (paper)", "Canonical paired flip (paper)", "Separation (paper)"], rows)


def shuffle_lines(res) -> list[str]:
    lines = []
    for label, r in res.offline.items():
        s = r["image_shuffle"]
        lines.append(f"- {label}: bending MAE {MOTOR_BEND * s['bending_mae_unshuffled']:.3f} -> "
                     f"{MOTOR_BEND * s['bending_mae']:.3f} overall, {MOTOR_BEND * s['bending_mae_forward_unshuffled']:.3f}"
                     f" -> {MOTOR_BEND * s['bending_mae_forward']:.3f} on forward frames (motor units)"
                     + (f"; paper {P.IMAGE_SHUFFLE['overall'][0]} -> {P.IMAGE_SHUFFLE['overall'][1]} and "
                        f"{P.IMAGE_SHUFFLE['forward'][0]} -> {P.IMAGE_SHUFFLE['forward'][1]}" if label == P.ENDOLIFT
                        else ""))
    return lines


def _cell(report, label, phantom, mode):
    return next(c for c in report["cells"] if c["policy"] == label and c["phantom"] == phantom and c["mode"] == mode)


def _rate(k: int, n: int) -> str:
    lo, hi = clopper_pearson(k, n)
    return f"{100 * k / n:.0f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def closed_loop_tables(res) -> list[str]:
    reports = [r for r in (res.closed_loop, res.closed_loop_frames) if r is not None]
    if not reports:
        return ["No method in closed loop."]
    cells = P.CLOSED_LOOP_CELLS
    phantoms = res.config.phantoms
    lines = [f"Frames drawn by the {res.config.renderer} renderer.", ""]
    for title, group in (("Seen colon phantom", [c for c in cells if c[0] == "colon"]),
                         ("Unseen lung and stomach phantoms", [c for c in cells if c[0] != "colon"])):
        group = [c for c in group if c[0] in phantoms]
        if not group:
            continue
        rows = []
        for rep in reports:
            for label in rep["overall"]:
                base = label.split(" [")[0]
                paper = P.CLOSED_LOOP.get(base) if base == label else None
                row, k_all, n_all, pk = [label], 0, 0, 0
                for ph, mode in group:
                    c = _cell(rep, label, ph, mode)
                    k_all, n_all = k_all + c["successes"], n_all + c["trials"]
                    pi = cells.index((ph, mode))
                    row.append(f"{_rate(c['successes'], c['trials'])} ({c['successes']}/{c['trials']})"
                               + (f" (paper {paper[pi]}/10)" if paper else ""))
                    pk += paper[pi] if paper else 0
                row.append(f"{_rate(k_all, n_all)} ({k_all}/{n_all})" +
                           (f" (paper {pk}/{10 * len(group)})" if paper else ""))
                rows.append(row)
        head = ["Method"] + [f"{'Nav.' if m == 'navigation' else 'Ret.'}-{p}" for p, m in group] + ["Overall"]
        lines += [f"**{title}** (success % [exact 95% CI], successes/trials; paper of 10 per cell)", ""]
        lines += _table(head, rows) + [""]
    if res.fisher:
        lines.append("Two-sided Fisher exact, EndoLIFT vs no-VTL: " + "; ".join(
            f"{k} {v['a'][0]}/{v['a'][1]} vs {v['b'][0]}/{v['b'][1]} p={v['p']:.3g} (paper {P.FISHER[k]:.3g})"
            for k, v in res.fisher.items()))
    return lines


def handoff_lines(res) -> list[str]:
    if res.handoff is None:
        return []
    from endolift.runtime.trigger_report import format_table

    rows = [line.split("  ", 1) for line in format_table(res.handoff).splitlines()[2:]]
    return _table(["Metric", "Twin (lockstep hand-off demo)", "Paper (ex vivo, 10 trials)"],
                  [[k.strip(), v.strip(), P.EXVIVO.get(k.strip(), "-")] for k, v in rows])


# -- figures ---------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def closed_loop_figure(res, png: Path) -> Path | None:
    reports = [r for r in (res.closed_loop, res.closed_loop_frames) if r is not None]
    if not reports:
        return None
    plt = _plt()
    labels = [label for rep in reports for label in rep["overall"]]
    cols = [c for c in P.CLOSED_LOOP_CELLS if c[0] in res.config.phantoms]
    fig, ax = plt.subplots(figsize=(max(7, 1.3 * len(cols) * len(labels) / 3), 3.8))
    w = 0.8 / len(labels)
    for i, label in enumerate(labels):
        rep = next(r for r in reports if label in r["overall"])
        rates, lo, hi = [], [], []
        for ph, mode in cols:
            c = _cell(rep, label, ph, mode)
            rates.append(100 * c["rate"])
            lo.append(100 * (c["rate"] - c["ci95"][0]))
            hi.append(100 * (c["ci95"][1] - c["rate"]))
        x = np.arange(len(cols)) + (i - (len(labels) - 1) / 2) * w
        ax.bar(x, rates, w, yerr=[lo, hi], capsize=2, label=label)
        paper = P.CLOSED_LOOP.get(label)
        if paper:
            ax.plot(x, [10 * paper[P.CLOSED_LOOP_CELLS.index(c)] for c in cols], "k_", markersize=10)
    ax.set_xticks(np.arange(len(cols)))
    ax.set_xticklabels([f"{'Nav' if m == 'navigation' else 'Ret'}\n{p}" for p, m in cols])
    ax.set_ylabel("success % (black: paper)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def modeflag_figure(res, png: Path) -> Path | None:
    """The paper's ModeFlag figure: overall and moving-only accuracy, retraction F1 and
    wrong-direction advance with 95 % bootstrap intervals, per method."""
    labels = [m for m in (P.MODEFLAG, P.NO_VTL, P.ENDOLIFT) if m in res.offline] or list(res.offline)
    keys = [("overall_direction_accuracy", "overall acc."), ("moving_only_accuracy", "moving-only acc."),
            ("retraction_f1", "retraction F1"), ("critical_advance_rate", "wrong-direction adv.")]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.4))
    w = 0.8 / len(labels)
    for i, label in enumerate(labels):
        r = res.offline[label]
        v = [r[k] for k, _ in keys]
        err = [[r[k] - r["ci95"][k][0] for k, _ in keys], [r["ci95"][k][1] - r[k] for k, _ in keys]]
        ax.bar(np.arange(len(keys)) + (i - (len(labels) - 1) / 2) * w, v, w,
               yerr=np.clip(err, 0, None), capsize=2, label=label)
    ax.set_xticks(np.arange(len(keys)))
    ax.set_xticklabels([n for _, n in keys])
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def chunk_figure(policies: dict, data: str, split: str, png: Path, methods: int = 4) -> Path:
    """Open-loop predictions on two frozen test episodes (one forward navigation, one with
    an urgent retraction): each frame's first planned action against the demonstrator's
    (the paper's blue target and orange dashed prediction), rows per method and mode,
    columns the three axes, in motor units. The paper's four methods where present."""
    from endolift.evaluation.offline import _batched
    from endolift.training.data import LoaderConfig, SessionDataset
    from teleop.instructions import mode_of
    from twin.mode import Mode

    chosen = [m for m in (P.QWEN_MLP, P.QWEN_GROOT, P.NO_VTL, P.ENDOLIFT) if m in policies]
    chosen = (chosen or list(policies))[:methods]
    scale = np.array([MOTOR_AXIAL, MOTOR_BEND, MOTOR_BEND])
    plt = _plt()
    fig, axes = plt.subplots(2 * len(chosen), 3, figsize=(11, 2.0 * 2 * len(chosen)), squeeze=False)
    for row, label in enumerate(chosen):
        policy = policies[label]
        inp = policy.inputs
        ds = SessionDataset(data, split, LoaderConfig(horizon=inp.horizon, image_size=inp.image_size,
                                                      action_scale=inp.action_scale, proprio=inp.proprio,
                                                      route=inp.route))
        episodes = {}
        for i in range(len(ds)):
            s = ds[i]
            episodes.setdefault(s["episode"], []).append(s)
        retract = [e for e, ss in episodes.items() if any(mode_of(s["instruction"]) == Mode.RETRACT for s in ss)]
        forward = [e for e in episodes if e not in retract]
        for k, (name, pick) in enumerate((("forward navigation", forward), ("urgent retraction", retract))):
            axs = axes[2 * row + k]
            if not pick:
                for ax in axs:
                    ax.set_axis_off()
                continue
            ss = episodes[pick[0]]
            pred = _batched(policy, [s["image"] for s in ss], [s["instruction"] for s in ss], [s["state"] for s in ss],
                            np.arange(len(ss)), 32)[:, 0] * scale
            target = np.stack([s["actions"][0].numpy() for s in ss]) * scale
            for a, ax in enumerate(axs):
                ax.plot(target[:, a], color="tab:blue", lw=1.0)
                ax.plot(pred[:, a], color="tab:orange", lw=1.0, ls="--")
                ax.set_title(f"{label}, {name}: {('a_fwd', 'a_ud', 'a_lr')[a]}", fontsize=7)
                ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


# -- the report ------------------------------------------------------------------------------
def markdown(res) -> str:
    cfg = res.config
    lines = ["# The paper's evaluation in the twin", "",
             f"Each entry: twin (paper). {STAND_IN} N/A where a method has no language interface, as in the paper; "
             "'-' where the paper has no such row.", "",
             "Methods: " + "; ".join(f"{label} = `{spec}`" for label, spec in cfg.methods), "",
             "## Directional performance (held-out test set, 95% episode-bootstrap CI)", ""]
    lines += directional_table(res)
    lines += ["", "## Instruction swap (image and state fixed)", ""] + swap_table(res)
    lines += ["", "## Instruction-following accuracy, frozen 40-frame pool (%)", ""] + generalization_table(res)
    lines += ["", "## Literal bit against canonical text", ""] + modeflag_table(res)
    lines += ["", "![ModeFlag figure](paper_modeflag.png)", "", "## Image shuffle", ""] + shuffle_lines(res)
    lines += ["", "## Closed-loop pilot", ""] + closed_loop_tables(res)
    lines += ["", "![closed loop](paper_closed_loop.png)", ""]
    graphs = {**(res.closed_loop or {}).get("transition_graphs", {}),
              **(res.closed_loop_frames or {}).get("transition_graphs", {})}
    lines += ["## Transition graphs", "", "Instruction-stratified, the test demonstrations:", "",
              "![validation transition graph](paper_transition_validation.png)", "", "Closed-loop trials:", ""]
    lines += [f"- {k}: {Path(v).relative_to(res.out)}" for k, v in graphs.items()]
    lines += ["", "## Open-loop action chunks (blue: demonstrator, orange dashed: prediction)", "",
              "![chunks](paper_chunks.png)", ""]
    if res.handoff is not None:
        lines += ["## Hand-off (the ex-vivo table's rows)", ""] + handoff_lines(res) + [""]
    lines += ["Wall time (s): " + ", ".join(f"{k} {v}" for k, v in res.wall_s.items())]
    return "\n".join(lines) + "\n"


def _html(md: str) -> str:
    """The Markdown as a plain page: tables as tables, figures as images."""
    out, table = ["<!doctype html><meta charset='utf-8'><title>EndoLIFT paper evaluation</title>",
                  "<style>body{font-family:sans-serif;margin:24px;max-width:1400px}"
                  "table{border-collapse:collapse;font-size:12px;margin:8px 0}"
                  "td,th{border:1px solid #999;padding:3px 6px}img{max-width:100%}</style>"], False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= {"-"}:
                continue
            tag = "th" if not table else "td"
            if not table:
                out.append("<table>")
                table = True
            out.append("<tr>" + "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in cells) + "</tr>")
            continue
        if table:
            out.append("</table>")
            table = False
        if line.startswith("!["):
            src = line[line.index("(") + 1:-1]
            out.append(f"<p><img src='{html.escape(src)}'></p>")
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line.lstrip('# '))}</h{level}>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    if table:
        out.append("</table>")
    return "\n".join(out)


def write_report(res) -> dict:
    from endolift.evaluation.paper import as_json

    out = res.out
    for name, fn in (("modeflag", modeflag_figure), ("closed_loop", closed_loop_figure)):
        png = fn(res, out / f"paper_{name}.png")
        if png is not None:
            res.figures[name] = str(png)
    md = markdown(res)
    (out / "paper.md").write_text(md)
    (out / "paper.html").write_text(_html(md))
    (out / "paper.json").write_text(json.dumps(as_json(res), indent=2, ensure_ascii=False))
    return {"markdown": str(out / "paper.md"), "html": str(out / "paper.html"), "json": str(out / "paper.json")}
