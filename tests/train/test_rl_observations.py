"""Command lists in RL observations: a JSON list of commands becomes [K, Lc] rows (one command a row,
as its own text would be tokenised), the agent's logits are then the text encoder's scores of those rows
(no slot head), and the converter and agent rebuild from their specs. Runs without the alfworld extra:
the observations are ALFWorld-shaped dicts."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import ldd_envs
from ldd_train.config import InputError
from ldd_train.data.vocab import Vocab
from ldd_train.models import FieldInfo
from ldd_train.models.agent import MASKED_LOGIT, Agent
from ldd_train.rl import observations
from ldd_train.rl.acting import time_major
from ldd_train.rl.observations import ObservationConverter

K, LC = 6, 5
WORDS = ["go", "to", "countertop", "1", "fridge", "take", "apple", "from", "look", "put", "in", "the"]


def converter() -> ObservationConverter:
    vocabs = {n: Vocab(WORDS, n, "test") for n in ("observation", "goal", "admissible")}
    fields = {"observation": FieldInfo("text", "int64", (8,), vocab_size=len(vocabs["observation"])),
              "goal": FieldInfo("episode_text", "int64", (8,), vocab_size=len(vocabs["goal"])),
              "admissible": FieldInfo("text", "int64", (K, LC), vocab_size=len(vocabs["admissible"]))}
    conv = ObservationConverter(fields, vocabs)
    conv.encoder_settings = {"command_scorer": True}
    return conv


def obs(cmds: list[str]) -> dict:
    mask = np.zeros(K, bool)
    mask[:len(cmds)] = True
    return {"observation": "you see a fridge 1 and a countertop 1", "goal": "put the apple in the fridge",
            "admissible": json.dumps(cmds), "action_mask": mask}


CMDS = ["go to fridge 1", "go to countertop 1", "take apple 1 from countertop 1", "look"]


def test_command_lists_become_one_row_per_command():
    conv = converter()
    t = conv([obs(CMDS), obs(CMDS[:2])])
    v = conv.vocabs["admissible"]
    assert t["admissible"].shape == (2, K, LC) and t["admissible"].dtype == torch.int64
    for k, c in enumerate(CMDS):   # row k: slot k's command alone, truncated to LC tokens
        assert t["admissible"][0, k].tolist() == v.encode(c, LC).tolist()
    assert t["admissible"][0, 2].tolist() == [v.stoi[w] for w in ["take", "apple", "1", "from", "countertop"]]
    assert not t["admissible"][0, 4:].any() and not t["admissible"][1, 2:].any()   # empty slots
    assert t["observation"].shape == (2, 8) and t["action_mask"].shape == (2, K)
    assert conv.command_fields() == {"admissible": K} and conv.text_fields()["admissible"][1] == LC
    again = ObservationConverter.from_spec(json.loads(json.dumps(conv.spec())))
    assert again.encoder_settings == {"command_scorer": True} and again.fields == conv.fields
    torch.testing.assert_close(again([obs(CMDS)])["admissible"], t["admissible"][:1])
    with pytest.raises(ValueError, match="field 'admissible': not a JSON list of commands"):
        conv([{**obs(CMDS), "admissible": "go to fridge 1"}])


def test_the_agent_scores_commands_instead_of_slots():
    conv = converter()
    torch.manual_seed(0)
    agent = Agent("text", conv.fields, K, {"emb": 8, "text_hidden": 8, "hidden": 16, "command_scorer": True})
    assert agent.policy is None and agent.scored == "admissible"
    with torch.no_grad():   # a trained scorer would not be this flat; make the scores readable
        agent.encoder.command_query.weight.mul_(100)
    x = time_major(conv([obs(CMDS), obs(CMDS[:3])]))
    out = agent(x)
    assert out.logits.shape == (1, 2, K)
    rep = out.rep.transpose(0, 1)
    want = agent.encoder.score_commands(rep, x["admissible"].transpose(0, 1)).transpose(0, 1)
    torch.testing.assert_close(out.logits[0, 0, :4], want[0, 0, :4])
    assert (out.logits[0, 0, 4:] == MASKED_LOGIT).all() and (out.logits[0, 1, 3:] == MASKED_LOGIT).all()
    assert out.logits[0, 0, :4].std() > 1e-3
    # a command scores the same wherever the list puts it
    perm = [2, 0, 3, 1]
    moved = agent(time_major(conv([obs([CMDS[i] for i in perm])]))).logits[0, 0, :4]
    torch.testing.assert_close(moved, out.logits[0, 0, :4][perm], rtol=1e-5, atol=1e-5)
    again = Agent.from_spec(json.loads(json.dumps(agent.spec())))
    again.load_state_dict(agent.state_dict())
    torch.testing.assert_close(again(x).logits, out.logits)
    # without the scorer: the slot head, as before (and the rows are context)
    plain = Agent("text", conv.fields, K, {"emb": 8, "text_hidden": 8, "hidden": 16})
    assert plain.scored is None and plain(x).logits.shape == (1, 2, K)
    with pytest.raises(ValueError, match=r"must be \[n_actions, command tokens\] = \[7, Lc\]"):
        Agent("text", conv.fields, K + 1, {"command_scorer": True})


def test_command_scorer_on_needs_a_command_list():
    env = ldd_envs.make("two-exits-v0")
    with pytest.raises(InputError, match="--command-scorer on: encoder 'grid_text' scores no command list"):
        observations.for_agent(env, vocab_episodes=2, command_scorer="on")
    conv = observations.for_agent(env, vocab_episodes=2)   # auto: nothing to score, nothing changes
    assert conv.encoder_settings == {} and conv.command_fields() == {}
    kinds = {"observation": "text", "admissible": "text"}
    assert observations.scored_commands("text", kinds) == ["admissible"]
    assert observations.scored_commands("grid_text", {"admissible": "text"}) == []


class OfflineAlfworld:
    """What for_agent reads of alfworld-v0 (its fields, episode text, action count), without TextWorld."""

    env_id = "alfworld-v0"

    def __init__(self):
        import gymnasium as gym

        from ldd_data.sources.alfworld import FIELDS
        self.fields, self.action_space = FIELDS, gym.spaces.Discrete(K)

    def episode_values(self):
        return {"goal": "put the apple in the fridge"}


def test_a_teachers_agent_scores_the_rows_beside_the_teachers_text():
    """With a teacher (pretrained on datasets, where the list is one text) the teacher's layout stays and
    the rows come beside it as admissible_rows; the agent's encoder is the teacher's (weights equal, rep
    equal) plus the fresh scorer."""
    from ldd_train.models import DynamicsModel
    base = converter()
    flat = {**base.fields, "admissible": FieldInfo("text", "int64", (16,), vocab_size=len(WORDS) + 2)}
    torch.manual_seed(1)
    teacher = DynamicsModel("text", flat, "observation", {"emb": 8, "text_hidden": 8, "hidden": 16})
    env, o = OfflineAlfworld(), obs(CMDS)
    assert observations.for_agent(env, o, teacher=teacher, vocabs=base.vocabs).command_fields() == {}  # off
    conv = observations.for_agent(env, o, teacher=teacher, vocabs=base.vocabs, command_scorer="auto",
                                  command_len=LC)
    assert conv.fields["admissible"].shape == (16,) and conv.fields["admissible_rows"].shape == (K, LC)
    assert conv.sources == {"admissible_rows": "admissible"}
    assert conv.command_fields() == {"admissible_rows": K}
    assert conv.encoder_settings == {"command_scorer": True, "command_rows": "admissible_rows"}
    x = time_major(conv([o]))
    torch.testing.assert_close(x["admissible_rows"][0, 0], base([o])["admissible"][0])   # the same rows
    agent = Agent.from_teacher(teacher, K, settings=conv.encoder_settings)
    assert agent.scored == "admissible_rows" and agent.policy is None and agent.inputs == teacher.inputs
    assert all(torch.equal(v, teacher.encoder.state_dict()[k]) for k, v in agent.encoder.state_dict().items()
               if not k.startswith("command_query."))
    with torch.no_grad():
        agent.encoder.command_query.weight.mul_(100)
        out = agent(x)
        torch.testing.assert_close(out.rep, teacher.encoder(
            {n: x[n].transpose(0, 1) for n in teacher.inputs}).rep.transpose(0, 1))
        # the logits are the scores of the rows; a command's score follows its words, not its slot (the
        # context, the list as one text as the teacher reads it, does see the order: rep moves a little)
        rows = x["admissible_rows"].transpose(0, 1)
        scores = agent.encoder.score_commands(out.rep.transpose(0, 1), rows).transpose(0, 1)
        torch.testing.assert_close(out.logits[0, 0, :4], scores[0, 0, :4])
        perm = [3, 1, 0, 2]
        moved = agent.encoder.score_commands(out.rep.transpose(0, 1), rows[:, :, perm])[0, 0]
        torch.testing.assert_close(moved, scores[0, 0, perm], rtol=1e-5, atol=1e-5)
        assert (out.logits[0, 0, 4:] == MASKED_LOGIT).all() and scores[0, 0, :4].std() > 1e-3
    again = Agent.from_spec(json.loads(json.dumps(agent.spec())))
    assert again.scored == "admissible_rows"
    assert ObservationConverter.from_spec(json.loads(json.dumps(conv.spec()))).sources == conv.sources
    with pytest.raises(ValueError, match="only command_scorer and command_rows may be added"):
        Agent.from_teacher(teacher, K, settings={"hidden": 32})
    with pytest.raises(InputError, match="the teacher's encoder \\(grid_text\\) scores no command list"):
        other = SimpleNamespace(fields=flat, encoder_name="grid_text", settings={})   # reads no commands
        observations.for_agent(env, o, teacher=other, vocabs=base.vocabs, command_scorer="on")


def test_an_init_file_decides_whether_commands_are_scored(tmp_path):
    """``--init``: a teacher file gives its encoder, and on an ALFWorld-shaped environment the agent gets
    the command scorer on rows beside the teacher's one-text list (as with --teacher, not a slot head); an
    agent file keeps its trained head, so a slot head gets no command rows at all (none are tokenised,
    none reach the batch) and ``on`` is refused, as ``off`` is for an agent that scores."""
    from ldd_train.models import DynamicsModel
    from ldd_train.models.agent_file import init_agent, load_init, save_agent
    from ldd_train.models.teacher import save_teacher
    base = converter()
    flat = {**base.fields, "admissible": FieldInfo("text", "int64", (16,), vocab_size=len(WORDS) + 2)}
    vocabs = {n: v.to_json() for n, v in base.vocabs.items()}
    small = {"emb": 8, "text_hidden": 8, "hidden": 16}
    torch.manual_seed(2)
    teacher = DynamicsModel("text", flat, "observation", small)
    save_teacher(teacher, tmp_path / "teacher.pt", extra={"vocabs": vocabs})
    env, o = OfflineAlfworld(), obs(CMDS)

    init = load_init(tmp_path / "teacher.pt", K)
    conv = observations.for_agent(env, o, teacher=init.teacher, vocabs=init.vocabs, command_scorer="auto",
                                  command_len=LC)
    agent = init_agent(init, conv.fields, K, settings=conv.encoder_settings)
    assert agent.scored == "admissible_rows" and agent.policy is None
    assert all(torch.equal(v, teacher.encoder.state_dict()[k]) for k, v in agent.encoder.state_dict().items()
               if not k.startswith("command_query."))
    x = time_major(conv([o]))
    with torch.no_grad():
        out = agent(x)
    assert (out.logits[0, 0, 4:] == MASKED_LOGIT).all() and torch.isfinite(out.logits[0, 0, :4]).all()
    off = observations.for_agent(env, o, teacher=init.teacher, vocabs=init.vocabs, command_scorer="off")
    assert init_agent(init, off.fields, K, settings=off.encoder_settings).policy is not None

    # an agent file with a slot head (what ldd-train bc writes): no rows
    torch.manual_seed(3)
    save_agent(Agent("text", flat, K, small), tmp_path / "slots.pt", extra={"vocabs": vocabs})
    init = load_init(tmp_path / "slots.pt", K)
    conv = observations.for_agent(env, o, teacher=init.agent, vocabs=init.vocabs, command_scorer="auto",
                                  command_len=LC)
    assert conv.command_fields() == {} and conv.encoder_settings == {}
    assert "admissible_rows" not in conv.fields
    batch = conv([o, obs(CMDS[:2])])
    assert set(batch) == {"observation", "goal", "admissible", "action_mask"} and not conv._rows
    assert batch["admissible"].shape == (2, 16)   # the list as one text, as the agent was trained
    agent = init_agent(init, conv.fields, K, settings=conv.encoder_settings)
    assert agent.policy is not None and agent(time_major(batch)).logits.shape == (1, 2, K)
    with pytest.raises(InputError, match=r"^--command-scorer on: the --init agent's policy is a head over "
                                         r"the action slots .* leave --command-scorer at auto"):
        observations.for_agent(env, o, teacher=init.agent, vocabs=init.vocabs, command_scorer="on")

    # an agent file that scores commands (rows beside the text): its rows, under the key it reads
    beside = {"command_scorer": True, "command_rows": "admissible_rows"}
    scorer = Agent.from_teacher(teacher, K, settings=beside)
    save_agent(scorer, tmp_path / "scorer.pt", extra={"vocabs": vocabs})
    init = load_init(tmp_path / "scorer.pt", K)
    conv = observations.for_agent(env, o, teacher=init.agent, vocabs=init.vocabs, command_len=LC,
                                  command_scorer="auto")
    assert conv.command_fields() == {"admissible_rows": K} and conv.encoder_settings == {}
    again = init_agent(init, conv.fields, K)
    with torch.no_grad():
        torch.testing.assert_close(again(time_major(conv([o]))).logits, scorer(time_major(conv([o]))).logits)
    with pytest.raises(InputError, match=r"^--command-scorer off: the --init agent's policy scores the "
                                         r"commands of 'admissible_rows'"):
        observations.agent_command_scorer(init.agent, "off")
