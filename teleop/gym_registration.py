"""The twin's Gymnasium ids and their registration, apart from the environment
(`teleop.gym_env`) so that registering imports neither PyBullet nor the twin.

Gymnasium since 1.0 reads no package entry points, so for `gym.make("EndoLIFT/Colon-v0")`
to work with nothing imported first, the installed project puts one line in
site-packages (`endolift_twin_gym.pth`, written by setup.py) that installs a one-shot
import hook at interpreter start-up; when gymnasium is first imported it answers with
`gymnasium_spec`, which registers the ids right after gymnasium has run. Until then
nothing of ours is imported: pytest warns about a plugin's package imported before it
(our replay plugin is in `teleop`), and a process that never imports gymnasium pays
nothing."""

from __future__ import annotations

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


def gymnasium_spec():
    """The start-up hook's answer when gymnasium is first imported: the spec the other
    finders give, its loader's `exec_module` followed by `register_envs`."""
    import importlib.util

    spec = importlib.util.find_spec("gymnasium")
    if spec is not None and spec.loader is not None:
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            register_envs()

        spec.loader.exec_module = exec_then_register
    return spec
