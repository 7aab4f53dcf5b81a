"""The twin's Gymnasium ids and their registration, apart from the environment
(`teleop.gym_env`) so that registering imports neither PyBullet nor the twin.

Gymnasium since 1.0 reads no package entry points, so for `gym.make("EndoLIFT/Colon-v0")`
to work with nothing imported first, the installed project puts one line in
site-packages (`endolift_twin_gym.pth`, written by setup.py) that runs `install_hook` at
interpreter start-up: a one-shot import hook that registers the ids as soon as gymnasium
has been imported. It imports nothing itself, and a process that never imports
gymnasium never runs it."""

from __future__ import annotations

import sys

MAX_EPISODE_STEPS = 1500            # 75 s at 20 Hz: the recorder's per-episode limit
PHANTOM_IDS = {"colon": "EndoLIFT/Colon-v0", "lung": "EndoLIFT/Lung-v0", "stomach": "EndoLIFT/Stomach-v0"}


def register_envs() -> None:
    """Register the three phantoms' environments (a custom lumen: any of them with
    `mesh=` and `centerline=`); ids already registered are left as they are."""
    import gymnasium as gym

    for phantom, env_id in PHANTOM_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="teleop.gym_env:EndoscopeEnv", kwargs={"phantom": phantom},
                         max_episode_steps=MAX_EPISODE_STEPS)


class _AfterGymnasium:
    """A meta-path finder that answers for `gymnasium` once: it hands back the spec the
    other finders give, with its loader's `exec_module` followed by `register_envs`."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util              # here, not at start-up

        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def exec_then_register(module):
                exec_module(module)
                register_envs()

            spec.loader.exec_module = exec_then_register
        return spec


def install_hook() -> None:
    """Register the environments when gymnasium is imported (now, if it already is)."""
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())
