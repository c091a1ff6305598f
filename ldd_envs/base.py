"""What every ldd environment offers, so rollouts, datasets and RL see them the same way.

An environment is a ``gymnasium.Env`` whose observation is a dict of the same fields a dataset of
that game has (symbol grids, step text), plus ``action_mask``; ``info`` carries ``won`` / ``lost``.
It also declares those dataset fields (``fields``), how an observation becomes one dataset step
(``step_values``), and the episode-level language (``episode_values``), so the rollout recorder
(``ldd_envs.rollouts``, run by ``ldd-data ingest rollouts``) needs no knowledge of the game.
Packages import downwards only: ``ldd_data`` (format, sources) <- ``ldd_envs`` (environments,
experts, rollouts: they write datasets with ``ldd_data``'s writer and read NetHack screens with
its parsers) <- ``ldd_train`` (models and RL, which play these environments).
"""
from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np


class LddEnv(gym.Env):
    """Base class. Subclasses set ``env_id``, ``fields`` and implement the gymnasium API."""

    env_id: str = ""
    #: ldd_data.FieldSpec list: the per-step fields of a dataset recorded from this environment
    fields: ClassVar[list] = []
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["ansi"]}

    def step_values(self, obs: dict[str, Any]) -> dict[str, Any]:
        """One dataset step from one observation: {field name: value} for the declared fields."""
        return {f.name: obs[f.name] for f in self.fields if f.name in obs}

    def episode_values(self) -> dict[str, Any]:
        """Episode-level language of the current episode: any of manual, task, goal, instruction."""
        return {}

    def _count_step(self, action) -> int:
        """What a ``step`` begins with (environments that keep ``_done`` and the step count ``t``):
        refuse a finished episode, count the step; the action as an int."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset()")
        self.t += 1
        return int(action)

    def render(self) -> str:  # text for humans
        raise NotImplementedError


class Policy:
    """Chooses actions. ``act`` gets the observation and the environment (experts read its full state)."""

    name = "policy"

    def reset(self, env: LddEnv, seed: int | None = None) -> None:
        pass

    def act(self, obs: dict[str, Any], env: LddEnv) -> int:
        raise NotImplementedError


class RandomPolicy(Policy):
    """Uniform over the valid actions (``obs['action_mask']``), seeded."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self, env: LddEnv, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, Any], env: LddEnv) -> int:
        mask = obs.get("action_mask")
        if mask is None:
            return int(self.rng.integers(env.action_space.n))
        valid = np.flatnonzero(mask)
        return int(valid[self.rng.integers(len(valid))])
