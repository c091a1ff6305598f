"""grid_text: words on the grid embedded with the manual's table, and the small / paper size presets."""
from __future__ import annotations

import json
import logging

import pytest
import torch

import ldd_envs
from ldd_envs.rtfm import WORDS
from ldd_envs.rtfm.env import WORDS_MARK as ENV_WORDS_MARK
from ldd_train.models import DynamicsModel, FieldInfo
from ldd_train.models.grid_text import SIZES, WORDS_MARK, GridTextEncoder, declared_words
from ldd_train.rl.observations import for_agent


@pytest.fixture(scope="module")
def simple():
    torch.manual_seed(0)
    env = ldd_envs.make("rtfm-simple-v0")
    conv = for_agent(env, vocab_episodes=30)
    obs, _ = env.reset(seed=4)
    return env, conv, obs


def test_fields_carry_the_words_of_both_sides(simple):
    env, conv, _ = simple
    assert WORDS_MARK == ENV_WORDS_MARK
    f = conv.fields["cell_words"]
    assert f.tokens == WORDS and f.classes == len(WORDS) and f.shape == (6, 6, 4)
    assert conv.fields["manual"].tokens == tuple(conv.vocabs["manual"].itos)
    assert FieldInfo.from_dict(f.to_dict()) == f
    assert "tokens" not in conv.fields["symbols"].to_dict()        # old specs stay as they were
    assert declared_words("entity ids per cell") == ()


def test_cell_words_use_the_manual_embedding_rows(simple):
    env, conv, obs = simple
    enc = GridTextEncoder(conv.fields)
    assert enc.inputs[:2] == ("symbols", "cell_words") and enc.word_host == "manual"
    manual = conv.vocabs["manual"]
    w = WORDS.index("fire")
    ids = torch.zeros(1, 6, 6, 4, dtype=torch.long)
    ids[0, 2, 3, :2] = torch.tensor([w, WORDS.index("wolf")])
    ids[0, 1, 1, 0] = WORDS.index("you")                                # not a manual word
    got = enc._cell_words(ids)
    table = enc.text["manual"].emb.weight
    want = table[manual.stoi["fire"]] + table[manual.stoi["wolf"]]
    assert torch.allclose(got[0, :, 2, 3], want)
    assert torch.allclose(got[0, :, 0, 0], torch.zeros_like(want))    # padding adds nothing
    own = int(enc.word_index[WORDS.index("you")]) - len(manual)       # a row after the manual's
    assert "you" not in manual.stoi and own >= 0 and torch.allclose(got[0, :, 1, 1], enc.word_own.weight[own])
    # the grid path trains the manual's table
    got.sum().backward()
    assert table.grad[manual.stoi["fire"]].abs().sum() > 0


def test_words_change_the_representation_and_can_be_left_out(simple):
    env, conv, obs = simple
    x = {k: v.unsqueeze(1) for k, v in conv([obs]).items()}
    torch.manual_seed(1)
    m = DynamicsModel("grid_text", conv.fields, "symbols").eval()
    rep = m.encoder(x).rep
    x2 = dict(x, cell_words=torch.zeros_like(x["cell_words"]))
    assert not torch.allclose(rep, m.encoder(x2).rep)
    off = GridTextEncoder(conv.fields, words=False)
    assert "cell_words" not in off.inputs and not hasattr(off, "word_own")


def test_without_word_lists_the_words_get_their_own_table(simple, caplog):
    env, conv, _ = simple
    bare = {n: FieldInfo(f.kind, f.dtype, f.shape, f.vocab_size, f.classes) for n, f in conv.fields.items()}
    with caplog.at_level(logging.WARNING):
        enc = GridTextEncoder(bare)
    assert enc.word_host is None and enc.word_own.num_embeddings == len(WORDS)
    assert "own table" in caplog.text


def test_size_presets(simple):
    env, conv, obs = simple
    small, paper = GridTextEncoder(conv.fields), GridTextEncoder(conv.fields, size="paper")
    assert (small.rep_dim, small.cell_dim, len(small.layers)) == (128, 32, 3)
    assert (paper.rep_dim, paper.cell_dim, paper.text_dim, len(paper.layers)) == (400, 64, 400, 5)
    assert paper.text["manual"].emb.embedding_dim == SIZES["paper"]["text_emb"] == 100
    n = [sum(p.numel() for p in e.parameters()) for e in (small, paper)]
    assert 10 * n[0] < n[1]
    mixed = GridTextEncoder(conv.fields, size="paper", hidden=64)
    assert mixed.rep_dim == 64 and len(mixed.layers) == 5
    with pytest.raises(ValueError, match="size must be one of"):
        GridTextEncoder(conv.fields, size="huge")
    x = {k: v.unsqueeze(1) for k, v in conv([obs, obs]).items()}
    assert paper(x).rep.shape == (2, 1, 400)


def test_model_size_option_reaches_pretraining(tmp_path):
    """`pretrain --model-size paper` builds grid_text at the paper's sizes (a named preset, the same as
    --model-args size=paper; explicit settings still win)."""
    from ldd_envs.rollouts import ingest_rollouts
    from ldd_train.config import PretrainConfig
    from ldd_train.loops.pretrain import pretrain
    ingest_rollouts("two-exits-v0", tmp_path / "ds", 12, progress=False)
    runs = {}
    for size in ("small", "paper"):
        out = tmp_path / size
        pretrain(PretrainConfig(dataset=str(tmp_path / "ds"), out=str(out), steps=1, batch_size=2, seq_len=2,
                                eval_every=0, holdout=0.0, progress=False, threads=1, model_size=size))
        runs[size] = json.loads((out / "config.json").read_text())
    assert runs["paper"]["model"]["settings"]["size"] == "paper"
    assert runs["paper"]["config"]["model_size"] == "paper"
    sizes = {k: (tmp_path / k / "teacher.pt").stat().st_size for k in runs}
    assert sizes["paper"] > 5 * sizes["small"]   # the weights themselves: the paper's is far larger
