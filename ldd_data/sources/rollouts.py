"""Rollouts of a policy in a live environment, written through the writer (resumable by slot).

Only NetHack is wired so far; the grid games join here when their environments exist.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..format.writer import TrajectoryWriter

ENVS = ("nethack",)


def ingest_rollouts(env: str, out: str | Path, episodes: int, policy: str = "random", split: str = "train",
                    seed: int = 0, max_steps: int = 200, action_free: bool = False,
                    progress: bool = True) -> dict[str, Any]:
    """Play ``episodes`` episodes into dataset ``out``; slots already written are skipped."""
    from tqdm import tqdm

    if env != "nethack":
        raise ValueError(f"env {env!r}: available: {', '.join(ENVS)}")
    from .nethack.play import CONVERTER, CONVERTER_VERSION, LICENCE, play_episode, rollout_key
    from .nethack.screen import NETHACK_TTY_FIELDS

    done = skipped = steps = 0
    with TrajectoryWriter(out, fields=NETHACK_TTY_FIELDS, name=Path(out).name) as w:
        bar = tqdm(range(episodes), desc=f"rollouts {env}:{policy}", unit="ep", disable=not progress)
        for i in bar:
            key = rollout_key(policy, seed, i, max_steps)
            if w.has_source(key):
                skipped += 1
                continue
            ep = play_episode(policy, seed, i, max_steps, split)
            if action_free:
                ep.steps.pop("action")
                ep.steps.pop("action_source")
            with w.source(key, path=f"rollout:{env}:{policy}/seed={seed}/{i}", converter=CONVERTER,
                          converter_version=CONVERTER_VERSION, licence=LICENCE):
                w.add_episode(ep)
            done += 1
            steps += len(ep.steps["message"])
            bar.set_postfix(steps=steps)
    return {"written": done, "skipped": skipped, "steps": steps}
