"""ALFWorld: the TextWorld ALFWorld games as an RL environment (``alfworld-v0``; the ``ldd[alfworld]`` extra).

Each episode plays one game file (``game.tw-pddl``) in the real TextWorld environment, built exactly
as ``ldd-data record alfworld`` builds it (the recorder's own ``_make_env``: alfworld's demangler,
infos and handcoded-expert wrappers), so a recorded trace is a demonstration of this environment:
replaying its commands from the same reset gives the same observations (tests/envs/test_alfworld_env.py).

Actions: the admissible commands. At every step TextWorld lists the commands the game accepts
there (``admissible``, in TextWorld's order); action ``i`` is the ``i``-th of them. The list changes
from step to step, so the action space is ``Discrete(max_commands)`` (64 by default) and
``action_mask`` marks the first ``len(admissible)`` slots; a step with more commands than that offers
only the first ``max_commands`` (logged once). A policy scores commands through the observation:
the ``admissible`` text it reads holds the command of every slot in slot order (see
docs/alfworld.md, "As an RL environment", for how the ``text`` encoder's policy scores them).
``action_value(i)`` is the command text, so rollouts recorded here log commands as traces do.

Observation: the fields of our ALFWorld traces (``ldd_data.sources.alfworld.FIELDS``): ``observation``
(the scene at reset, then the feedback to the last command), ``admissible`` (the JSON array of the
commands, as the dataset stores it; the ALFRED-only fields are null, as in an ingested trace), the
episode text ``goal`` (what follows "Your task is to:") and ``task`` (the task type of the game's
folder, when its name has one), and ``action_mask``. Rewards are TextWorld's score changes (ALFWorld:
+1 on completing the task, which ends the episode: terminated, won). After ``max_steps`` commands
(50, the recorder's default) the episode is truncated (reason ``timeout``).

Games: ``games`` (a list of game files), else the playable games of ``split`` under ``data`` or
``$ALFWORLD_DATA`` (``json_2.1.1/<split>/...``, found as the recorder finds them). ``split`` is one of
ALFWorld's folders (``train``, ``valid_seen``, ``valid_unseen``) or ``dev`` / ``test``, which stand for
``valid_seen`` (in distribution) and ``valid_unseen`` (out of distribution). Without the extra or the
data the constructor raises ``AlfworldUnavailable`` naming everything missing and how to get it.

``reset(seed=s)`` draws the game from ``s`` and seeds Python's ``random`` with ``s``, as the recorder
does before each game, because the handcoded expert breaks ties with it; ``options={"game": i}``
picks a game by index instead.
"""
from __future__ import annotations

import json
import logging
import os
import random
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ldd_data.sources.alfworld import FIELDS, AlfworldUnavailable
from ldd_data.sources.alfworld.fields import jlist
from ldd_data.sources.alfworld.record import HOW_TO_GET
from ldd_data.sources.alfworld.traces import goal_from_scene, task_type_from_game

from .base import LddEnv, Policy

log = logging.getLogger(__name__)

SPLITS = ("train", "valid_seen", "valid_unseen")
ALIASES = {"dev": "valid_seen", "test": "valid_unseen"}
ALFRED_ONLY = ("description", "descriptions", "subgoal", "low_actions")   # null in ALFWorld steps
MAX_COMMANDS = 64


def unavailable_reasons(data: str | os.PathLike | None, split: str, games) -> tuple[Path | None, list[Path],
                                                                                      list[str]]:
    """(data root, game files, what is missing): the packages, and the games unless ``games`` names them."""
    # the recorder's own checks (same variable, same pins, same messages)
    from ldd_data.sources.alfworld.record import _missing_packages, data_problems
    problems: list[str] = []
    root = None
    found: list[Path] = []
    if games:
        found = [Path(g).expanduser() for g in games]
        problems += [f"game file {g}: no such file" for g in found if not g.is_file()]
    else:
        root, found, problems = data_problems(data, split)
    problems += _missing_packages()
    return root, found, problems


class AlfworldEnv(LddEnv):
    env_id = "alfworld-v0"
    fields: ClassVar[list] = FIELDS

    def __init__(self, split: str = "train", data: str | None = None, games: list[str] | None = None,
                 max_steps: int = 50, max_commands: int = MAX_COMMANDS, render_mode: str | None = None):
        split = ALIASES.get(split, split)
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS + tuple(ALIASES)}, not {split!r}")
        if max_steps < 1 or max_commands < 1:
            raise ValueError(f"max_steps and max_commands must be >= 1 (got {max_steps}, {max_commands})")
        root, found, problems = unavailable_reasons(data, split, games)
        if problems:
            raise AlfworldUnavailable("alfworld-v0 cannot start:\n  - " + "\n  - ".join(problems)
                                      + f"\nTo get them: {HOW_TO_GET}.")
        self.split, self.root, self.games = split, root, found
        self.max_steps, self.max_commands, self.render_mode = int(max_steps), int(max_commands), render_mode
        self.action_space = gym.spaces.Discrete(self.max_commands)
        self.observation_space = gym.spaces.Dict({
            "action_mask": gym.spaces.Box(0, 1, (self.max_commands,), bool)})
        self._offered: list[str] | None = None
        self._tw: dict[Path, Any] = {}   # game file -> its TextWorld environment (parsing a game costs ~1 s)
        self._warned = False
        self._done = True

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            random.seed(seed)   # the handcoded expert's tie-breaks, as `record alfworld` seeds them
        options = options or {}
        i = options.get("game")
        self.game_index = int(self.np_random.integers(len(self.games))) if i is None else int(i)
        self.game = self.games[self.game_index]
        if self.game not in self._tw:
            from ldd_data.sources.alfworld.record import _make_env   # the recorder's game, wrappers and infos
            self._tw[self.game] = _make_env(self.game, self.max_steps)
        text, info = self._tw[self.game].reset()
        self.goal = goal_from_scene(text)
        name = self.game.relative_to(self.root).as_posix() if self.root else self.game.as_posix()
        self.task = task_type_from_game(name)
        self.t, self.score, self.won, self.lost, self.reason, self._done = 0, 0.0, False, False, None, False
        self._offered = None
        self._set(text, info)
        return self._obs(), self._info()

    def step(self, action):
        action = self._count_step(action)
        if not 0 <= action < len(self.commands):
            raise ValueError(f"action {action} is not an admissible command here: {len(self.commands)} "
                             f"are on offer (see action_mask)")
        self._offered = self.commands   # what action_value reads after the step
        text, score, done, info = self._tw[self.game].step(self.commands[action])
        reward, self.score = float(score) - self.score, float(score)
        self.won = bool(info.get("won", False))
        terminated = self.won or (bool(done) and self.t < self.max_steps)
        truncated = not terminated and self.t >= self.max_steps
        if terminated:
            self.lost = not self.won
            self.reason = "won" if self.won else "game_over"
        elif truncated:
            self.reason = "timeout"
        self._done = terminated or truncated
        self._set(text, info)
        return self._obs(), reward, terminated, truncated, self._info()

    def _set(self, text: str, info: dict) -> None:
        self.text, self.info = text, info
        self.admissible = list(info["admissible_commands"])
        self.commands = self.admissible[:self.max_commands]
        if len(self.admissible) > self.max_commands and not self._warned:
            self._warned = True
            log.warning("%s: %d admissible commands, more than max_commands=%d: the rest are not offered",
                        self.game, len(self.admissible), self.max_commands)

    def _obs(self) -> dict[str, Any]:
        mask = np.zeros(self.max_commands, bool)
        mask[:len(self.commands)] = True
        obs = {"observation": self.text, "admissible": jlist(self.admissible), "action_mask": mask,
               **{n: None for n in ALFRED_ONLY}}
        return {**obs, **self.episode_values()}

    def _info(self) -> dict[str, Any]:
        return {"won": self.won, "lost": self.lost, "reason": self.reason, "steps": self.t,
                "game": self.game.as_posix(), "expert_plan": list(self.info.get("extra.expert_plan") or [])}

    def action_value(self, action) -> str:
        """The command that ``action`` named at the last step (before any step: at this one), as a
        dataset's ``action`` holds it; rollouts ask after the step, when the list has changed."""
        offered = self._offered if self._offered is not None else self.commands
        return offered[int(action)]

    def episode_values(self) -> dict[str, Any]:
        return {k: v for k, v in (("goal", self.goal), ("task", self.task)) if v is not None}

    def render(self) -> str:
        return (f"step {self.t}/{self.max_steps} goal: {self.goal}\n{self.text}\n"
                + "\n".join(f"  [{i}] {c}" for i, c in enumerate(self.commands)))

    def close(self) -> None:
        for env in self._tw.values():
            env.close()
        self._tw.clear()


class HandcodedExpert(Policy):
    """ALFWorld's handcoded expert (``AlfredExpert``): the first command of its plan for the current
    state, as the recorder plays it; ``look`` (or the first command) when it has no plan."""

    name = "expert"

    def __init__(self, seed: int | None = None):
        pass

    def act(self, obs: dict[str, Any], env: AlfworldEnv) -> int:
        plan = env.info.get("extra.expert_plan") or []
        want = plan[0] if plan else "look"
        return env.commands.index(want) if want in env.commands else 0


def commands(obs: dict[str, Any]) -> list[str]:
    """The command of each action slot of an observation (its ``admissible`` JSON array)."""
    return json.loads(obs["admissible"])
