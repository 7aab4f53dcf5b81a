"""What a rollout worker process keeps between its episodes: the policies it has loaded
and the twin it last ran in. Loading a checkpoint takes about a second and building a
twin several; the closed-loop evaluation and DAgger's rollouts run many episodes per
worker, ordered so that the twin rarely changes."""

from __future__ import annotations

from typing import Callable, Hashable


class WorkerCache:
    def __init__(self):
        self._policies: dict = {}
        self._twin = None
        self._twin_key: Hashable = None

    def policy(self, spec: str):
        """The policy of `spec` (`endolift.policies.load_policy`: a folder, module:Class)."""
        from endolift.policies import load_policy

        if spec not in self._policies:
            self._policies[spec] = load_policy(spec)
        return self._policies[spec]

    def twin(self, key: Hashable, build: Callable[[], object]):
        """The twin built for `key` (phantom, seed, camera: whatever tells twins apart);
        another key closes the cached twin and builds its own."""
        if self._twin is None or self._twin_key != key:
            self.close_twin()
            self._twin, self._twin_key = build(), key
        return self._twin

    def close_twin(self) -> None:
        if self._twin is not None:
            self._twin.close()
            self._twin, self._twin_key = None, None

    def clear(self) -> None:
        """Let go of everything (the process goes on without rollouts)."""
        self.close_twin()
        self._policies.clear()


WORKER = WorkerCache()       # one per process: spawned workers each import their own
