"""One ApproachCut-v0 episode per reset on a vine drawn from a range of vine seeds.

A policy trained on one vine learns that vine; :class:`ManyVines` draws the vine of each episode (and
the episode's reset seed) from its own ``np_random``, so a training run over ``vine_seeds`` and an
evaluation over held-out ones are each reproducible from one seed. Each vine's environment is built on
first use and kept (building a world and planning its cuts takes a few seconds). A vine without a
plannable cut (:class:`~vinebench.envs.approach_cut.NoPlannableCut`) is left out, and the draw repeated.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from vinebench.envs.approach_cut import ApproachCutEnv, NoPlannableCut

#: Reset seeds handed to a vine's environment are drawn below this bound.
_RESET_SEED_BOUND = 2**31


class ManyVines(gym.Env):
    """ApproachCut-v0 over the small generated vines of ``vine_seeds``; ``env_kwargs`` go to every
    :class:`~vinebench.envs.approach_cut.ApproachCutEnv` (``vine_seed`` is set per vine). ``info`` gains
    ``vine_seed``."""

    metadata = ApproachCutEnv.metadata

    def __init__(self, vine_seeds: range | list[int], env_kwargs: dict[str, Any] | None = None) -> None:
        self.vine_seeds = [int(s) for s in vine_seeds]
        if not self.vine_seeds:
            raise ValueError("vine_seeds: give at least one vine seed")
        self.env_kwargs = {k: v for k, v in (env_kwargs or {}).items() if k not in ("vine", "vine_seed")}
        self._envs: dict[int, ApproachCutEnv] = {}
        #: vine seeds left out: no ground-truth cut of theirs can be planned
        self.unplannable: set[int] = set()
        first = next((e for e in map(self.env_of, self.vine_seeds) if e is not None), None)
        if first is None:
            raise NoPlannableCut(f"vine seeds {self.vine_seeds[0]}..{self.vine_seeds[-1]}: no vine has a plannable "
                                 "cut; choose other vines")
        self.observation_space, self.action_space = first.observation_space, first.action_space
        self.render_mode = first.render_mode
        self.current: ApproachCutEnv = first
        self.vine_seed = self.vine_seeds[0]

    def env_of(self, vine_seed: int) -> ApproachCutEnv | None:
        """The environment of one vine (built on first use); None for a vine without a plannable cut."""
        if vine_seed not in self._envs and vine_seed not in self.unplannable:
            try:
                self._envs[vine_seed] = ApproachCutEnv(vine_seed=vine_seed, **self.env_kwargs)
            except NoPlannableCut:
                self.unplannable.add(vine_seed)
        return self._envs.get(vine_seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        env = None
        while env is None:  # at least the first vine has a plannable cut
            self.vine_seed = self.vine_seeds[int(self.np_random.integers(len(self.vine_seeds)))]
            env = self.env_of(self.vine_seed)
        self.current = env
        obs, info = self.current.reset(seed=int(self.np_random.integers(_RESET_SEED_BOUND)), options=options)
        return obs, {**info, "vine_seed": self.vine_seed}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.current.step(action)
        return obs, reward, terminated, truncated, {**info, "vine_seed": self.vine_seed}

    def render(self):
        return self.current.render()

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
