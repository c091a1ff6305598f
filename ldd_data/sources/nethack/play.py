"""Live NetHack play through NLE, as episodes of tty screens (a rollout source).

Each episode is one game of ``NetHackChallenge-v0`` played by a policy; the observation after
every step is kept, so step t holds the screen the policy saw before its t-th action and the
action it then took (logged keypress). The first step is the screen after reset.

NetHackChallenge-v0 refuses seeds (its games are meant to be unpredictable), so the seed drives the
policy only and two runs of the same seed play different games; the seed and index still name the
rollout slot, which is what resume uses.
"""
from __future__ import annotations

import hashlib
from typing import Iterator

import numpy as np

from ...format.schema import Episode, Provenance
from .screen import language_fields, message_line

ENV_ID = "NetHackChallenge-v0"
CHARACTER = "mon-hum-neu-mal"  # the paper's human monk
CONVERTER = "ldd.nethack.play"
CONVERTER_VERSION = "1"
LICENCE = "NetHack General Public License"


def rollout_key(policy: str, seed: int, index: int, max_steps: int) -> str:
    """A content id for one rollout episode, so a rerun skips what is already written."""
    spec = f"rollout:nethack:{policy}:{ENV_ID}:seed={seed}:episode={index}:max_steps={max_steps}"
    return hashlib.sha256(spec.encode()).hexdigest()


POLICIES = ("random", "walk")
# walk: compass moves (vi keys), search and pick-up; answers prompts so games move on.
WALK_KEYS = [ord(c) for c in "hjklyubn"] + [ord("s"), ord(",")]
RETURN, ESCAPE = 13, 27


def choose_action(policy: str, rng: np.random.Generator, chars: np.ndarray, keys: list[int],
            index_of: dict[int, int], walk: list[int]) -> int:
    if policy == "random":
        return int(rng.integers(len(keys)))
    screen = chars.tobytes()
    if b"--More--" in screen and RETURN in index_of:
        return index_of[RETURN]
    if (b"[yn" in chars[0].tobytes() or b"What do you want" in chars[0].tobytes()) and ESCAPE in index_of:
        return index_of[ESCAPE]
    return walk[int(rng.integers(len(walk)))]


def play_episode(policy: str = "random", seed: int = 0, index: int = 0, max_steps: int = 200,
                 split: str = "train") -> Episode:
    import gymnasium as gym
    import nle  # noqa: F401  (registers the environments)

    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r}: available for NetHack: {', '.join(POLICIES)}")
    env = gym.make(ENV_ID, character=CHARACTER, observation_keys=("tty_chars", "tty_colors", "tty_cursor"),
                   max_episode_steps=max_steps + 1)
    try:
        rng = np.random.default_rng([seed, index])
        obs, _ = env.reset()
        keys = [int(a) for a in env.unwrapped.actions]
        chars, colors, cursors, actions, rewards = [], [], [], [], []
        end = "max_steps"
        index_of = {k: i for i, k in enumerate(keys)}
        walk = [index_of[k] for k in WALK_KEYS if k in index_of]
        for t in range(max_steps):
            a = choose_action(policy, rng, obs["tty_chars"], keys, index_of, walk)
            # NLE reuses its observation buffers between steps: copy.
            chars.append(obs["tty_chars"].copy())
            colors.append(obs["tty_colors"].copy())
            cursors.append(obs["tty_cursor"].copy())
            actions.append(keys[a])
            obs, r, term, trunc, info = env.step(a)
            rewards.append(float(r))
            if term or trunc:
                end = "done" if term else "truncated"
                break
        death = None
        last = np.asarray(obs["tty_chars"])
        if end == "done":
            death = message_line(last) or None
    finally:
        env.close()
    chars_a = np.stack(chars)
    return Episode(
        steps={"tty_chars": chars_a, "tty_colors": np.stack(colors), "tty_cursor": np.stack(cursors),
               **language_fields(chars_a), "action": actions, "action_source": "logged", "reward": rewards},
        source=f"rollout:nethack:{policy}", split=split, task="play NetHack as a human monk",
        won=False, score=float(sum(rewards)), death=death,
        provenance=Provenance(source_path=None, source_sha256=rollout_key(policy, seed, index, max_steps),
                              converter=CONVERTER, converter_version=CONVERTER_VERSION, licence=LICENCE),
        metadata={"env": ENV_ID, "character": CHARACTER, "seed": seed, "index": index, "max_steps": max_steps, "end": end},
    )


def play(episodes: int, policy: str = "random", seed: int = 0, max_steps: int = 200,
         split: str = "train") -> Iterator[Episode]:
    for i in range(episodes):
        yield play_episode(policy, seed, i, max_steps, split)
