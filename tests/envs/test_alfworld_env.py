"""alfworld-v0: the real TextWorld ALFWorld game as an RL environment, on the one-room game the
recorder test builds; recorded traces are its demonstrations; without the extra or the data it says
what is missing."""
import sys

import numpy as np
import pytest

import ldd_data
import ldd_envs
from ldd_data.sources.alfworld import AlfworldUnavailable, ingest_alfworld, record_alfworld
from ldd_data.sources.alfworld.record import ENV_VAR, PINS
from ldd_envs.alfworld import AlfworldEnv, HandcodedExpert, commands
from tests.sources.test_alfworld import write_mini_game

EXTRA = "optional extra ldd[alfworld] (alfworld==0.4.2, textworld[pddl]==1.7.0) not installed"


def _have_extra() -> bool:
    try:
        import alfworld.agents.environment.alfred_tw_env  # noqa: F401
        import textworld.gym  # noqa: F401
    except ImportError:
        return False
    return True


needs_extra = pytest.mark.skipif(not _have_extra(), reason=EXTRA)


@pytest.fixture()
def game(tmp_path, monkeypatch):
    data = tmp_path / "alfworld_data"
    monkeypatch.setenv(ENV_VAR, str(data))
    return write_mini_game(data)   # the game file


def test_registered_and_says_what_is_missing(tmp_path, monkeypatch):
    assert "alfworld-v0" in ldd_envs.env_ids() and ldd_envs.EXPERTS["alfworld-v0"].endswith("HandcodedExpert")
    for mod in [m for m in sys.modules if m == "textworld" or m.startswith(("textworld.", "alfworld"))]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "textworld", None)   # as if the extra were not installed
    monkeypatch.setitem(sys.modules, "alfworld", None)
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(AlfworldUnavailable) as e:
        ldd_envs.make("alfworld-v0")
    msg = str(e.value)
    assert msg.startswith("alfworld-v0 cannot start") and f"{ENV_VAR} is not set" in msg
    assert "game.tw-pddl" in msg and "'textworld'" in msg and PINS[1] in msg and PINS[0] in msg
    assert "alfworld-download" in msg and "ldd[alfworld]" in msg
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(AlfworldUnavailable, match=r"nowhere: no such directory"):
        AlfworldEnv()
    (tmp_path / "empty").mkdir()
    with pytest.raises(AlfworldUnavailable, match=r"no playable games in .*empty/json_2.1.1/valid_unseen"):
        AlfworldEnv(split="test", data=str(tmp_path / "empty"))   # test stands for valid_unseen
    with pytest.raises(AlfworldUnavailable, match=r"game file .*missing.tw-pddl: no such file"):
        AlfworldEnv(games=[str(tmp_path / "missing.tw-pddl")])
    with pytest.raises(ValueError, match="split must be one of"):
        AlfworldEnv(split="valid")


@needs_extra
def test_plays_the_game_with_admissible_commands_as_actions(game):
    env = ldd_envs.make("alfworld-v0", max_commands=16)
    obs, info = env.reset(seed=3)
    assert env.goal.startswith("put ") and obs["goal"] == env.goal and obs["task"] == "pick_and_place_simple"
    offered = commands(obs)
    assert "go to countertop 1" in offered and "look" in offered
    assert obs["action_mask"].shape == (16,) and obs["action_mask"].sum() == len(offered)
    assert not obs["action_mask"][len(offered):].any()
    assert set(env.step_values(obs)) == {f.name for f in env.fields if f.name != "action"}
    assert obs["description"] is None and obs["observation"].startswith("-= Welcome to TextWorld")
    # action i is the i-th admissible command
    i = offered.index("go to countertop 1")
    obs, r, term, trunc, info = env.step(i)
    assert env.action_value(i) == "go to countertop 1" and (r, term, trunc) == (0.0, False, False)
    assert "countertop 1" in obs["observation"] and any("apple" in c for c in commands(obs))
    with pytest.raises(ValueError, match="not an admissible command"):
        env.step(15)
    # the expert wins: +1 on the last step, terminated
    expert, ret = HandcodedExpert(), r
    while not (term or trunc):
        a = expert.act(obs, env)
        obs, r, term, trunc, info = env.step(a)
        ret += r
    assert (term, trunc, info["won"], info["reason"], ret) == (True, False, True, "won", 1.0)
    assert env.action_value(a) == "move apple 1 to fridge 1"   # the command of the list it was chosen from
    # the time limit truncates: 'look' forever is never a win
    env = ldd_envs.make("alfworld-v0", max_steps=3)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(commands(obs).index("look"))
    assert (term, trunc, info["reason"], info["won"]) == (False, True, "timeout", False)
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step(0)
    env.close()


@needs_extra
def test_recorded_traces_are_its_demonstrations(game, tmp_path):
    """A trace of `record alfworld` replayed from the same reset gives the dataset's steps; the expert
    here plays the recorder's commands, and rollouts of it log the same commands."""
    rec = tmp_path / "rec.jsonl"
    record_alfworld(1, rec, seed=5, max_steps=30, progress=False)
    ingest_alfworld(rec, tmp_path / "ds", progress=False)
    ds = ldd_data.open(tmp_path / "ds")
    ep = ds.episode(ds.episode_ids()[0])
    info = ds.episode_info(ds.episode_ids()[0])
    env = AlfworldEnv(max_steps=30)
    obs, _ = env.reset(seed=5, options={"game": 0})
    assert env.episode_values() == {"goal": info["goal"], "task": info["task"]}
    n = len(ep["action"])
    for t in range(n):
        values = env.step_values(obs)
        assert values["observation"] == ep["observation"][t] and values["admissible"] == ep["admissible"][t]
        if t == n - 1:
            break
        a = HandcodedExpert().act(obs, env)
        assert commands(obs)[a] == ep["action"][t]   # the expert chooses what the recorder logged
        obs, r, term, trunc, _ = env.step(a)
        assert env.action_value(a) == ep["action"][t] and r == ep["reward"][t]
    assert term and ep["action"][-1] is None

    from ldd_envs.rollouts import ingest_rollouts
    ingest_rollouts("alfworld-v0", tmp_path / "roll", 1, policy="expert", seed=0, action_free=False,
                    env_kwargs={"max_steps": 30}, progress=False)
    roll = ldd_data.open(tmp_path / "roll")
    rep = roll.episode(roll.episode_ids()[0])
    assert rep["action"][-2] == ep["action"][-2] and roll.episode_info(roll.episode_ids()[0])["won"] is True
    assert {f.name for f in roll.fields} >= {"observation", "admissible"}
    assert np.isnan(rep["reward"][-1]) and rep["reward"][-2] == 1.0


@needs_extra
def test_rl_scores_commands_on_the_constructed_game(game, tmp_path):
    """`ldd-train rl` on the constructed game: the policy's logits are the text encoder's scores of the
    commands (permuting the list permutes them), and the exported policy picks the same command
    wherever the list puts it."""
    import json

    import torch
    from click.testing import CliRunner

    from ldd_data.sources.alfworld.fields import jlist
    from ldd_envs.checkpoint import CheckpointPolicy
    from ldd_train.cli import main
    from ldd_train.models.agent import Agent
    from ldd_train.rl.acting import time_major
    from ldd_train.rl.observations import ObservationConverter
    from ldd_train.runs import RunDir
    out = tmp_path / "rl"
    # games= the one game for every split (evaluation plays "test"); a TextWorld reset costs ~0.2-0.7 s,
    # so the vocabularies come from 2 expert episodes (--vocab-episodes), not 200
    args = ["rl", "--env", "alfworld-v0", "--env-args", f"games={json.dumps([str(game)])}",
            "--env-args", "max_steps=4", "--env-args", "max_commands=16", "--frames", "16", "--actors", "0",
            "--envs-per-actor", "2", "--unroll", "4", "--eval-episodes", "2", "--eval-envs", "2",
            "--vocab-episodes", "2", "--no-progress", "--out", str(out), "--threads", "1",
            "--model-args", "emb=8", "--model-args", "text_hidden=8", "--model-args", "hidden=16",
            "--model-args", "recurrent=false"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    saved = json.loads((out / "config.json").read_text())
    assert saved["config"]["command_scorer"] == "auto" and saved["config"]["vocab_episodes"] == 2
    assert saved["agent"]["settings"]["command_scorer"] is True
    assert saved["observations"]["fields"]["admissible"]["shape"] == [16, 12]   # [K, command_len]
    agent = Agent.from_spec(saved["agent"])
    agent.load_state_dict(RunDir(out).load()["model"])
    agent.eval()
    assert agent.policy is None and agent.scored == "admissible"
    conv = ObservationConverter.from_spec(saved["observations"])

    env = AlfworldEnv(games=[str(game)], max_commands=16)
    obs, _ = env.reset(seed=3)
    offered = commands(obs)
    n = len(offered)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    shuffled = {**obs, "admissible": jlist([offered[i] for i in perm])}
    with torch.no_grad():
        logits = agent(time_major(conv([obs])))[0][0, 0]
        moved = agent(time_major(conv([shuffled])))[0][0, 0]
    torch.testing.assert_close(moved[:n], logits[:n][perm], rtol=1e-5, atol=1e-6)
    assert logits[:n].std() > 0 and (logits[n:] < -1e8).all()   # the words differ, so do the scores
    # the exported policy (policy.pt2 + its sidecar's per-command rows) chooses the same command
    assert json.loads((out / "policy.pt2.json").read_text())["text"]["admissible"]["rows"] == 16
    pol = CheckpointPolicy(out / "policy.pt2")
    pol.reset(env)
    best = offered[int(logits[:n].argmax())]
    assert offered[pol.act(obs, env)] == best
    pol.reset(env)
    assert [offered[i] for i in perm][pol.act(shuffled, env)] == best
    env.close()


def test_text_encoder_scores_commands_by_their_words_not_their_slots():
    """The text encoder's command scorer: permuting the commands permutes their logits, and a few
    steps teach it to pick the command the goal names wherever the list puts it (a slot head can
    not: each place is in each slot equally often)."""
    import torch

    from ldd_train.models import FieldInfo
    from ldd_train.models.text import TextOnlyEncoder
    torch.manual_seed(0)
    places = [5, 6, 7, 8]                       # word ids of four receptacles; 2 go, 3 to, 4 "1"
    fields = {"observation": FieldInfo("text", "int64", (4,), vocab_size=10),
              "goal": FieldInfo("episode_text", "int64", (4,), vocab_size=10),
              "admissible": FieldInfo("text", "int64", (4,), vocab_size=10)}
    enc = TextOnlyEncoder(fields, emb=8, text_hidden=8, hidden=16, recurrent=False, command_scorer=True)
    with pytest.raises(ValueError, match="command_scorer needs a commands field"):
        TextOnlyEncoder({k: v for k, v in fields.items() if k != "admissible"}, command_scorer=True)

    def batch(n, gen):
        order = torch.stack([torch.randperm(4, generator=gen) for _ in range(n)])     # [n, K]
        cmds = torch.zeros(n, 1, 4, 4, dtype=torch.long)
        cmds[:, 0, :, :3] = torch.tensor([2, 3, 0])
        cmds[:, 0, :, 2] = torch.tensor(places)[order]
        cmds[:, 0, :, 3] = 4
        target = torch.randint(0, 4, (n,), generator=gen)
        goal = torch.zeros(n, 1, 4, dtype=torch.long)
        goal[:, 0, 0], goal[:, 0, 1] = 9, torch.tensor(places)[target]               # "put <place>"
        obs = {"observation": torch.full((n, 1, 4), 2), "goal": goal, "admissible": cmds}
        return obs, (order == target[:, None]).long().argmax(1)                        # the target's slot

    def logits(obs):
        return enc.score_commands(enc(obs).rep, obs["admissible"])[:, 0]

    gen = torch.Generator().manual_seed(1)
    obs, _ = batch(3, gen)
    perm = torch.tensor([2, 0, 3, 1])
    shuffled = {**obs, "admissible": obs["admissible"][:, :, perm]}
    torch.testing.assert_close(logits(shuffled), logits(obs)[:, perm], rtol=1e-5, atol=1e-5)
    opt = torch.optim.Adam(enc.parameters(), lr=0.05)
    for _ in range(40):
        obs, slot = batch(32, gen)
        loss = torch.nn.functional.cross_entropy(logits(obs), slot)
        opt.zero_grad()
        loss.backward()
        opt.step()
    obs, slot = batch(200, torch.Generator().manual_seed(7))
    with torch.no_grad():
        accuracy = (logits(obs).argmax(1) == slot).float().mean().item()
    assert accuracy > 0.95, accuracy


@needs_extra
def test_pretrain_then_ldd_on_recorded_games(game, tmp_path):
    """Expert rollouts of the constructed game train the text dynamics model (issue 17's acceptance:
    pretraining runs on ALFWorld as on the grid games), and `ldd-train rl --method ldd` distils from it
    with the teacher's encoder plus the command scorer (the list as one text for the teacher, as rows
    beside it for the scorer); the exported policy plays its choice."""
    from ldd_envs.rollouts import ingest_rollouts
    from ldd_train.config import PretrainConfig
    from ldd_train.loops.pretrain import pretrain
    ingest_rollouts("alfworld-v0", tmp_path / "roll", 2, policy="expert", seed=0,
                    env_kwargs={"max_steps": 30}, progress=False)
    pretrain(PretrainConfig(dataset=str(tmp_path / "roll"), out=str(tmp_path / "pre"), steps=2, batch_size=2,
                            seq_len=2, eval_every=0, holdout=0.0, progress=False, threads=1,
                            model_args={"emb": 8, "text_hidden": 8, "hidden": 16}))
    assert (tmp_path / "pre" / "teacher.pt").is_file()

    import json

    import torch
    from click.testing import CliRunner

    from ldd_envs.checkpoint import CheckpointPolicy
    from ldd_train.cli import main
    from ldd_train.models.agent import Agent
    from ldd_train.rl.acting import time_major
    from ldd_train.rl.observations import ObservationConverter
    from ldd_train.runs import RunDir, read_metrics
    out = tmp_path / "ldd"
    res = CliRunner().invoke(main, [
        "rl", "--env", "alfworld-v0", "--method", "ldd", "--teacher", str(tmp_path / "pre"),
        "--env-args", f"games={json.dumps([str(game)])}", "--env-args", "max_steps=4", "--frames", "8",
        "--actors", "0", "--envs-per-actor", "2", "--unroll", "4", "--eval-episodes", "1", "--eval-envs", "1",
        "--no-progress", "--out", str(out), "--threads", "1", "--log-every", "1"])
    assert res.exit_code == 0, res.output
    saved = json.loads((out / "config.json").read_text())
    assert saved["agent"]["settings"]["command_rows"] == "admissible_rows"
    fields = saved["observations"]["fields"]
    assert len(fields["admissible"]["shape"]) == 1 and fields["admissible_rows"]["shape"] == [64, 12]
    assert read_metrics(out)[-1]["distill_loss"] > 0
    agent = Agent.from_spec(saved["agent"])
    agent.load_state_dict(RunDir(out).load()["model"])
    agent.eval()
    conv = ObservationConverter.from_spec(saved["observations"])
    env = AlfworldEnv(games=[str(game)])
    obs, _ = env.reset(seed=3)
    with torch.no_grad():
        logits = agent(time_major(conv([obs])))[0][0, 0]
    pol = CheckpointPolicy(out / "policy.pt2")
    pol.reset(env)
    assert pol.act(obs, env) == int(logits.argmax()) < len(commands(obs))
    env.close()


@needs_extra
def test_rl_init_files_on_the_constructed_game(game, tmp_path):
    """`ldd-train rl --init` on ALFWorld: a teacher file's encoder gets the command scorer (rows beside its
    one-text list), as `--teacher PATH --init teacher` does, not a head over the changing slots; an agent
    file with a slot head (what bc writes) gets no command rows, and `--command-scorer on` with it ends
    in one Error line."""
    import json

    import torch
    from click.testing import CliRunner

    from ldd_train.cli import main
    from ldd_train.models import DynamicsModel
    from ldd_train.models.agent import Agent
    from ldd_train.models.agent_file import save_agent
    from ldd_train.models.teacher import save_teacher
    from ldd_train.rl import observations
    from ldd_train.rl.acting import time_major
    from ldd_train.rl.config import RLConfig
    from ldd_train.rl.experiment import prepare
    env_args = {"games": [str(game)], "max_steps": 4, "max_commands": 16}
    env = AlfworldEnv(**env_args)
    flat = observations.for_agent(env, vocab_episodes=1, command_scorer="off")   # a dataset's layout
    assert len(flat.fields["admissible"].shape) == 1
    vocabs = {n: v.to_json() for n, v in flat.vocabs.items()}
    small = {"emb": 8, "text_hidden": 8, "hidden": 16, "recurrent": False}
    torch.manual_seed(0)
    teacher = DynamicsModel("text", flat.fields, "observation", small)
    save_teacher(teacher, tmp_path / "teacher.pt", extra={"vocabs": vocabs})
    save_agent(Agent.from_teacher(teacher, 16), tmp_path / "agent.pt", extra={"vocabs": vocabs})
    obs, _ = env.reset(seed=3)
    n = len(commands(obs))

    def setup(init: str):
        cfg = RLConfig(env="alfworld-v0", init=str(tmp_path / init), env_args=env_args,
                       out=str(tmp_path / f"run-{init}"), progress=False)
        return prepare(cfg, changed={"env", "init", "env_args", "out", "progress"})

    s = setup("teacher.pt")
    agent, batch = s.new_agent(), s.convert([obs])
    assert agent.policy is None and agent.scored == "admissible_rows"
    assert batch["admissible_rows"].shape == (1, 16, 12) and batch["admissible"].shape == (1, 32)
    assert all(torch.equal(v, teacher.encoder.state_dict()[k]) for k, v in agent.encoder.state_dict().items()
               if not k.startswith("command_query."))
    with torch.no_grad():
        logits = agent(time_major(batch)).logits[0, 0]
    assert torch.isfinite(logits[:n]).all() and (logits[n:] < -1e8).all()

    s = setup("agent.pt")
    batch = s.convert([obs])
    assert s.new_agent().policy is not None and s.convert.command_fields() == {}
    assert "admissible_rows" not in batch and set(batch) == set(s.new_agent().inputs) | {"action_mask"}
    res = CliRunner().invoke(main, ["rl", "--env", "alfworld-v0", "--init", str(tmp_path / "agent.pt"),
                                    "--env-args", f"games={json.dumps([str(game)])}", "--env-args",
                                    "max_commands=16", "--command-scorer", "on", "--out",
                                    str(tmp_path / "no"), "--no-progress"])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: --command-scorer on: the --init agent's policy "
                                                   "is a head over the action slots"), res.output
    env.close()
