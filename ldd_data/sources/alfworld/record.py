"""`ldd-data record alfworld`: play the official ALFWorld text games with the handcoded expert.

ALFWorld ships game files (``game.tw-pddl`` next to each ``traj_data.json``), not played traces;
this plays them in the real TextWorld environment (alfworld's own wrappers: demangled names, the
handcoded expert's next command in ``extra.expert_plan``) and writes our trace format
(traces.py) one game per line. The packages are an optional extra and imported only here, when
called; when they or the game files are missing, ``AlfworldUnavailable`` says what, where it
looked and how to get it, before anything is written.
"""
from __future__ import annotations

import json
import os
import random
from pathlib import Path
from typing import Any

from .traces import FORMAT, VERSION, goal_from_scene, task_type_from_game

ENV_VAR = "ALFWORLD_DATA"
EXTRA = "alfworld"
PINS = ("alfworld==0.4.2", "textworld[pddl]==1.7.0")
GAME_FILE = "game.tw-pddl"
TRAJ_FILE = "traj_data.json"
GAME_GLOB = f"json_2.1.1/<split>/<task>/<trial>/{TRAJ_FILE} + {GAME_FILE}"
HOW_TO_GET = (f"install the extra (pip install 'ldd[{EXTRA}]', i.e. {' '.join(PINS)}), then run "
              f"`alfworld-download` (it fetches the ALFWorld release files from GitHub into "
              f"${ENV_VAR}, default ~/.cache/alfworld) and export {ENV_VAR}=<that folder>")


class AlfworldUnavailable(RuntimeError):
    """The ALFWorld packages or game files needed to record are not there."""


def _missing_packages() -> list[str]:
    missing = []
    for mod, pin in (("textworld", PINS[1]), ("textworld.gym", PINS[1]),
                     ("alfworld.agents.environment.alfred_tw_env", PINS[0])):
        try:
            __import__(mod)
        except ImportError as e:
            missing.append(f"Python module {mod!r} ({pin}): {e}")
    return missing


def find_games(data: Path, split: str) -> tuple[list[Path], dict[str, int]]:
    """Playable game files of a split, as AlfredTWEnv collects them (no movable or sliced tasks,
    the game file present and marked solvable); and counts of what was seen."""
    root = data / "json_2.1.1" / split
    counts = {"traj_data": 0, "game_files": 0, "unsupported": 0, "unsolvable": 0}
    games = []
    for traj in sorted(root.rglob(TRAJ_FILE)) if root.is_dir() else []:
        counts["traj_data"] += 1
        game = traj.parent / GAME_FILE
        if not game.is_file():
            continue
        counts["game_files"] += 1
        if "movable" in str(traj.parent) or "Sliced" in str(traj.parent):
            counts["unsupported"] += 1
            continue
        try:
            solvable = json.loads(game.read_text()).get("solvable")
        except (OSError, ValueError, AttributeError):
            solvable = None
        if not solvable:
            counts["unsolvable"] += 1
            continue
        games.append(game)
    return games, counts


def check(data: str | os.PathLike | None = None, split: str = "train") -> tuple[Path, list[Path]]:
    """(data root, playable games), or AlfworldUnavailable naming everything that is missing."""
    root, games, problems = data_problems(data, split)
    problems += _missing_packages()
    if problems:
        raise AlfworldUnavailable("cannot record ALFWorld games:\n  - " + "\n  - ".join(problems)
                                  + f"\nTo get them: {HOW_TO_GET}.")
    return root, games


def data_problems(data: str | os.PathLike | None, split: str) -> tuple[Path | None, list[Path], list[str]]:
    """(data root, playable games of ``split``, what is wrong with the data: unset, missing, no games)."""
    problems = []
    raw = data if data is not None else os.environ.get(ENV_VAR)
    games: list[Path] = []
    root = Path(raw).expanduser() if raw else None
    if not raw:
        problems.append(f"{ENV_VAR} is not set: it must point at the official ALFWorld data folder "
                        f"holding {GAME_GLOB}")
    elif not root.is_dir():
        problems.append(f"{ENV_VAR}={raw}: no such directory")
    else:
        games, c = find_games(root, split)
        if not games:
            where = root / "json_2.1.1" / split
            problems.append(
                f"{ENV_VAR}={raw}: no playable games in {where} (looked for {GAME_GLOB}; found "
                f"{c['traj_data']} {TRAJ_FILE}, {c['game_files']} {GAME_FILE}, {c['unsupported']} "
                f"movable/sliced, {c['unsolvable']} not marked solvable)")
    return root, games, problems


def _make_env(game: Path, max_steps: int):
    import textworld
    import textworld.gym
    from alfworld.agents.environment.alfred_tw_env import (AlfredDemangler, AlfredExpert, AlfredExpertType,
                                                           AlfredInfos)
    infos = textworld.EnvInfos(won=True, admissible_commands=True, extras=["gamefile", "expert_plan"])
    env_id = textworld.gym.register_game(str(game), infos, max_episode_steps=max_steps,
                                         wrappers=[AlfredDemangler(), AlfredInfos,
                                                   AlfredExpert(AlfredExpertType.HANDCODED)])
    return textworld.gym.make(env_id)


def play(game: Path, data: Path, split: str, seed: int, max_steps: int) -> dict[str, Any]:
    """One game played by the handcoded expert, as a trace object."""
    random.seed(seed)  # the expert breaks ties and loops with the random module
    env = _make_env(game, max_steps)
    try:
        obs, info = env.reset()
        trace: dict[str, Any] = {
            "format": FORMAT, "version": VERSION, "game": game.relative_to(data).as_posix(), "split": split,
            "task_type": task_type_from_game(game.relative_to(data).as_posix()), "goal": goal_from_scene(obs),
            "scene": obs, "admissible": list(info["admissible_commands"]), "steps": [], "won": False,
            "expert": "handcoded", "seed": seed}
        done = False
        while not done and len(trace["steps"]) < max_steps:
            plan = info.get("extra.expert_plan") or []
            command = plan[0] if plan else "look"
            obs, reward, done, info = env.step(command)
            trace["steps"].append({"command": command, "feedback": obs,
                                   "admissible": list(info["admissible_commands"]),
                                   "reward": float(reward), "done": bool(done)})
        trace["won"] = bool(info.get("won", False))
        return trace
    finally:
        env.close()


def record_alfworld(episodes: int, out: str | os.PathLike, data: str | os.PathLike | None = None,
                    split: str = "train", seed: int = 0, max_steps: int = 50,
                    progress: bool = True) -> list[dict[str, Any]]:
    """Play ``episodes`` games of ``split`` (chosen with ``seed``) into the JSON-lines file ``out``
    (appended to). Returns one summary per game. Raises AlfworldUnavailable, writing nothing, when
    ``ALFWORLD_DATA`` (or ``data``) or the packages are missing."""
    from tqdm import tqdm

    if episodes < 1:
        raise ValueError("episodes must be at least 1")
    root, games = check(data, split)
    rng = random.Random(seed)
    order = list(games)
    rng.shuffle(order)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    summaries = []
    with open(out, "a", encoding="utf-8") as f:
        for i in tqdm(range(episodes), desc="record alfworld", unit="game", disable=not progress):
            game = order[i % len(order)]
            trace = play(game, root, split, seed + i, max_steps)
            f.write(json.dumps(trace, ensure_ascii=False) + "\n")
            f.flush()
            summaries.append({"game": trace["game"], "steps": len(trace["steps"]), "won": trace["won"],
                              "goal": trace["goal"]})
    return summaries
