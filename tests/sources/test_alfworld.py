"""`ldd-data ingest alfworld`: ALFRED traj_data.json trees and ALFWorld traces in, bad files reported,
resume, action-free ingest, validation, Hub export; `record alfworld` says what is missing."""
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import ldd_data
from ldd_data.hub import export_hf
from ldd_data.sources.alfworld import REPORT, AlfworldUnavailable, ingest_alfworld, record_alfworld
from ldd_data.sources.alfworld.record import ENV_VAR, PINS
from ldd_data.validate import validate

TASK = "pick_heat_then_place_in_recep-Apple-None-Fridge-1"


def _high(action, args, i, planner=None):
    return {"discrete_action": {"action": action, "args": args}, "high_idx": i,
            "planner_action": planner or {"action": action}}


def _low(action, i):
    da = {"action": action, "args": {}} if "_" in action else \
        {"action": action, "args": {"bbox": [180, 346, 332, 421], "point": [256, 383], "mask": [[1000, 20]]}}
    return {"api_action": {"action": action.split("_")[0], "forceAction": True}, "discrete_action": da,
            "high_idx": i}


HEAT_PLAN = [
    _high("GotoLocation", ["diningtable"], 0, {"action": "GotoLocation", "location": "loc|-1|3|0|45"}),
    _high("PickupObject", ["apple"], 1, {"action": "PickupObject", "objectId": "Apple|-00.47|+01.15|+00.48",
                                         "coordinateObjectId": ["Apple", [-1, 3, 0, 45]],
                                         "forceVisible": True}),
    _high("GotoLocation", ["microwave"], 2),
    _high("HeatObject", ["apple", "microwave"], 3),
    _high("GotoLocation", ["fridge"], 4),
    _high("PutObject", ["apple", "fridge"], 5),
    _high("NoOp", [], 6, {"action": "End", "value": 1}),
]
HEAT_LOW = ([_low("MoveAhead_25", 0)] * 3 + [_low("RotateLeft_90", 0), _low("PickupObject", 1)]
            + [_low("MoveAhead_25", 2), _low("OpenObject", 3), _low("PutObject", 3), _low("CloseObject", 3),
               _low("ToggleObjectOn", 3), _low("ToggleObjectOff", 3), _low("OpenObject", 3),
               _low("PickupObject", 3), _low("CloseObject", 3), _low("RotateRight_90", 4),
               _low("OpenObject", 5), _low("PutObject", 5), _low("CloseObject", 5)])
HEAT_ANNS = [  # the first annotator left the goal blank, so the second gives the episode's goal
    {"assignment_id": "A1", "task_desc": "", "votes": [1, 1, 0],
     "high_descs": ["Go to the table.", "Pick up the apple.", "", "Heat the apple.", "Go to the fridge.",
                    "Put the apple in the fridge."]},
    {"assignment_id": "A2", "task_desc": "Put a heated äpple in the fridge 🍎.", "votes": [1, 1, 1],
     "high_descs": ["Wälk to the dining table.", "Take the apple — the red one.",
                    "Carry it to the microwave.", "Heat it up.", "Turn to the fridge.",
                    "Put the apple in the fridge."]},
    {"assignment_id": "A3", "task_desc": "把苹果加热后放进冰箱。", "votes": [1, 1, 1],
     # one description short
     "high_descs": ["走到桌子。", "拿起苹果。", "去微波炉。", "加热苹果。", "去冰箱。"]},
]


def traj_data(plan=HEAT_PLAN, low=HEAT_LOW, anns=HEAT_ANNS, task_type="pick_heat_then_place_in_recep",
              task_id="trial_T20190908_231731_054988"):
    return {"images": [{"high_idx": 0, "image_name": "000000000.jpg", "low_idx": 0}],
            "pddl_params": {"mrecep_target": "", "object_sliced": False, "object_target": "Apple",
                            "parent_target": "Fridge", "toggle_target": ""},
            "plan": {"high_pddl": plan, "low_actions": low},
            "scene": {"dirty_and_empty": False, "floor_plan": "FloorPlan1",
                      "init_action": {"action": "TeleportFull"}, "object_poses": [], "object_toggles": [],
                      "random_seed": 3810970210, "scene_num": 1},
            "task_id": task_id, "task_type": task_type, "turk_annotations": {"anns": anns}}


LOOK_PLAN = [_high("GotoLocation", ["sidetable"], 0), _high("PickupObject", ["cd"], 1),
             _high("ToggleObject", ["desklamp"], 2), _high("NoOp", [], 3, {"action": "End", "value": 1})]
LOOK_ANNS = [{"assignment_id": "B1", "task_desc": "Examine a CD under the lamp.", "votes": [1, 1],
              "high_descs": ["Go to the side table.", "Pick up the CD.", "Turn on the lamp."]}]


def write_alfred(root: Path) -> dict[str, Path]:
    """json_2.1.1/{train,valid_seen,valid_unseen}/<task>/<trial>/traj_data.json, good and bad."""
    files = {
        "heat": ("train", TASK, "trial_T1", json.dumps(traj_data())),
        "look": ("valid_seen", "look_at_obj_in_light-CD-None-DeskLamp-308", "trial_T2",
                 json.dumps(traj_data(LOOK_PLAN, [], LOOK_ANNS, "look_at_obj_in_light"), ensure_ascii=False)),
        "no_anns": ("valid_unseen", TASK, "trial_T3",
                    json.dumps({k: v for k, v in traj_data().items() if k != "turk_annotations"})),
        "empty_anns": ("train", TASK, "trial_T4", json.dumps(traj_data(anns=[]))),
        "empty_plan": ("train", TASK, "trial_T5", json.dumps(traj_data(plan=[], low=[]))),
        "not_json": ("train", TASK, "trial_T6", '{"task_type": "pick_and_place_simple", "plan": {'),
        "no_keys": ("train", TASK, "trial_T7", json.dumps({"task_id": "trial_T7", "images": []})),
        "bad_step": ("train", TASK, "trial_T8",
                     json.dumps(traj_data(plan=[{"high_idx": 0, "discrete_action": {}}]))),
    }
    out = {}
    for name, (split, task, trial, text) in files.items():
        p = root / "json_2.1.1" / split / task / trial / "traj_data.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
        out[name] = p
    return out


SCENE = ("-= Welcome to TextWorld, ALFRED! =-\n\nYou are in the middle of a room. "
         "Looking quickly around you, you see a countertop 1, a fridge 1, and a microwave 1.\n\n"
         "Your task is to: heat some égg and put it in fridge.")


def trace(steps, **kw):
    t = {"format": "ldd-alfworld-trace", "version": 1,
         "game": f"json_2.1.1/train/{TASK}/trial_T1/game.tw-pddl", "scene": SCENE,
         "admissible": ["go to countertop 1", "go to fridge 1", "inventory", "look"], "steps": steps,
         "won": True, "expert": "handcoded", "seed": 0}
    t.update(kw)
    return t


GOOD_STEPS = [
    {"command": "go to countertop 1",
     "feedback": "You arrive at countertop 1. On the countertop 1, you see a égg 1.",
     "admissible": ["take égg 1 from countertop 1", "go to fridge 1", "look"], "reward": 0.0, "done": False},
    {"command": "take égg 1 from countertop 1", "feedback": "",  # empty feedback round-trips as ""
     "admissible": [], "reward": 0.0, "done": False},
    {"command": "heat égg 1 with microwave 1", "feedback": "You heat the égg 1 using the microwave 1. 🔥",
     "admissible": ["look"], "reward": 1.0, "done": True},
]


def write_traces(root: Path) -> Path:
    p = root / "traces" / "games.jsonl"
    p.parent.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(trace(GOOD_STEPS), ensure_ascii=False),
             "",  # blank lines are not traces
             "this is not json",
             json.dumps({"format": "ldd-alfworld-trace", "version": 1, "scene": "x", "admissible": []}),
             # no command: one step, goal from the scene
             json.dumps(trace([], split="valid_unseen", won=False))]
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


@pytest.fixture()
def tree(tmp_path):
    root = tmp_path / "in"
    write_alfred(root)
    write_traces(root)
    return root


def test_ingest_reports_bad_files_keeps_the_rest_and_resumes(tree, tmp_path):
    out = tmp_path / "ds"
    r = ingest_alfworld(tree, out, progress=False)
    s = r["summary"]
    assert (s["ok"], s["failed"], s["skipped"], s["alfred"], s["traces"]) == (4, 8, 0, 2, 2)
    assert s["steps"] == 7 + 4 + 4 + 1
    on_disk = json.loads((out / REPORT).read_text())
    by = {e["source"]: e for e in on_disk["sources"]}
    reasons = {
        f"json_2.1.1/valid_unseen/{TASK}/trial_T3/traj_data.json": "no language annotations",
        f"json_2.1.1/train/{TASK}/trial_T4/traj_data.json": "no language annotations",
        f"json_2.1.1/train/{TASK}/trial_T5/traj_data.json": "empty plan",
        f"json_2.1.1/train/{TASK}/trial_T6/traj_data.json": "not JSON",
        f"json_2.1.1/train/{TASK}/trial_T7/traj_data.json":
            "missing required key(s): task_type, plan, turk_annotations",
        f"json_2.1.1/train/{TASK}/trial_T8/traj_data.json":
            "plan.high_pddl[0]: missing discrete_action.action",
        "traces/games.jsonl:3": "not JSON",
        "traces/games.jsonl:4": "missing required key(s): steps",
    }
    for src, why in reasons.items():
        assert (by[src]["status"] == "failed" and why in by[src]["reason"]
                and by[src]["error"].startswith(src)), by[src]
    assert by[f"json_2.1.1/train/{TASK}/trial_T1/traj_data.json"]["split_from"] == "folder"
    assert validate(out).ok

    ds = ldd_data.open(out)
    assert ds.num_episodes == 4 and ds.num_steps == 16
    infos = [ds.episode_info(e) for e in ds.episode_ids()]
    assert [(i["source"], i["split"], i["length"]) for i in infos] == [
        ("alfred", "train", 7), ("alfred", "valid_seen", 4), ("alfworld", "train", 4),
        ("alfworld", "valid_unseen", 1)]

    # rerun: everything that is in is skipped, the bad files are retried (and fail again)
    again = ingest_alfworld(tree, out, progress=False)["summary"]
    assert (again["ok"], again["skipped"], again["failed"], again["steps"]) == (0, 4, 8, 0)
    # a fixed file is a new source; the rest stays as it was
    fixed = tree / "json_2.1.1" / "train" / TASK / "trial_T5" / "traj_data.json"
    fixed.write_text(json.dumps(traj_data(plan=HEAT_PLAN[:2] + HEAT_PLAN[-1:], task_id="T5")))
    third = ingest_alfworld(tree, out, progress=False)["summary"]
    assert (third["ok"], third["skipped"], third["failed"], third["steps"]) == (1, 4, 7, 3)
    assert ldd_data.open(out).num_episodes == 5 and validate(out).ok


def test_alfred_episode_fields_goal_choice_and_unicode(tree, tmp_path):
    out = tmp_path / "ds"
    ingest_alfworld(tree / "json_2.1.1", out, progress=False)
    ds = ldd_data.open(out)
    heat = next(e for e in ds.episode_ids() if ds.episode_info(e)["task"] == "pick_heat_then_place_in_recep")
    info = ds.episode_info(heat)
    assert info["goal"] == "Put a heated äpple in the fridge 🍎."  # first non-blank task_desc: annotator 2
    assert info["instruction"].split("\n")[1] == "Take the apple — the red one."
    assert info["source_path"] == f"train/{TASK}/trial_T1/traj_data.json"
    assert info["converter"] == "ldd.alfred"
    assert info["licence"].startswith("MIT")
    m = info["metadata"]
    assert m["annotation_index"] == 1
    assert [a["task_desc"] for a in m["annotations"]] == [a["task_desc"] for a in HEAT_ANNS]
    assert m["task_id"] == "trial_T20190908_231731_054988" and m["num_low_actions"] == len(HEAT_LOW)
    ep = ds.episode(heat)
    assert ep["action"] == ["GotoLocation diningtable", "PickupObject apple", "GotoLocation microwave",
                            "HeatObject apple microwave", "GotoLocation fridge", "PutObject apple fridge",
                            "NoOp"]
    assert ep["action_source"] == ["logged"] * 7
    assert list(ep["subgoal"]) == list(range(7))
    assert ep["description"][:2] == ["Wälk to the dining table.", "Take the apple — the red one."]
    assert ep["description"][6] is None  # the final NoOp has no description
    variants = [json.loads(d) for d in ep["descriptions"]]
    assert variants[2] == ["", "Carry it to the microwave.", "去微波炉。"]  # the empty one stays empty
    assert variants[5] == ["Put the apple in the fridge.", "Put the apple in the fridge.", None]
    assert json.loads(ep["low_actions"][0]) == ["MoveAhead_25"] * 3 + ["RotateLeft_90"]
    assert json.loads(ep["low_actions"][6]) == []
    assert ep["observation"] == [None] * 7 and ep["admissible"] == [None] * 7
    assert list(ep["done"]) == [False] * 6 + [True]


def test_traces_text_observations_logged_and_action_free(tree, tmp_path):
    logged, free = tmp_path / "logged", tmp_path / "free"
    ingest_alfworld(tree / "traces" / "games.jsonl", logged, progress=False)
    ds = ldd_data.open(logged)
    assert ds.num_episodes == 2
    e0, e1 = ds.episode_ids()
    info = ds.episode_info(e0)
    assert info["goal"] == "heat some égg and put it in fridge."
    assert info["task"] == "pick_heat_then_place_in_recep"
    assert info["won"] is True and info["score"] == 1.0 and info["converter"] == "ldd.alfworld-trace"
    ep = ds.episode(e0)
    assert ep["observation"] == [SCENE] + [s["feedback"] for s in GOOD_STEPS]
    assert ep["observation"][2] == ""
    assert ([json.loads(a) for a in ep["admissible"]]
            == [trace([])["admissible"]] + [s["admissible"] for s in GOOD_STEPS])
    assert ep["action"] == [s["command"] for s in GOOD_STEPS] + [None]
    assert ep["action_source"] == ["logged", "logged", "logged", "none"]
    np.testing.assert_array_equal(ep["reward"][:3], [0, 0, 1]) and np.isnan(ep["reward"][3])
    short = ds.episode(e1)
    assert ds.episode_info(e1)["split"] == "valid_unseen" and short["action"] == [None]

    ingest_alfworld(tree / "traces", free, action_free=True, split="test", progress=False)
    f = ldd_data.open(free)
    assert f.num_steps == 5 and {f.episode_info(e)["split"] for e in f.episode_ids()} == {"test"}
    for e in f.episode_ids():
        ep = f.episode(e)
        assert set(ep["action_source"]) == {"none"} and set(ep["action"]) == {None}
    assert f.episode(f.episode_ids()[0])["observation"] == ds.episode(e0)["observation"]
    assert validate(free).ok


def test_hub_export_loads_with_datasets(tree, tmp_path):
    import datasets
    out = tmp_path / "ds"
    ingest_alfworld(tree, out, progress=False)
    rows = export_hf(ldd_data.open(out), tmp_path / "hf")
    loaded = datasets.load_dataset(str(tmp_path / "hf"))
    assert (rows == {s: loaded[s].num_rows for s in loaded}
            == {"train": 11, "valid_unseen": 1, "valid_seen": 4})
    train = loaded["train"]
    assert train["observation"][0] is None and train["action"][0] == "GotoLocation diningtable"
    assert "égg" in train["observation"][7] and train["observation"][9] == "" and train["action"][10] is None
    eps = datasets.load_dataset(str(tmp_path / "hf"), "episodes", split="valid_seen")
    assert eps["goal"] == ["Examine a CD under the lamp."]


def test_record_without_alfworld_data_says_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    out = tmp_path / "rec.jsonl"
    with pytest.raises(AlfworldUnavailable) as e:
        record_alfworld(2, out, progress=False)
    msg = str(e.value)
    assert f"{ENV_VAR} is not set" in msg and "game.tw-pddl" in msg and "traj_data.json" in msg
    assert "alfworld-download" in msg and "ldd[alfworld]" in msg and not out.exists()

    # a folder without the game files: which folder, what was looked for, what was found
    data = tmp_path / "alfworld_data"
    write_alfred(data)
    monkeypatch.setenv(ENV_VAR, str(data))
    with pytest.raises(AlfworldUnavailable) as e:
        record_alfworld(1, out, progress=False)
    msg = str(e.value)
    assert f"no playable games in {data / 'json_2.1.1' / 'train'}" in msg
    assert "found 6 traj_data.json, 0 game.tw-pddl" in msg
    assert not out.exists()


def test_record_names_missing_packages(tmp_path, monkeypatch):
    """Without the optional packages the message names each missing module and its pin."""
    for mod in [m for m in sys.modules if m == "textworld" or m.startswith(("textworld.", "alfworld"))]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "textworld", None)  # None in sys.modules: import raises ImportError
    monkeypatch.setitem(sys.modules, "alfworld", None)
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(AlfworldUnavailable) as e:
        record_alfworld(1, tmp_path / "x.jsonl", progress=False)
    msg = str(e.value)
    assert "'textworld'" in msg and PINS[1] in msg
    assert "alfworld.agents.environment.alfred_tw_env" in msg and PINS[0] in msg


def test_package_imports_without_the_optional_extra():
    """The ALFWorld modules import nothing of alfworld/textworld until record is called."""
    import subprocess
    code = ("import sys; import ldd_data.sources.alfworld as a; "
            "assert not any(m.split('.')[0] in ('alfworld', 'textworld') for m in sys.modules), "
            "sorted(sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})
    assert r.returncode == 0, r.stderr


# A one-room game written for the test (ALFRED's domain, our own problem): an apple on a countertop,
# the task to put it in the fridge.
MINI_PROBLEM = """(define (problem plan_trial_T1)
(:domain alfred)
(:objects
agent1 - agent
AppleType - otype
CounterTopType - rtype
FridgeType - rtype
Apple_bar__minus_00_dot_47_bar__plus_01_dot_15_bar__plus_00_dot_48 - object
CounterTop_bar__minus_01_dot_00_bar__plus_00_dot_95_bar__plus_00_dot_50 - receptacle
Fridge_bar__minus_02_dot_10_bar__plus_00_dot_00_bar__plus_01_dot_07 - receptacle
loc_bar__minus_1_bar_3_bar_0_bar_45 - location
loc_bar__minus_4_bar_4_bar_3_bar_30 - location
loc_bar_0_bar_0_bar_0_bar_0 - location
)
(:init
(atLocation agent1 loc_bar_0_bar_0_bar_0_bar_0)
(receptacleType CounterTop_bar__minus_01_dot_00_bar__plus_00_dot_95_bar__plus_00_dot_50 CounterTopType)
(receptacleType Fridge_bar__minus_02_dot_10_bar__plus_00_dot_00_bar__plus_01_dot_07 FridgeType)
(objectType Apple_bar__minus_00_dot_47_bar__plus_01_dot_15_bar__plus_00_dot_48 AppleType)
(canContain CounterTopType AppleType)
(canContain FridgeType AppleType)
(pickupable Apple_bar__minus_00_dot_47_bar__plus_01_dot_15_bar__plus_00_dot_48)
(openable Fridge_bar__minus_02_dot_10_bar__plus_00_dot_00_bar__plus_01_dot_07)
(receptacleAtLocation CounterTop_bar__minus_01_dot_00_bar__plus_00_dot_95_bar__plus_00_dot_50 loc_bar__minus_1_bar_3_bar_0_bar_45)
(receptacleAtLocation Fridge_bar__minus_02_dot_10_bar__plus_00_dot_00_bar__plus_01_dot_07 loc_bar__minus_4_bar_4_bar_3_bar_30)
(objectAtLocation Apple_bar__minus_00_dot_47_bar__plus_01_dot_15_bar__plus_00_dot_48 loc_bar__minus_1_bar_3_bar_0_bar_45)
(inReceptacle Apple_bar__minus_00_dot_47_bar__plus_01_dot_15_bar__plus_00_dot_48 CounterTop_bar__minus_01_dot_00_bar__plus_00_dot_95_bar__plus_00_dot_50)
)
(:goal (and (exists (?r - receptacle) (exists (?o - object) (and (inReceptacle ?o ?r) (objectType ?o AppleType) (receptacleType ?r FridgeType))))))
)
"""  # noqa: E501 (a PDDL file's text, kept as ALFWorld writes it: one fact a line)


def write_mini_game(data: Path) -> Path:
    """The one-room game as ALFWorld lays a game out under ``data`` (needs the extra); its game file."""
    from alfworld.agents.utils.misc import add_task_to_grammar
    from alfworld.info import ALFRED_PDDL_PATH, ALFRED_TWL2_PATH
    d = data / "json_2.1.1" / "train" / "pick_and_place_simple-Apple-None-Fridge-1" / "trial_T1"
    d.mkdir(parents=True)
    t = traj_data(task_type="pick_and_place_simple")
    t["pddl_params"].update(object_target="Apple", parent_target="Fridge")
    (d / "traj_data.json").write_text(json.dumps(t))
    game = {"pddl_domain": Path(ALFRED_PDDL_PATH).read_text(),
            "grammar": add_task_to_grammar(Path(ALFRED_TWL2_PATH).read_text(), t),
            "pddl_problem": MINI_PROBLEM, "solvable": True}
    (d / "game.tw-pddl").write_text(json.dumps(game))
    return d / "game.tw-pddl"


def test_record_plays_a_real_alfworld_game_and_ingests(tmp_path, monkeypatch):
    """The real TextWorld environment and handcoded expert, on a game built like ALFWorld's."""
    pytest.importorskip("textworld.gym", reason="optional extra: pip install 'ldd[alfworld]'")
    pytest.importorskip("alfworld.agents.environment.alfred_tw_env", reason="optional extra")
    data = tmp_path / "alfworld_data"
    monkeypatch.setenv(ENV_VAR, str(data))
    write_mini_game(data)
    rec = tmp_path / "rec.jsonl"
    summaries = record_alfworld(1, rec, seed=0, max_steps=30, progress=False)
    # TextWorld's grammar words the goal at random ("put a apple in fridge.", "put some apple on fridge.")
    goal = summaries[0]["goal"]
    assert summaries[0]["won"] is True and goal.startswith("put ") and "apple" in goal and "fridge" in goal
    tr = json.loads(rec.read_text().splitlines()[0])
    commands = [s["command"] for s in tr["steps"]]
    assert "go to countertop 1" in commands and commands[-1] == "move apple 1 to fridge 1"
    offered = [tr["admissible"]] + [s["admissible"] for s in tr["steps"]]
    assert all(s["command"] in adm for s, adm in zip(tr["steps"], offered))
    assert tr["steps"][-1]["reward"] == 1.0 and tr["steps"][-1]["done"] is True
    r = ingest_alfworld(rec, tmp_path / "ds", progress=False)["summary"]
    assert (r["ok"], r["steps"]) == (1, len(commands) + 1) and validate(tmp_path / "ds").ok
