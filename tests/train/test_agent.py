"""The agent (encoder + policy/value heads), the frozen teacher, distillation through them, and live
observations -> tensors matching what a dataset of the same game gives."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch

import ldd_data
import ldd_envs
from ldd_envs import exits
from ldd_envs.rollouts import ingest_rollouts
from ldd_train.data.stream import WindowStream
from ldd_train.data.vocab import load_vocab
from ldd_train.models import DynamicsModel, FieldInfo
from ldd_train.models.agent import MASKED_LOGIT, Agent, FrozenTeacher
from ldd_train.objectives import distillation_loss
from ldd_train.rl import observations

SMALL = {"emb": 8, "channels": 8, "layers": 2, "text_emb": 8, "text_hidden": 8, "hidden": 16}


@pytest.fixture(scope="module")
def exits_conv():
    env = ldd_envs.make("two-exits-v0")
    return observations.for_agent(env, vocab_episodes=100, episode_text_len=16)


def unroll(conv, T=4, B=3, seed=0):
    """Time-major observations of B two-exits episodes, T steps each (random actions, auto-reset)."""
    envs = [exits.TwoExitsEnv() for _ in range(B)]
    rng = np.random.default_rng(seed)
    obs = [e.reset(seed=seed * 100 + i)[0] for i, e in enumerate(envs)]
    steps, dones = [], []
    for _ in range(T):
        steps.append(conv(obs))
        done = []
        for i, e in enumerate(envs):
            o, _, term, trunc, _ = e.step(int(rng.choice([0, 3, 4])))
            if term or trunc:
                o = e.reset(seed=int(rng.integers(1 << 30)))[0]
            obs[i] = o
            done.append(term or trunc)
        dones.append(done)
    return {k: torch.stack([s[k] for s in steps]) for k in steps[0]}, torch.tensor(dones)


def teacher_model(fields, seed=1):
    torch.manual_seed(seed)
    return DynamicsModel("grid_text", fields, "symbols", SMALL)


def test_converter_fields_and_vocabulary_from_the_environment(exits_conv):
    conv = exits_conv
    assert set(conv.fields) == {"symbols", "task"}
    assert conv.fields["symbols"] == FieldInfo("grid", "uint8", (exits.H, exits.W), classes=exits.N_IDS)
    assert conv.fields["task"].kind == "episode_text" and conv.fields["task"].shape == (16,)
    vocab = conv.vocabs["task"]
    assert {w for t in exits.texts("test") for w in t.split()} <= set(vocab.itos)   # held-out words are known
    env = exits.TwoExitsEnv(split="test")
    o, _ = env.reset(seed=3)
    x = conv([o, o])
    assert x["symbols"].dtype == torch.uint8 and x["symbols"].shape == (2, exits.H, exits.W)
    assert x["task"].dtype == torch.int64 and x["task"].shape == (2, 16)
    assert vocab.decode(x["task"][0]) == o["task"] and (x["task"] != 1).all()
    assert x["action_mask"].tolist()[0] == [True, False, False, True, True]
    again = observations.ObservationConverter.from_spec(conv.spec())
    assert all(torch.equal(again([o])[k], conv([o])[k]) for k in x)


def test_agent_shapes_masking_and_time_major_transposition(exits_conv):
    torch.manual_seed(0)
    agent = Agent.for_fields(exits_conv.fields, exits.N_ACTIONS, settings=SMALL)
    assert agent.encoder_name == "grid_text"
    obs, done = unroll(exits_conv, T=5, B=3)
    out = agent(obs, agent.initial_state(3), done)
    assert out.logits.shape == (5, 3, 5) and out.value.shape == (5, 3) and out.rep.shape == (5, 3, 16)
    assert (out.logits[..., 1:3] == MASKED_LOGIT).all() and (out.logits[..., [0, 3, 4]] > -100).all()
    assert torch.isfinite(torch.log_softmax(out.logits, -1)[..., [0, 3, 4]]).all()
    # the encoder reads [B, T]: the agent's [T, B] output is its transpose, step by step
    bt = {k: obs[k].transpose(0, 1) for k in agent.inputs}
    enc = agent.encoder(bt, agent.initial_state(3), done.transpose(0, 1))
    torch.testing.assert_close(out.rep, enc.rep.transpose(0, 1))
    # one call over T steps = T calls of one step, resetting the state after each done step
    state = agent.initial_state(3)
    for t in range(5):
        o = agent({k: v[t:t + 1] for k, v in obs.items()}, state, None)
        torch.testing.assert_close(o.logits[0], out.logits[t], atol=1e-5, rtol=1e-5)
        keep = (~done[t]).float()[:, None]
        state = tuple(s * keep for s in o.state)
    # spec round trip
    twin = Agent.from_spec(agent.spec())
    twin.load_state_dict(agent.state_dict())
    torch.testing.assert_close(twin(obs, None, done).logits, agent(obs, None, done).logits)


def test_from_teacher_copies_the_encoder_and_init_none_does_not(exits_conv):
    teacher = teacher_model(exits_conv.fields)
    student = Agent.from_teacher(teacher, exits.N_ACTIONS)
    t_sd, s_sd = teacher.encoder.state_dict(), student.encoder.state_dict()
    assert t_sd.keys() == s_sd.keys() and all(torch.equal(t_sd[k], s_sd[k]) for k in t_sd)
    assert all(p.data_ptr() != q.data_ptr()
               for p, q in zip(teacher.parameters(), student.encoder.parameters()))
    fresh = Agent.from_teacher(teacher, exits.N_ACTIONS, init="none")
    assert fresh.spec() == student.spec()
    assert not all(torch.equal(t_sd[k], v) for k, v in fresh.encoder.state_dict().items())
    with pytest.raises(ValueError, match="init"):
        Agent.from_teacher(teacher, exits.N_ACTIONS, init="sometimes")


def test_frozen_teacher_keeps_its_own_state_and_predicts_the_next_grid(exits_conv):
    model = teacher_model(exits_conv.fields)
    teacher = FrozenTeacher(model)
    assert not model.training and not any(p.requires_grad for p in model.parameters())
    obs, done = unroll(exits_conv, T=4, B=2)
    out = teacher(obs, teacher.initial_state(2), done)
    logits, enc = model({k: obs[k].transpose(0, 1) for k in model.inputs}, None, done.transpose(0, 1))
    torch.testing.assert_close(out.rep, enc.rep.transpose(0, 1))
    assert out.prediction.shape == (4, 2, exits.H, exits.W) and out.prediction.dtype == torch.int64
    assert torch.equal(out.prediction, logits.argmax(-1).transpose(0, 1))
    rep, state = teacher.rep(obs, None, done)
    torch.testing.assert_close(rep, out.rep)
    # stepping one step at a time carries the same state as the whole unroll
    s = teacher.initial_state(2)
    for t in range(4):
        s = teacher.step_state({k: v[t:t + 1] for k, v in obs.items()}, s, done[t:t + 1])
    torch.testing.assert_close(s, state)
    assert teacher.target == "symbols" and not out.rep.requires_grad


def test_distillation_alone_pulls_the_student_to_the_frozen_teacher(exits_conv):
    model = teacher_model(exits_conv.fields, seed=3)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    before = buf.getvalue()
    teacher = FrozenTeacher(model)
    torch.manual_seed(4)
    student = Agent.from_teacher(model, exits.N_ACTIONS, init="none")   # LDD without initialisation
    obs, done = unroll(exits_conv, T=4, B=8, seed=1)
    target = teacher(obs, None, done, predict=False).rep
    opt = torch.optim.Adam(student.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss = distillation_loss(student(obs, None, done).rep, target, "mse", "all")
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = float(distillation_loss(student(obs, None, done).rep, target))
    assert first > 0 and final < first / 100, (first, final)
    assert all(p.grad is None for p in model.parameters())
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    assert buf.getvalue() == before                       # the teacher is byte-identical after training


def test_a_teacher_that_reads_fields_the_environment_lacks_is_refused(exits_conv):
    fields = dict(exits_conv.fields, inventory=FieldInfo("text", "int64", (8,), vocab_size=5))
    model = DynamicsModel("grid_text", fields, "symbols", SMALL)
    vocabs = {n: v.to_json() for n, v in exits_conv.vocabs.items()}
    env = exits.TwoExitsEnv()
    with pytest.raises(ValueError, match=r"inventory"):
        observations.for_agent(env, teacher=model, vocabs=vocabs)
    ok = DynamicsModel("grid_text", exits_conv.fields, "symbols", SMALL)
    with pytest.raises(ValueError, match="no vocabulary"):
        observations.for_agent(env, teacher=ok, vocabs={})
    assert observations.for_agent(env, teacher=ok, vocabs=vocabs).fields == exits_conv.fields


def test_a_dataset_step_and_the_live_observation_of_that_state_give_identical_tensors(tmp_path):
    """RTFM: a symbol grid, step text (inventory) and episode text (manual, task)."""
    ingest_rollouts("rtfm-s1-v0", tmp_path / "ds", 4, policy="expert", seed=5, action_free=False,
                    progress=False)
    ds = ldd_data.open(tmp_path / "ds")
    vocabs = {n: load_vocab(ds, n) for n in ("inventory", "manual", "task")}
    total = ds.num_steps
    stream = WindowStream(ds, batch_size=1, seq_len=total, fields=["symbols", "inventory", "action"],
                          episode_text=("manual", "task"), text_len=32, episode_text_len=128, shuffle=False,
                          epochs=1, prefetch=0, vocabs=vocabs)
    batch = next(iter(stream))
    fields = {"symbols": FieldInfo("grid", "uint8", (6, 6, 2), classes=ldd_envs.rtfm.N_IDS),
              "inventory": FieldInfo("text", "int64", (32,), vocab_size=len(vocabs["inventory"])),
              "manual": FieldInfo("episode_text", "int64", (128,), vocab_size=len(vocabs["manual"])),
              "task": FieldInfo("episode_text", "int64", (128,), vocab_size=len(vocabs["task"]))}
    torch.manual_seed(0)
    model = DynamicsModel("grid_text", fields, "symbols", SMALL)
    env = ldd_envs.make("rtfm-s1-v0")
    conv = observations.for_agent(env, teacher=model, vocabs={n: v.to_json() for n, v in vocabs.items()})
    import json
    checked_inventory = False
    for row in ds.episodes.to_pylist():
        lo, n = row["offset"], row["length"]
        obs, _ = env.reset(seed=json.loads(row["metadata"])["env_seed"])
        live = [obs]
        for a in batch["action"][0, lo:lo + n - 1].tolist():
            live.append(env.step(a)[0])
        x = conv(live)
        for k in fields:
            want = batch[k][0, lo:lo + n]
            assert x[k].dtype == want.dtype and torch.equal(x[k], want), k
        checked_inventory |= bool((x["inventory"] > 1).any())
        # and the teacher reads both the same way ([T, B] here, [B, T] in pretraining)
        rep = FrozenTeacher(model).rep({k: v.unsqueeze(1) for k, v in x.items()})[0][:, 0]
        with torch.no_grad():
            want_rep = model.encoder({k: batch[k][:, lo:lo + n] for k in model.inputs}).rep[0]
        torch.testing.assert_close(rep, want_rep)
    assert checked_inventory      # the expert picks items up: step text with real words was compared


class QuietExits(exits.TwoExitsEnv):
    """Two exits whose task is episode text only (like NetHack's): not in the observations."""

    def _obs(self):
        o = super()._obs()
        del o["task"]
        return o


def test_episode_text_missing_from_observations_is_taken_from_the_episode(exits_conv):
    env = QuietExits()
    obs, _ = env.reset(seed=2)
    task = env.task
    conv = observations.for_agent(env, obs, vocab_episodes=20, episode_text_len=16)   # resets env
    assert conv.constants == {"task": task} and "task" in conv.fields
    assert conv.vocabs["task"].decode(conv([obs])["task"][0]) == task
    model = DynamicsModel("grid_text", exits_conv.fields, "symbols", SMALL)
    vocabs = {n: v.to_json() for n, v in exits_conv.vocabs.items()}
    obs, _ = env.reset(seed=3)
    assert observations.for_agent(env, obs, teacher=model, vocabs=vocabs).constants == {"task": env.task}
