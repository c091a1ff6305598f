"""NetHack through NLE (``NetHackChallenge-v0``, human monk) with the observation of our datasets.

The observation (an ``Observation`` mapping) has exactly the per-step fields of a dataset ingested
from ttyrec recordings (``ldd_data.sources.nethack.screen.NETHACK_TTY_FIELDS``: tty chars, colours,
cursor, message, status, overlay, parsed stats), read off the same 24x80 screen by the same
functions, so a model pretrained on recordings runs on the environment unchanged. The language
fields are read when first asked for, each distinct status block and message row once
(``Language``). The action is the index into NLE's action list; ``info['key']`` and the
``action`` a dataset stores are the key byte, as in recordings. NetHackChallenge refuses seeds, so
episodes are not reproducible (NLE's choice).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from ldd_data.sources.nethack.policy import CHARACTER, ENV_ID, WALK_KEYS, choose_action
from ldd_data.sources.nethack.screen import (NETHACK_TTY_FIELDS, message_line, overlay_text, status_lines,
                                             window_edge)
from ldd_data.sources.nethack.status import STAT_FIELDS, parse_status
from ldd_data.sources.tty import COLS, MESSAGE_ROW, ROWS, STATUS_ROW

from .base import LddEnv, Policy


_LANGUAGE = ("message", "status", "overlay") + STAT_FIELDS
_MARKERS = (b"(end)", b"--More--", b" of ")  # one of them is on a window's last line


class Language:
    """Reads the language fields of screens, remembering what it read: most screens repeat the
    status block and the message row of an earlier one, so each distinct one is parsed once
    (keyed by its bytes), and windows are looked for only where a marker of a window's last
    line is on the screen (a C-level bytes search). The same fields as ``language_fields``."""

    def __init__(self, limit: int = 4096):
        self.limit = limit
        self.status: dict[bytes, dict[str, Any]] = {}
        self.message: dict[bytes, str] = {}

    def read(self, chars: np.ndarray) -> dict[str, Any]:
        key = chars[STATUS_ROW:].tobytes()
        status = self.status.get(key)
        if status is None:
            if len(self.status) >= self.limit:
                self.status.clear()
            text = status_lines(chars)
            status = self.status[key] = {"status": text, **parse_status(text)}
        below = chars[MESSAGE_ROW + 1:].tobytes()
        edge = window_edge(chars) if any(m in below for m in _MARKERS) else None
        if edge is None:
            row = chars[MESSAGE_ROW].tobytes()
            message = self.message.get(row)
            if message is None:
                if len(self.message) >= self.limit:
                    self.message.clear()
                message = self.message[row] = message_line(chars)
            return {"message": message, "overlay": None, **status}
        return {"message": message_line(chars), "overlay": overlay_text(chars), **status}


class Observation(Mapping):
    """One step's observation: the screen arrays at once, the language fields read from them the
    first time one is asked for (an agent that reads only the screen never pays for them)."""

    __slots__ = ("_language", "_values")
    KEYS = ("tty_chars", "tty_colors", "tty_cursor", *_LANGUAGE, "action_mask")

    def __init__(self, values: dict[str, Any], language: Language):
        self._values, self._language = values, language

    def __getitem__(self, key: str) -> Any:
        v = self._values
        if key not in v and key in _LANGUAGE:
            v.update(self._language.read(v["tty_chars"]))
        return v[key]

    def __iter__(self):
        return iter(self.KEYS)

    def __len__(self) -> int:
        return len(self.KEYS)

    def __contains__(self, key: object) -> bool:
        return key in self.KEYS

    def __repr__(self) -> str:
        return f"Observation({dict(self)!r})"


class NetHackEnv(LddEnv):
    fields = NETHACK_TTY_FIELDS

    def __init__(self, max_episode_steps: int = 10_000, **nle_kwargs):
        import nle  # noqa: F401  (registers the environments)
        self._env = gym.make(ENV_ID, character=CHARACTER,
                             observation_keys=("tty_chars", "tty_colors", "tty_cursor"),
                             max_episode_steps=max_episode_steps, **nle_kwargs)
        self.keys = [int(a) for a in self._env.unwrapped.actions]
        self.action_space = gym.spaces.Discrete(len(self.keys))
        self.observation_space = gym.spaces.Dict({
            "tty_chars": gym.spaces.Box(0, 255, (ROWS, COLS), np.uint8),
            "tty_colors": gym.spaces.Box(-127, 127, (ROWS, COLS), np.int8),
            "tty_cursor": gym.spaces.Box(0, 255, (2,), np.uint8)})
        self._mask = np.ones(len(self.keys), bool)
        self._language = Language()
        self._last = None

    def _obs(self, o: dict[str, np.ndarray]) -> Observation:
        # copies: NLE reuses its buffers
        obs = Observation({"tty_chars": o["tty_chars"].copy(), "tty_colors": o["tty_colors"].copy(),
                           "tty_cursor": o["tty_cursor"].copy(), "action_mask": self._mask}, self._language)
        self._last = obs
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        o, info = self._env.reset()
        return self._obs(o), {"won": False, "lost": False, **info}

    def step(self, action: int):
        o, r, term, trunc, info = self._env.step(int(action))
        end = info.get("end_status")
        lost = bool(term) and "DEATH" in str(end)
        return self._obs(o), float(r), bool(term), bool(trunc), {
            **info, "won": False, "lost": lost, "key": self.keys[int(action)]}

    def step_values(self, obs: dict[str, Any]) -> dict[str, Any]:
        # keys/key_times stay null: a rollout's action column holds the one key of each step
        return {f.name: obs[f.name] for f in self.fields if f.name in obs}

    def episode_values(self) -> dict[str, Any]:
        return {"task": "play NetHack as a human monk"}

    def action_value(self, action: int) -> int:
        """What a dataset stores as the action: the key byte."""
        return self.keys[int(action)]

    def render(self) -> str:
        if self._last is None:
            return ""
        return "\n".join(row.tobytes().decode("latin-1") for row in self._last["tty_chars"])

    def close(self):
        self._env.close()


class WalkPolicy(Policy):
    """Moves, searches and picks up; answers prompts so that games move on."""

    name = "walk"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self, env, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._index = {k: i for i, k in enumerate(env.keys)}
        self._walk = [self._index[k] for k in WALK_KEYS if k in self._index]

    def act(self, obs, env) -> int:
        return choose_action("walk", self.rng, obs["tty_chars"], env.keys, self._index, self._walk)
