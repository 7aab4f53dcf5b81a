"""DAgger (Ross, Gordon and Bagnell 2011): the twin's demonstrator corrects the policy
where the policy itself goes.

Round i rolls the current policy out through the real runtime and trigger supervisor
(navigation and triggered-retraction episodes of the closed-loop protocol, seeded),
with the DAgger paper's mixing: each step runs the demonstrator's action with
probability beta_i = beta0 * decay^(i-1), else the policy's. Every visited step is
labelled with the demonstrator's action from that exact state
(`twin.demonstrator.demonstrator_label`: a function of the state alone, so a replay
that restores the state gives the same label). With `label_memory` the labelling
demonstrator instead follows the rollout from its start, as it would when driving: it
feels the contact and remembers the path progress of the last steps, so where the
policy makes no progress the label is the demonstrator's back-off (a fresh one, with no
history, would label every stuck state "advance"). The other mode's label stays the
fresh demonstrator's (a switch starts its history anew). The round's sessions keep frames,
the executed source of each step and its label; the policy is then fine-tuned on the
demonstrations and all rounds so far (the trainer takes the labels as targets), and
the round's closed-loop result is measured (an evaluator the caller passes in).

    RUN/round_01/sessions/*.h5        one rollout each (replayable; source and label per step)
    RUN/round_01/rollouts.json        each rollout's outcome, with beta
    RUN/round_01/train/policy         the fine-tuned policy (the next round's)
    RUN/round_01/evaluation.json      the closed-loop result
    RUN/dagger.json, RUN/success_per_round.png

A killed run resumes: finished rounds are kept, an unfinished round's rollouts are
recorded again, its fine-tuning resumes from its last checkpoint."""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from endolift.errors import PolicyError
from endolift.runtime.episode import run_protocol_episode
from endolift.runtime.policy_runtime import LOCKSTEP, PolicyRuntime, RuntimeConfig
from endolift.runtime.worker_cache import WORKER
from endolift.supervisor.trigger_supervisor import SupervisorConfig, TriggerSupervisor
from endolift.training.trainer import SampleOptions, TrainConfig, train
from teleop.control_loop import ControlLoop
from teleop.devices.base import ControlContext, Device, DeviceOutput
from teleop.sessions.events import Source
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.supervision import MONITOR, SPEECH
from twin.demonstrator import Demonstrator, DemonstratorConfig, demonstrator_label
from twin.flags import option
from twin.processes import silence_stdout
from twin.protocol import TRIAL_LIMITS, EpisodeLimits, Task

Evaluator = Callable[[str, Path], dict]      # (policy folder, round folder) -> {"navigation": rate, ...}


@dataclass(frozen=True, kw_only=True)
class DaggerConfig(SampleOptions):
    """A DAgger run; the inherited `SampleOptions` are its fine-tuning's samples."""

    data: tuple[str, ...]                  # the demonstrations the policy was trained on (aggregated every round)
    out: str
    phantom: str = option("colon", "where to roll out (the seen domain, colon, by default)")
    phantom_seeds: tuple[int, ...] = (0,)   # rollout phantoms, cycled over the episodes
    rounds: int = option(3, "DAgger rounds")
    episodes_per_round: int = option(16, "rollouts per round, half of them triggered retractions")
    retract_fraction: float = 0.5
    beta0: float = option(0.5, "round 1's share of demonstrator steps (round 0 is the demonstrations: beta 1)")
    beta_decay: float = option(0.5, "beta_i = beta0 * decay^(i-1)")
    seed: int = option(0, "draws the rollouts; round i fine-tunes with seed + i")
    trigger_window: tuple[float, float] = (0.3, 0.7)
    limits: EpisodeLimits = TRIAL_LIMITS
    runtime: RuntimeConfig = field(default_factory=lambda: RuntimeConfig(inference=LOCKSTEP, lockstep_delay_steps=3))
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    demonstrator: DemonstratorConfig = DemonstratorConfig()
    finetune_steps: int = option(1000, "optimizer steps per round")
    batch_size: int = 32
    lr: float = option(1e-4, "fine-tuning learning rate")
    label_memory: bool = option(False, "the labelling demonstrator follows each rollout from its start (contact "
                                       "felt, recent progress remembered), so states where the policy is stuck "
                                       "get its back-off")
    workers: int = option(2, "rollout processes")
    renderer: str = option("gl", "the tip camera's rasteriser in the rollouts, whose frames the next round trains "
                                 "on: gl, as record's demonstrations, or pybullet (PyBullet's EGL plugin)",
                           choices=["gl", "pybullet"])
    motion: str = option("none", "physiological motion of the wall in every rollout (gl renderer; "
                                 "docs/twin.md#walls): each label comes from the phase the policy saw",
                         choices=["none", "breathing", "peristalsis", "all"])

    def __post_init__(self):
        super().__post_init__()       # the sample options, before any rollout
        if self.rounds < 1 or self.episodes_per_round < 1:
            raise PolicyError(f"--rounds and --episodes-per-round must be at least 1, got {self.rounds} and "
                              f"{self.episodes_per_round}")

    def beta(self, round_: int) -> float:
        return self.beta0 * self.beta_decay ** (round_ - 1)


@dataclass(frozen=True)
class Rollout:
    round: int
    number: int
    seed: int
    phantom_seed: int
    mode: Task
    trigger: str
    trigger_fraction: float


def plan_rollouts(cfg: DaggerConfig, round_: int) -> list[Rollout]:
    rng = np.random.default_rng([cfg.seed, round_])
    n_ret = int(round(cfg.retract_fraction * cfg.episodes_per_round))
    modes = [Task.RETRACTION] * n_ret + [Task.NAVIGATION] * (cfg.episodes_per_round - n_ret)
    return [Rollout(round_, k, int(rng.integers(2**31)), cfg.phantom_seeds[k % len(cfg.phantom_seeds)], mode,
                    str(rng.choice([MONITOR, SPEECH])), float(rng.uniform(*cfg.trigger_window)))
            for k, mode in enumerate(modes)]


class MixedControl(Device):
    """The policy's runtime and the demonstrator, mixed per step with probability beta;
    every step carries the demonstrator's labels (under the active mode and the other one)
    and the source that acted."""

    source = Source.POLICY

    def __init__(self, runtime: PolicyRuntime, beta: float, seed: int, demonstrator: DemonstratorConfig,
                 label_memory: bool = False):
        super().__init__(None)
        self.runtime, self.beta, self.demonstrator, self.label_memory = runtime, beta, demonstrator, label_memory
        self.rng = np.random.default_rng(seed)
        self._follower: Demonstrator | None = None     # label_memory: the demonstrator following this rollout
        self._follower_mode = None

    def connect(self) -> None:
        self.runtime.connect()
        super().connect()

    def disconnect(self) -> None:
        self.runtime.disconnect()
        super().disconnect()

    def start_episode(self, twin) -> None:
        self.runtime.start_episode(twin)
        if self.label_memory:
            self._follower, self._follower_mode = Demonstrator.for_twin(twin, self.demonstrator), None

    def _label(self, ctx: ControlContext) -> np.ndarray:
        if self._follower is None:
            return demonstrator_label(ctx.twin, ctx.obs, ctx.mode, self.demonstrator)
        if ctx.mode != self._follower_mode:       # as in a demonstration: a switch starts its history anew
            self._follower.reset()
            self._follower_mode = ctx.mode
        return self._follower.act(ctx.obs, ctx.mode)

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        out = self.runtime.get_action(ctx)        # the runtime plans on, whoever acts
        label = self._label(ctx)
        other = demonstrator_label(ctx.twin, ctx.obs, ctx.mode.other, self.demonstrator)
        if self.rng.random() < self.beta:
            return DeviceOutput(label, log=out.log, label=label, label_other=other, source=Source.DEMONSTRATOR)
        return DeviceOutput(out.action, out.events, log=out.log, label=label, label_other=other, source=Source.POLICY)


def _roll_out(args) -> dict:
    """One rollout into its own session file (a worker keeps its policy and twin between rollouts)."""
    cfg, policy_path, r, path, beta = args
    import torch

    from twin.calibration import default_config
    from twin.config import RenderMode, with_wall
    from twin.sim import Twin

    torch.set_num_threads(1)
    twin_cfg = with_wall(RenderMode(renderer=cfg.renderer).applied(default_config()), cfg.motion)
    twin = WORKER.twin((cfg.phantom, r.phantom_seed, cfg.motion, cfg.renderer),
                       lambda: Twin(cfg.phantom, twin_cfg, phantom_seed=r.phantom_seed))
    runtime = PolicyRuntime(WORKER.policy(policy_path), replace(cfg.runtime, seed=r.seed % 100000))
    with SessionWriter.create(path, SessionMeta.from_twin(twin, r.phantom_seed),
                              RecorderConfig(frames=True, labels=True)) as writer, \
            MixedControl(runtime, beta, r.seed, cfg.demonstrator, cfg.label_memory) as device:
        loop = ControlLoop(twin, device, writer=writer, supervisor=TriggerSupervisor(cfg.supervisor, seed=r.seed))
        res = run_protocol_episode(loop, r.seed, r.mode, r.trigger, r.trigger_fraction, cfg.limits,
                                   kind=f"dagger_{r.mode}")
    return {**asdict(r), "beta": beta, "success": res.success, "outcome": res.outcome.value, "steps": res.steps}


def _roll_out_round(cfg: DaggerConfig, round_: int, policy_path: str, folder: Path, progress: bool) -> list[dict]:
    sessions = folder / "sessions"
    if sessions.exists():                 # an interrupted round: its rollouts are recorded again
        shutil.rmtree(sessions)
    sessions.mkdir(parents=True)
    plans = sorted(plan_rollouts(cfg, round_), key=lambda r: (r.phantom_seed, r.number))   # fewer twin builds
    jobs = [(cfg, policy_path, r, str(sessions / f"round{round_:02d}_{r.number:03d}_ph{r.phantom_seed}.h5"),
             cfg.beta(round_)) for r in plans]
    bar = dict(total=len(jobs), desc=f"DAgger round {round_} rollouts", unit="episode", disable=not progress)
    if cfg.workers == 1:
        try:
            results = [_roll_out(j) for j in tqdm(jobs, **bar)]
        finally:                          # this process goes on: let go of the twin
            WORKER.clear()
    else:
        # not mp.Pool: its daemonic workers cannot start a twin's render process (a moving wall)
        with ProcessPoolExecutor(min(cfg.workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                 initializer=silence_stdout) as ex:
            results = [f.result() for f in tqdm(as_completed([ex.submit(_roll_out, j) for j in jobs]), **bar)]
    return sorted(results, key=lambda r: r["number"])


def run_dagger(cfg: DaggerConfig, init: str, evaluate: Evaluator | None = None, progress: bool = True) -> dict:
    """Run (or resume) the rounds; returns the summary written to RUN/dagger.json."""
    from endolift.policy.checkpoint import load_policy_model

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if not Path(init).exists():
        raise PolicyError(f"--init {init} does not exist")
    summary_path = out / "dagger.json"
    rounds = []
    policy = str(init)
    if evaluate is not None:                # round 0: the policy trained on the demonstrations alone
        zero = out / "round_00"
        if not (zero / "evaluation.json").exists():
            zero.mkdir(parents=True, exist_ok=True)
            (zero / "evaluation.json").write_text(json.dumps(evaluate(policy, zero)))
        rounds.append({"round": 0, "beta": 1.0, "policy": policy,
                       "evaluation": json.loads((zero / "evaluation.json").read_text())})
    for i in range(1, cfg.rounds + 1):
        folder = out / f"round_{i:02d}"
        done = folder / "done.json"
        if done.exists():
            info = json.loads(done.read_text())
            rounds.append(info)
            policy = info["policy"]
            continue
        folder.mkdir(parents=True, exist_ok=True)
        rollouts_json = folder / "rollouts.json"
        if not rollouts_json.exists():
            results = _roll_out_round(cfg, i, policy, folder, progress)
            rollouts_json.write_text(json.dumps(results, indent=2))
        results = json.loads(rollouts_json.read_text())
        data = tuple(cfg.data) + tuple(str(out / f"round_{k:02d}" / "sessions") for k in range(1, i + 1))
        model_cfg = load_policy_model(policy)[0].cfg
        tcfg = TrainConfig(data=data, out=str(folder / "train"), steps=cfg.finetune_steps,
                           batch_size=cfg.batch_size, lr=cfg.lr, warmup_steps=50, seed=cfg.seed + i,
                           val_every=max(cfg.finetune_steps // 4, 1), ckpt_every=max(cfg.finetune_steps // 4, 1),
                           **cfg.sample_options())
        new_policy = str(train(model_cfg, tcfg, init=policy, progress=progress,
                               command=f"dagger round {i} of {cfg.out}"))
        evaluation = evaluate(new_policy, folder) if evaluate is not None else None
        info = {"round": i, "beta": cfg.beta(i), "policy": new_policy, "rollouts": len(results),
                "rollout_success": sum(r["success"] for r in results) / len(results),
                "rollout_steps": sum(r["steps"] for r in results), "evaluation": evaluation}
        done.write_text(json.dumps(info, indent=2))
        rounds.append(info)
        policy = new_policy
    summary = {"config": json.loads(json.dumps(asdict(cfg), default=str)), "init": str(init), "rounds": rounds,
               "policy": policy}
    summary_path.write_text(json.dumps(summary, indent=2))
    if any(r.get("evaluation") for r in rounds):
        summary["plot"] = str(success_plot(rounds, out / "success_per_round.png"))
    return summary


def success_curves(rounds: list[dict]) -> dict[str, tuple[list[int], list[float]]]:
    """Per evaluation cell (e.g. navigation-colon): the rounds and their success in %."""
    cells = sorted({k for r in rounds if r.get("evaluation") for k in r["evaluation"] if k != "wall_s"})
    return {key: ([r["round"] for r in rounds if key in (r.get("evaluation") or {})],
                  [100 * r["evaluation"][key] for r in rounds if key in (r.get("evaluation") or {})])
            for key in cells}


def success_plot(rounds: list[dict], png: Path) -> Path:
    """Closed-loop success per round, one line per cell of the evaluation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for key, (xs, ys) in success_curves(rounds).items():
        ax.plot(xs, ys, "o-", label=key)
    ax.set_xlabel("DAgger round (0: the demonstrations only)")
    ax.set_ylabel("closed-loop success (%)")
    ax.set_ylim(-5, 105)
    ax.set_xticks(sorted({r["round"] for r in rounds}))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png
