"""The twin as a Gymnasium environment, for code written against that API:

    import gymnasium as gym
    env = gym.make("EndoLIFT/Colon-v0", frame_px=224)
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

One episode follows the project's one episode protocol (`twin.protocol`): forward
navigation ends (terminated) when the tip is in a target region, unless a trigger is
still to come; urgent retraction when the tip is back at the start (after it went deeper,
back in the start region's extent along the lumen); a tip that stays stuck (no progress
along the lumen over 2 s of commanded motion, for 1 s) ends it as a failure. The
outcome is `info["outcome"]` (`twin.protocol.Outcome`), `info["success"]` whether it was
one.
The registered environments truncate at 1500 steps (75 s). The instruction is set at
reset (`options={"instruction": ...}`), switched mid-episode with `set_instruction`
(through a vector env: `envs.call("set_instruction", ...)`), or by the environment
itself at a fraction of the way to the target (`options={"trigger_fraction": 0.5}`: the
bidirectional task of a triggered retraction: the switch comes there or at a target,
whichever first). The text is in `info["instruction"]`,
its axial mode in the observation.

Observation (`Dict`): `rgb` the tip frame [frame_px, frame_px, 3] uint8 (480 is the
camera's own size, others are resized with area averaging), `motors` M1-M4 (motor
units), `depth_mm`, `bend_deg` (ud, lr), `contact_force_n`, `mode` (0 forward
navigation, 1 urgent retraction). Action (`Box`): `[a_fwd, a_ud, a_lr]` motor units per
20 Hz step within the motors' limits, a_fwd < 0 advances. `render()` (`rgb_array`) is
the tip view beside the outside view of the scope in the phantom."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from teleop.gym_registration import register_envs
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION, mode_of
from twin.mode import Mode
from twin.policy_frame import policy_frame
from twin.protocol import EpisodeJudge, EpisodeLimits, Outcome, Task


# the protocol's end conditions with no time limit of their own (the registered ids truncate
# at 1500 steps) and a stuck tip ending the episode after 1 s: the demonstrator's own
# back-offs are flagged stuck for at most 6 steps in a row on colon seeds 1-4
GYM_LIMITS = EpisodeLimits(nav_max_s=None, trigger_max_s=None, retract_max_s=None, stuck_end_s=1.0)


@dataclass(frozen=True)
class EpisodeConfig:
    """How an episode is scored, and its limits (`twin.protocol`)."""

    success: float = 1.0            # reward: target reached (navigation) or back at the start (retraction)
    stuck: float = -1.0             # reward when the episode ends stuck
    progress_per_mm: float = 0.0    # reward per mm along the lumen in the instruction's direction (0: sparse)
    limits: EpisodeLimits = GYM_LIMITS


class EndoscopeEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, phantom: str = "colon", *, mesh: str | None = None, centerline: str | None = None,
                 units: str = "mm", phantom_seed: int = 0, frame_px: int = 480,
                 episode: EpisodeConfig = EpisodeConfig(), render_mode: str | None = None, twin_config=None):
        """`mesh` and `centerline`: a user's lumen (OBJ/STL/PLY and CSV/JSON, in `units`)
        instead of the procedural `phantom`. `twin_config`: a `twin.config.TwinConfig`
        (default: the nominal twin, or the calibration in force)."""
        from twin.phantoms import build_phantom, load_custom
        from twin.sim import Twin

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if frame_px < 16:
            raise ValueError(f"frame_px must be at least 16, got {frame_px}")
        self.render_mode, self.frame_px, self.episode_cfg = render_mode, int(frame_px), episode
        lumen = load_custom(mesh, centerline, units=units) if mesh is not None else build_phantom(phantom, phantom_seed)
        self.twin = Twin(lumen, twin_config)
        sc = self.twin.cfg.scope
        lim = np.asarray(sc.max_step_units, dtype=np.float32)
        self.action_space = spaces.Box(-lim, lim, dtype=np.float32)
        d = np.asarray(self.twin.depth_range_m) * 1e3 / sc.mm_per_unit      # feeder travel in motor units
        lr, ud = sc.bend_limit_lr_deg / sc.deg_per_unit, sc.bend_limit_ud_deg / sc.deg_per_unit
        m_lo, m_hi = np.array([-d[1], d[0], -lr, -ud]), np.array([-d[0], d[1], lr, ud])   # M1 = -M2 = -depth
        travel_mm = np.asarray(self.twin.depth_range_m) * 1e3 + (-5.0, 5.0)   # the achieved depth overshoots a little
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (self.frame_px, self.frame_px, 3), np.uint8),
            "motors": spaces.Box(m_lo, m_hi, dtype=np.float64),
            "depth_mm": spaces.Box(travel_mm[:1], travel_mm[1:], dtype=np.float64),
            "bend_deg": spaces.Box(-360.0, 360.0, (2,), np.float64),
            "contact_force_n": spaces.Box(0.0, np.inf, (1,), np.float64),
            "mode": spaces.Discrete(2),
        })
        self._outside = None
        self._demonstrator = None

    # -- the two helpers reset and step share ---------------------------------------------------
    def _observation(self):
        o = self.twin_obs
        rgb = policy_frame(o.rgb, self.frame_px)
        return {"rgb": rgb, "motors": np.asarray(o.motors, np.float64),
                "depth_mm": np.array([o.depth_mm]), "bend_deg": np.asarray(o.bend_deg, np.float64),
                "contact_force_n": np.array([max(o.contact_force_n, 0.0)]),
                "mode": int(self.mode == Mode.RETRACT)}

    def _info(self) -> dict:
        o, j = self.twin_obs, self._judge
        st = j.status
        return {"instruction": self.instruction, "target": int(o.target), "time_s": o.time_s,
                "path_mm": st.path_s_mm, "at_target": st.at_target, "retracted": st.retracted,
                "stuck_steps": j.stuck_steps, "wrong_direction_steps": st.wrong_direction_steps,
                "tip_pos_m": o.tip_pos_m.copy(), "switched_at_step": self._switched_at,
                "outcome": None if j.outcome is None else j.outcome.value,
                "success": j.outcome is not None and j.outcome.success}

    # -- Gymnasium --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """`options`: `instruction` (default forward navigation), `trigger_fraction` (switch
        to urgent retraction at this fraction of the way to the target), and the twin's
        own reset options (`target`, `depth_mm`, `bend_deg`)."""
        super().reset(seed=seed)
        opts = dict(options or {})
        instruction = opts.pop("instruction", FORWARD_NAVIGATION)
        trigger = opts.pop("trigger_fraction", None)
        if trigger is not None and not 0.0 <= float(trigger) <= 1.0:
            raise ValueError(f"trigger_fraction must be in [0, 1], got {trigger}")
        # a reset without a seed continues the environment's own random stream
        twin_seed = seed if seed is not None else int(self.np_random.integers(2**31))
        self.twin_obs = self.twin.reset(seed=twin_seed, options=opts)
        self.instruction, self.mode = instruction, mode_of(instruction)
        self._switched_at = None
        if self._demonstrator is not None:
            self._demonstrator.reset()
        task = Task.RETRACTION if trigger is not None else Task.NAVIGATION
        self._judge = EpisodeJudge(self.twin.phantom, task, self.twin_obs,
                                   trigger_fraction=None if trigger is None else float(trigger),
                                   limits=self.episode_cfg.limits, hz=self.twin.cfg.physics.control_hz,
                                   task_cfg=self.twin.cfg.task, start_mode=self.mode)
        self._last_s = self._judge.status.path_s_mm
        return self._observation(), self._info()

    def set_instruction(self, instruction: str) -> None:
        """Switch the instruction now: the next step is judged (reward, termination) under it."""
        mode = mode_of(instruction)
        if mode != self.mode:
            self._switched_at = int(self.twin_obs.step)
            if self._demonstrator is not None:
                self._demonstrator.reset()
        self.instruction, self.mode = instruction, mode

    def demonstrator_action(self) -> np.ndarray:
        """What the demonstrator (the scripted driver, which knows the centerline) would do
        now under the current instruction: a policy for rollouts, or labels for DAgger."""
        if self._demonstrator is None:
            from twin.demonstrator import Demonstrator

            self._demonstrator = Demonstrator.for_twin(self.twin)
        return self._demonstrator.act(self.twin_obs, self.mode).astype(np.float32)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        self.twin_obs = self.twin.step(a)
        verdict = self._judge.update(self.twin_obs, self.mode)
        cfg = self.episode_cfg
        sign = 1.0 if self.mode == Mode.ADVANCE else -1.0
        reward = cfg.progress_per_mm * sign * (verdict.status.path_s_mm - self._last_s)
        self._last_s = verdict.status.path_s_mm
        if verdict.done:
            reward += cfg.success if verdict.outcome.success else (cfg.stuck if verdict.outcome is Outcome.STUCK
                                                                  else 0.0)
        elif verdict.trigger:
            self.set_instruction(URGENT_RETRACTION)       # the next step is under retraction
        return self._observation(), float(reward), verdict.done, False, self._info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from twin.outside_view import OutsideView

        if self._outside is None:
            self._outside = OutsideView(self.twin.phantom, self.twin.cfg.camera.height_px)
        tip = self.twin_obs.rgb
        outside = self._outside.draw(self.twin.link_positions())[..., ::-1]
        return np.hstack([tip, outside])

    def close(self) -> None:
        if getattr(self, "twin", None) is not None:
            self.twin.close()
            self.twin = None


# where the start-up hook is not installed (a checkout on PYTHONPATH), importing this
# module, or naming it in the id ("teleop.gym_env:EndoLIFT/Colon-v0"), registers them
register_envs()
