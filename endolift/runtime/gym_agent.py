"""Any policy of the one interface as an agent in the Gymnasium environment
(`teleop.gym_env`), for code that runs its own `env.step` loop:

    env = gym.make("EndoLIFT/Colon-v0", frame_px=64)
    agent = GymAgent(load_policy("examples.route_follower:RouteFollower"))
    obs, info = env.reset(seed=0)
    agent.reset()
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent.act(env, obs, info))

Receding horizon as the runtime's (`policy_runtime`): a chunk from the newest frame, at most
`execute_steps` of its actions, then a new one; an instruction switch replans at once.
Inference is inline (the loop waits for it) and the same motor limits apply; the runtime's
standby chunk, safety clamp and asynchronous inference are the control loop's, not this."""

from __future__ import annotations

import numpy as np

from endolift.policy.proprio import proprio_vector


class GymAgent:
    def __init__(self, policy, execute_steps: int = 8, seed: int = 0,
                 motor_limits: tuple[float, float, float] = (60.0, 150.0, 150.0)):
        self.policy, self.execute_steps, self.seed = policy, execute_steps, seed
        self.limits = np.asarray(motor_limits, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self._chunk, self._used, self._instruction, self._step = None, 0, None, 0
        self._prev = np.zeros(3)

    def act(self, env, obs: dict, info: dict) -> np.ndarray:
        if info["instruction"] != self._instruction or self._chunk is None or self._used >= self.execute_steps:
            self._chunk, self._used, self._instruction = self._plan(env, obs, info), 0, info["instruction"]
        action = np.clip(self._chunk[self._used], -self.limits, self.limits)
        self._used += 1
        self._step += 1
        self._prev = action
        return action.astype(np.float32)

    def _plan(self, env, obs, info) -> np.ndarray:
        inputs, extra = self.policy.inputs, {}
        if inputs.proprio:
            extra["proprio"] = proprio_vector(obs["depth_mm"][0], obs["bend_deg"], obs["motors"])
        if inputs.route:
            from twin.route import route_cue

            twin = env.unwrapped.twin
            o = env.unwrapped.twin_obs
            extra["route"] = route_cue(twin.paths[info["target"]], o.tip_rest_m, o.tip_quat_xyzw)
        return self.policy.predict(obs["rgb"], info["instruction"], self._prev, seed=self.seed + self._step,
                                   **extra).motor
