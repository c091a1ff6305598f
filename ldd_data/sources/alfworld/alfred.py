"""One ALFRED ``traj_data.json`` -> one episode with one step per high-level subgoal.

Why subgoals: ALFRED's language is aligned with ``plan.high_pddl`` (``high_descs[i]`` describes
subgoal ``high_idx == i``), while the low-level actions are egocentric THOR moves whose images are
not in the JSON. So a step is a subgoal: its description is the text, its PDDL action
(``"PutObject bread microwave"``) is a logged text action, and the names of its low-level actions
ride along. Every annotator's goal and step descriptions are kept; the episode's ``goal`` is the
first annotation with a non-empty ``task_desc`` (ALFRED's own ``repeat_idx`` 0 unless that one is
blank). Input that cannot give that episode raises ``AlfredError`` with a reason; nothing is guessed.
"""
from __future__ import annotations

import functools

from typing import Any

from ...format.schema import Episode
from .fields import decode_json, jlist, need, string_list

CONVERTER = "ldd.alfred"
CONVERTER_VERSION = "1"
LICENCE = "MIT (ALFRED, askforalfred/alfred)"
SOURCE = "alfred"
# The folder names of ALFRED's / ALFWorld's json_2.1.1 splits.
SPLITS = ("train", "valid_seen", "valid_unseen", "tests_seen", "tests_unseen")


class AlfredError(ValueError):
    """A traj_data.json that does not describe an annotated, planned trajectory."""


_need = functools.partial(need, error=AlfredError)
_strings = functools.partial(string_list, error=AlfredError)


def parse(data: bytes) -> dict[str, Any]:
    """Decode and check a traj_data.json; returns the parts the episode is built from."""
    traj = decode_json(data, AlfredError)
    _need(isinstance(traj, dict), f"not a traj_data object (top level is a JSON {type(traj).__name__})")
    missing = [k for k in ("task_type", "plan", "turk_annotations") if k not in traj]
    _need(missing != ["turk_annotations"], "no language annotations: missing required key turk_annotations")
    _need(not missing, f"missing required key(s): {', '.join(missing)}")
    _need(isinstance(traj["task_type"], str) and traj["task_type"] != "",
          "task_type must be a non-empty string")

    plan = traj["plan"]
    _need(isinstance(plan, dict), "plan must be an object")
    _need("high_pddl" in plan, "missing required key: plan.high_pddl")
    high = plan["high_pddl"]
    _need(isinstance(high, list), "plan.high_pddl must be a list")
    _need(len(high) > 0, "empty plan: plan.high_pddl has no subgoals")
    subgoals = []
    for i, h in enumerate(high):
        where = f"plan.high_pddl[{i}]"
        _need(isinstance(h, dict) and isinstance(h.get("discrete_action"), dict),
              f"{where}: missing discrete_action")
        da = h["discrete_action"]
        _need(isinstance(da.get("action"), str) and da["action"] != "",
              f"{where}: missing discrete_action.action")
        _need("args" in da, f"{where}: missing discrete_action.args")
        args = [str(a) for a in _strings_or_scalars(da["args"], f"{where}.discrete_action.args")]
        idx = h.get("high_idx", i)
        _need(isinstance(idx, int) and not isinstance(idx, bool) and idx >= 0,
              f"{where}: bad high_idx {idx!r}")
        subgoals.append({"high_idx": idx, "action": da["action"], "args": args})

    low = plan.get("low_actions", [])
    _need(isinstance(low, list), "plan.low_actions must be a list")
    low_by_idx: dict[int, list[str]] = {}
    for i, a in enumerate(low):
        where = f"plan.low_actions[{i}]"
        _need(isinstance(a, dict) and isinstance(a.get("discrete_action"), dict)
              and isinstance(a["discrete_action"].get("action"), str),
              f"{where}: missing discrete_action.action")
        idx = a.get("high_idx")
        _need(isinstance(idx, int) and not isinstance(idx, bool), f"{where}: missing high_idx")
        low_by_idx.setdefault(idx, []).append(a["discrete_action"]["action"])

    turk = traj["turk_annotations"]
    _need(isinstance(turk, dict) and isinstance(turk.get("anns"), list) and len(turk["anns"]) > 0,
          "no language annotations: turk_annotations.anns is missing or empty")
    anns = []
    for i, a in enumerate(turk["anns"]):
        where = f"turk_annotations.anns[{i}]"
        _need(isinstance(a, dict), f"{where} must be an object")
        _need(isinstance(a.get("task_desc"), str), f"{where}: missing task_desc")
        descs = _strings(a.get("high_descs"), f"{where}.high_descs")
        ann = {"task_desc": a["task_desc"], "high_descs": descs}
        for k in ("votes", "assignment_id"):
            if k in a:
                ann[k] = a[k]
        anns.append(ann)
    return {"traj": traj, "subgoals": subgoals, "low": low_by_idx, "anns": anns}


def _strings_or_scalars(v, where: str) -> list:
    _need(isinstance(v, list)
          and all(isinstance(s, (str, int, float)) and not isinstance(s, bool) for s in v),
          f"{where} must be a list of names")
    return v


def chosen_annotation(anns: list[dict[str, Any]]) -> int:
    """Index of the annotation that gives the episode's goal: the first with a non-empty task_desc."""
    for i, a in enumerate(anns):
        if a["task_desc"].strip():
            return i
    return 0


def split_of(parts: tuple[str, ...]) -> str | None:
    """The split named by the nearest ALFRED split folder in a path, or None."""
    for p in reversed(parts[:-1]):
        if p in SPLITS:
            return p
    return None


def to_episode(data: bytes, split: str, action_free: bool = False) -> Episode:
    """Build the episode of one traj_data.json (raises AlfredError for unusable input)."""
    p = parse(data)
    traj, subgoals, anns = p["traj"], p["subgoals"], p["anns"]
    k = chosen_annotation(anns)
    chosen = anns[k]["high_descs"]

    def desc(a, idx):
        return a["high_descs"][idx] if idx < len(a["high_descs"]) else None

    steps: dict[str, Any] = {
        "observation": [None] * len(subgoals),
        "admissible": [None] * len(subgoals),
        "description": [desc(anns[k], s["high_idx"]) for s in subgoals],
        "descriptions": [jlist(desc(a, s["high_idx"]) for a in anns) for s in subgoals],
        "subgoal": [s["high_idx"] for s in subgoals],
        "low_actions": [jlist(p["low"].get(s["high_idx"], [])) for s in subgoals],
    }
    if action_free:
        steps["action"] = [None] * len(subgoals)
        steps["action_source"] = "none"
    else:
        steps["action"] = [" ".join([s["action"], *s["args"]]) for s in subgoals]
        steps["action_source"] = "logged"
    scene = traj.get("scene") if isinstance(traj.get("scene"), dict) else {}
    meta = {
        "kind": "alfred",
        "task_id": traj.get("task_id"),
        "task_type": traj["task_type"],
        "pddl_params": traj.get("pddl_params"),
        "scene": {k2: scene[k2] for k2 in ("floor_plan", "scene_num", "random_seed") if k2 in scene},
        "annotation_index": k,
        "annotations": anns,
        "high_pddl": subgoals,
        "num_low_actions": sum(len(v) for v in p["low"].values()),
        "step_unit": "high-level subgoal (plan.high_pddl)",
    }
    return Episode(steps=steps, source=SOURCE, split=split, task=traj["task_type"],
                   instruction="\n".join(chosen), goal=anns[k]["task_desc"], metadata=meta)
