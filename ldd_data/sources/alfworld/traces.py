"""ALFWorld text-game traces: our JSON-lines format (one game per line) and its conversion.

ALFWorld publishes game files, not played traces, so the trace format is ours (docs/alfworld.md):
``record.py`` writes it from the real TextWorld environment and its handcoded expert, and anything
else that plays ALFWorld can write it too. A trace with T commands has T+1 observations, so it
becomes T+1 steps: step t shows observation t and its admissible commands and logs the command the
expert chose there (``action_source=logged``); the last step has no command (action null). The
reward of command t sits on step t. With ``action_free`` every action is null.
"""
from __future__ import annotations

import functools

import re
from typing import Any

from ...format.schema import Episode
from .fields import decode_json, jlist, need, string_list

FORMAT = "ldd-alfworld-trace"
VERSION = 1
CONVERTER = "ldd.alfworld-trace"
CONVERTER_VERSION = "1"
LICENCE = "MIT (ALFWorld, alfworld/alfworld)"
SOURCE = "alfworld"
_GOAL_RE = re.compile(r"Your task is to:\s*(.*)")


class TraceError(ValueError):
    """A trace line that is not a well-formed ALFWorld trace."""


_need = functools.partial(need, error=TraceError)
_commands = functools.partial(string_list, error=TraceError)


def goal_from_scene(scene: str) -> str | None:
    """ALFWorld's initial text ends with 'Your task is to: <goal>'."""
    m = _GOAL_RE.search(scene)
    return m.group(1).strip() if m else None


def task_type_from_game(game: str | None) -> str | None:
    """json_2.1.1/<split>/<task_type>-<obj>-<mrecep>-<recep>-<scene>/<trial>/game.tw-pddl -> task_type."""
    if not game:
        return None
    parts = game.replace("\\", "/").split("/")
    for p in reversed(parts):
        if p.count("-") >= 4:
            return p.split("-")[0]
    return None


def parse(line: bytes) -> dict[str, Any]:
    """Decode and check one trace line."""
    tr = decode_json(line, TraceError, lines=False)  # one line: the column says where
    _need(isinstance(tr, dict), f"not a trace object (a JSON {type(tr).__name__})")
    _need(tr.get("format", FORMAT) == FORMAT, f"format {tr.get('format')!r} is not {FORMAT!r}")
    _need(tr.get("version", VERSION) == VERSION, f"trace version {tr.get('version')!r} is not {VERSION}")
    missing = [k for k in ("scene", "admissible", "steps") if k not in tr]
    _need(not missing, f"missing required key(s): {', '.join(missing)}")
    _need(isinstance(tr["scene"], str), "scene must be a string")
    _commands(tr["admissible"], "admissible")
    _need(isinstance(tr["steps"], list), "steps must be a list")
    for i, s in enumerate(tr["steps"]):
        where = f"steps[{i}]"
        _need(isinstance(s, dict), f"{where} must be an object")
        for k in ("command", "feedback"):
            _need(isinstance(s.get(k), str), f"{where}: missing {k} (a string)")
        _commands(s.get("admissible"), f"{where}.admissible")
        r = s.get("reward")
        _need(r is None or (isinstance(r, (int, float)) and not isinstance(r, bool)),
              f"{where}: reward must be a number")
    for k in ("goal", "game", "split", "task_type"):
        _need(tr.get(k) is None or isinstance(tr[k], str), f"{k} must be a string")
    _need(tr.get("won") is None or isinstance(tr["won"], bool), "won must be true or false")
    return tr


def to_episode(line: bytes, split: str | None, action_free: bool = False) -> Episode:
    """Build the episode of one trace line; ``split`` overrides the trace's own."""
    tr = parse(line)
    steps_in = tr["steps"]
    n = len(steps_in) + 1
    obs = [tr["scene"]] + [s["feedback"] for s in steps_in]
    adm = [tr["admissible"]] + [s["admissible"] for s in steps_in]
    rewards = [s.get("reward") for s in steps_in] + [None]
    steps: dict[str, Any] = {
        "observation": obs,
        "admissible": [jlist(a) for a in adm],
        "description": [None] * n, "descriptions": [None] * n,
        "subgoal": [None] * n, "low_actions": [None] * n,
        "reward": rewards,
    }
    if action_free:
        steps["action"] = [None] * n
        steps["action_source"] = "none"
    else:
        steps["action"] = [s["command"] for s in steps_in] + [None]
        steps["action_source"] = ["logged"] * (n - 1) + ["none"]
    goal = tr.get("goal")
    if goal is None:
        goal = goal_from_scene(tr["scene"])
    known = [r for r in rewards if r is not None]
    meta = {"kind": "alfworld-trace", "trace_version": VERSION, "game": tr.get("game"),
            "expert": tr.get("expert"), "seed": tr.get("seed"),
            "extra": tr.get("extra") if isinstance(tr.get("extra"), dict) else None}
    return Episode(steps=steps, source=SOURCE, split=split or tr.get("split") or "train",
                   task=tr.get("task_type") or task_type_from_game(tr.get("game")), goal=goal,
                   won=tr.get("won"), score=float(sum(known)) if known else None, metadata=meta)
