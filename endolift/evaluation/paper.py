"""`endolift-twin paper`: the paper's evaluation ("Results") regenerated in the twin for
every method given, each number beside the paper's (`paper_values`).

1. Test data: `data`, or demonstrations recorded now in a colon phantom no policy trained
   on (procedural seed `test_phantom_seed`; the recipes train on seeds 0-3).
2. Offline (`eval offline` on it, every method): directional performance, the instruction
   swap, the instruction generalization on the frozen 40-frame pool, the ModeFlag figure,
   router intent accuracy, image shuffle; the open-loop chunk figure on one frozen
   navigation and one retraction episode.
3. Closed loop (`eval closed-loop`, the same starts for all): colon seen, lung and stomach
   unseen, exact CIs, Fisher exact tests of EndoLIFT against no-VTL, transition graphs;
   the methods named in `ablate_frames` again with uniform grey frames.
4. The hand-off table of one method (the ex-vivo table's rows) in lockstep.

Writes paper.json, paper.md, paper.html and the PNGs (`paper_report`) to the output folder.
The baselines are stand-ins with the papers' designs at CPU sizes from random init, not
their pretrained representations: the report says so beside their numbers."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from endolift.errors import PolicyError
from endolift.evaluation import paper_values as P
from endolift.evaluation.closed_loop import ClosedLoopConfig, run_closed_loop
from endolift.evaluation.offline import EvalConfig, evaluate
from endolift.stats import fisher_exact
from twin.flags import option

NOT_IN_CLOSED_LOOP = (P.KEYWORD, P.TFIDF, P.MODEFLAG)   # the paper's closed-loop tables have no row for them
CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
ROUTE_CUE = "EndoLIFT + route cue"           # the shipped policy, beside the paper's rows
# the shipped methods, label -> folder under endolift/checkpoints (made by the scripts their model cards name)
SHIPPED_METHODS = ((P.DINO, "baseline-dino-mlp"), (P.QWEN_MLP, "baseline-qwen-mlp"),
                   (P.QWEN_GROOT, "baseline-qwen-groot"), (P.NO_VTL, "endolift-cpu-paper-inputs-no-vtl"),
                   (P.MODEFLAG, "endolift-cpu-paper-inputs-modeflag"), (P.ENDOLIFT, "endolift-cpu-paper-inputs"),
                   (ROUTE_CUE, "endolift-cpu-dagger"))


def shipped_methods() -> tuple[list[tuple[str, str]], list[str]]:
    """(label, spec) of every shipped method, the routers in front of the paper-input EndoLIFT;
    and the labels whose checkpoint is not in this checkout."""
    found, missing = [], []
    for label, name in SHIPPED_METHODS:
        (found if (CHECKPOINTS / name).is_dir() else missing).append((label, str(CHECKPOINTS / name)))
    endolift = dict(found).get(P.ENDOLIFT)
    if endolift is not None:
        found[-1:-1] = [(P.KEYWORD, f"endolift.baselines.routers:KeywordRouter={endolift}"),
                        (P.TFIDF, f"endolift.baselines.routers:TfidfRouter={endolift}")]
    return found, [label for label, _ in missing]


@dataclass(frozen=True)
class PaperConfig:
    methods: tuple[tuple[str, str], ...]          # (label, `load_policy` spec); a label of paper_values is its row
    data: str | None = None                       # test sessions (their `eval.split`); None: record them
    test_episodes: int = option(4, "demonstrations recorded for the offline figures when --data is not given")
    test_phantom_seed: int = option(4, "colon phantom of the recorded test demonstrations (the recipes train on 0-3)")
    trials: int = option(10, "closed-loop trials per phantom and mode")
    seed: int = option(0, "closed-loop starts and triggers")
    phantoms: tuple[str, ...] = ("colon", "lung", "stomach")
    workers: int = option(2, "closed-loop trial processes")
    renderer: str = option("gl", "the closed loop's rasteriser (pybullet: the README's table)", choices=["gl", "pybullet"])
    ablate_frames: tuple[str, ...] = ()           # methods also run in closed loop with grey frames
    handoff: str | None = None                    # the method of the hand-off table (None: none)
    eval: EvalConfig = EvalConfig()

    def __post_init__(self):
        labels = [m[0] for m in self.methods]
        if not labels or len(set(labels)) != len(labels):
            raise PolicyError(f"--method labels must be given and distinct, got {labels}")
        for name in (*self.ablate_frames, *([self.handoff] if self.handoff else [])):
            if name not in labels:
                raise PolicyError(f"{name!r} is not one of the methods ({', '.join(labels)})")


@dataclass
class PaperResult:
    config: PaperConfig
    out: Path
    offline: dict[str, dict] = field(default_factory=dict)
    closed_loop: dict | None = None
    closed_loop_frames: dict | None = None
    fisher: dict = field(default_factory=dict)
    handoff: dict | None = None
    figures: dict[str, str] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)


def _test_data(cfg: PaperConfig, out: Path, progress: bool) -> tuple[str, str]:
    """(folder, split) of the offline figures."""
    if cfg.data is not None:
        return cfg.data, cfg.eval.split
    from teleop.recording import RecordConfig, record

    folder = out / "test-data"
    if not (folder / f"colon_seed{cfg.test_phantom_seed}_summary.json").is_file():
        record(RecordConfig(phantom="colon", phantom_seed=cfg.test_phantom_seed, seed=cfg.test_phantom_seed,
                            episodes=cfg.test_episodes, workers=cfg.workers), folder, progress=progress)
    return str(folder), "all"


def _fisher(cells: list[dict], a: str, b: str) -> dict:
    """EndoLIFT (a) against no-VTL (b): the paper's four tests."""
    def count(label, phantoms, mode=None):
        rs = [c for c in cells if c["policy"] == label and c["phantom"] in phantoms and (mode is None or c["mode"] == mode)]
        return sum(c["successes"] for c in rs), sum(c["trials"] for c in rs)

    out = {}
    for name, phantoms, mode in (("colon retraction", ("colon",), "retraction"), ("colon overall", ("colon",), None),
                                 ("unseen retraction", ("lung", "stomach"), "retraction"),
                                 ("unseen overall", ("lung", "stomach"), None)):
        (ka, na), (kb, nb) = count(a, phantoms, mode), count(b, phantoms, mode)
        if na and nb:
            out[name] = {"a": [ka, na], "b": [kb, nb], "p": fisher_exact(ka, na, kb, nb)}
    return out


def run_paper(cfg: PaperConfig, out_dir: str | Path, progress: bool = True) -> PaperResult:
    from endolift.evaluation.paper_report import chunk_figure, write_report
    from endolift.policies import load_policy

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = PaperResult(cfg, out)
    policies = {label: load_policy(spec) for label, spec in cfg.methods}     # a bad spec fails before any work
    t0 = time.perf_counter()
    data, split = _test_data(cfg, out, progress)
    res.wall_s["test_data"] = round(time.perf_counter() - t0, 1)

    t0 = time.perf_counter()
    ecfg = replace(cfg.eval, split=split, heldout_sets="paper")     # the paper's 44 commands
    for label, policy in tqdm(policies.items(), desc="offline evaluation", unit="method", disable=not progress):
        res.offline[label] = evaluate(policy, data, ecfg)
    res.figures["chunks"] = str(chunk_figure(policies, data, split, out / "paper_chunks.png"))
    from endolift.evaluation.transition_graph import graph_figure, instruction_counts
    from endolift.training.data import find_sessions

    res.figures["validation_graph"] = str(graph_figure(instruction_counts(find_sessions(data)),
                                                       out / "paper_transition_validation.png",
                                                       title="test demonstrations by instruction"))
    res.wall_s["offline"] = round(time.perf_counter() - t0, 1)

    t0 = time.perf_counter()
    acting = {label: spec for label, spec in cfg.methods if label not in NOT_IN_CLOSED_LOOP}
    cl = ClosedLoopConfig(phantoms=cfg.phantoms, trials=cfg.trials, seed=cfg.seed, workers=cfg.workers,
                          renderer=cfg.renderer)
    if acting:
        res.closed_loop = run_closed_loop(cl, acting, out / "closed_loop", progress=progress)
        if P.ENDOLIFT in acting and P.NO_VTL in acting:
            res.fisher = _fisher(res.closed_loop["cells"], P.ENDOLIFT, P.NO_VTL)
    if cfg.ablate_frames:
        blind = {label: dict(cfg.methods)[label] for label in cfg.ablate_frames}
        res.closed_loop_frames = run_closed_loop(replace(cl, ablate=(("frames",),)), blind,
                                                 out / "closed_loop_frames", progress=progress)
    res.wall_s["closed_loop"] = round(time.perf_counter() - t0, 1)

    if cfg.handoff is not None:
        from endolift.runtime.handoff import HandoffConfig, run_handoff

        t0 = time.perf_counter()
        folder = out / "handoff"
        if (folder / "handoff.h5").exists():
            (folder / "handoff.h5").unlink()          # this run's own output folder: regenerated
        res.handoff = run_handoff(HandoffConfig(realtime=False), policies[cfg.handoff], folder)
        res.wall_s["handoff"] = round(time.perf_counter() - t0, 1)
    write_report(res)
    return res


def as_json(res: PaperResult) -> dict:
    return json.loads(json.dumps({
        "config": {"methods": [list(m) for m in res.config.methods], "trials": res.config.trials,
                   "seed": res.config.seed, "phantoms": list(res.config.phantoms),
                   "ablate_frames": list(res.config.ablate_frames), "handoff": res.config.handoff},
        "offline": res.offline, "closed_loop": res.closed_loop, "closed_loop_frames": res.closed_loop_frames,
        "fisher": res.fisher, "handoff": res.handoff, "figures": res.figures, "wall_s": res.wall_s},
        default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o)))
