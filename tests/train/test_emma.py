"""The EMMA encoder: entities find their sentence, it plugs into the agent and the dynamics model, and
the text encoder can be a local BERT-like model."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import ldd_envs
import ldd_envs.messenger  # noqa: F401
from ldd_train.models import DynamicsModel, FieldInfo, build_encoder
from ldd_train.models.agent import Agent
from ldd_train.data.vocab import tokenize
from ldd_train.models.emma import EmmaEncoder, split_sentences
from ldd_train.rl import observations

SMALL = {"emb": 16, "text_emb": 16, "text_hidden": 16, "channels": 8, "hidden": 32}
NAMES = ["alpha", "bravo", "charlie", "delta", "echo", "foxtrot"]     # entity ids 2..7
ROLES = ["enemy", "message", "goal"]
FILLER = ["the", "is", "a", "very", "really", "here"]
WORDS = ["<pad>", "<unk>"] + NAMES + ROLES + FILLER
ID = {w: i for i, w in enumerate(WORDS)}
L, S_LEN = 18, 6
STEPS = 60


def constructed_batch(rng, n):
    """n games: 3 of the 6 entities on the grid (ids 2..7), the agent (15); a manual of 3 sentences
    "<filler> <name> is <role> <filler>..." in a random order; the target is each entity's role."""
    grid = np.zeros((n, 10, 10, 3), np.int64)
    flat = np.zeros((n, L), np.int64)
    sents = np.zeros((n, 3, S_LEN), np.int64)
    lengths = np.zeros((n, 3), np.uint8)                 # words per sentence, in manual order
    spans = np.zeros((n, 3, 2), np.int64)            # token span of each entity's sentence in ``flat``
    cells = np.zeros((n, 3, 2), np.int64)
    roles = np.zeros((n, 3), np.int64)
    # all random draws at once (numpy per-call overhead dominates otherwise)
    ents = rng.random((n, 6)).argsort(1)[:, :3]
    pos = rng.random((n, 100)).argsort(1)[:, :4]
    order = rng.random((n, 3)).argsort(1)
    pre, post = rng.integers(0, 3, (n, 3)), rng.integers(0, 2, (n, 3))
    fill = rng.integers(0, len(FILLER), (n, 3, 3)) + ID[FILLER[0]]
    ys, xs = pos // 10, pos % 10
    rows = np.arange(n)[:, None]
    grid[rows, ys[:, :3], xs[:, :3], 0] = ents + 2
    grid[np.arange(n), ys[:, 3], xs[:, 3], 1] = 15
    cells[..., 0], cells[..., 1] = ys[:, :3], xs[:, :3]
    roles[:] = np.arange(3)
    for i in range(n):
        k = 0
        for slot, j in enumerate(order[i]):
            ids = ([*fill[i, slot, :pre[i, slot]], ID[NAMES[ents[i, j]]], ID["is"], ID[ROLES[j]]]
                   + list(fill[i, slot, 2:2 + post[i, slot]]))
            flat[i, k:k + len(ids)] = ids
            spans[i, j] = (k, k + len(ids))
            sents[i, slot, :len(ids)] = ids
            lengths[i, slot] = len(ids)
            k += len(ids)
    return (torch.from_numpy(grid), torch.from_numpy(flat), torch.from_numpy(sents), spans, cells,
            torch.from_numpy(roles), torch.from_numpy(lengths))


@pytest.mark.parametrize("layout", ["tokens", "sentences", "lengths"])
def test_each_entity_attends_to_the_sentence_that_names_it(layout):
    """tokens: the flat manual; sentences: [3, S_LEN] rows; lengths: the flat manual cut by the
    words-per-sentence field the -upstream environments give."""
    torch.manual_seed(0)
    shape = (3, S_LEN) if layout == "sentences" else (L,)
    fields = {"symbols": FieldInfo("grid", "uint8", (10, 10, 3), classes=17),
              "manual": FieldInfo("episode_text", "int64", shape, vocab_size=len(WORDS))}
    if layout == "lengths":
        fields["manual_sentence_len"] = FieldInfo("scalar", "uint8", (3,))
    enc = EmmaEncoder(fields, recurrent=False, **SMALL)
    probe = torch.nn.Linear(16, 3)
    opt = torch.optim.Adam([*enc.parameters(), *probe.parameters()], lr=2e-2)
    rng = np.random.default_rng(0)

    def run(n):
        grid, flat, sents, spans, cells, roles, lengths = constructed_batch(rng, n)
        obs = {"symbols": grid, "manual": sents if layout == "sentences" else flat,
               "manual_sentence_len": lengths}
        if layout == "lengths":
            assert torch.equal(split_sentences(flat, lengths, S_LEN), sents)
        placed, weights = enc.attend(obs)
        idx = torch.arange(n).unsqueeze(1)
        ys, xs = torch.from_numpy(cells[..., 0]), torch.from_numpy(cells[..., 1])
        vec = placed.permute(0, 2, 3, 1)[idx, ys, xs]
        return vec, weights, roles, spans, cells, sents

    for _ in range(STEPS):
        vec, _, roles, *_ = run(32)
        loss = torch.nn.functional.cross_entropy(probe(vec).flatten(0, 1), roles.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        vec, weights, roles, spans, cells, sents = run(120)
        acc = (probe(vec).argmax(-1) == roles).float().mean().item()
        mass = []
        for i in range(120):
            for j in range(3):
                w = weights[i, cells[i, j, 0], cells[i, j, 1], 0]          # the entity's layer
                if layout == "tokens":
                    mass.append(w[spans[i, j, 0]:spans[i, j, 1]].sum().item())
                else:   # the sentence holding this entity's role word
                    slot = [s for s in range(3) if ID[ROLES[j]] in sents[i, s].tolist()][0]
                    mass.append(w[slot].item())
    assert acc > 0.95, acc
    assert np.mean(mass) > 0.9, np.mean(mass)
    # a cell with no entity reads nothing; the agent's cell is not an attention query
    assert weights[..., 1:, :].abs().sum() == 0


@pytest.fixture(scope="module")
def messenger_conv():
    env = ldd_envs.make("messenger-stage2-upstream")
    return env, observations.for_agent(env, encoder="emma", vocab_episodes=30, episode_text_len=48)


def test_emma_in_the_agent_and_the_dynamics_model(messenger_conv):
    env, conv = messenger_conv
    assert set(conv.fields) == {"symbols", "manual", "manual_sentence_len"}
    assert conv.fields["manual"].kind == "episode_text"
    # the words-per-sentence field cuts the tokenised manual back into the environment's sentences
    vocab = conv.vocabs["manual"]
    for seed in range(20):
        o = env.reset(seed=seed)[0]
        assert o["manual_sentence_len"].tolist() == [len(tokenize(x)) for x in env.manual_sentences]
        rows = split_sentences(conv([o])["manual"], torch.from_numpy(o["manual_sentence_len"])[None], 32)[0]
        assert rows.tolist() == [vocab.encode(x, 32).tolist() for x in env.manual_sentences]
    obs = [env.reset(seed=s)[0] for s in range(4)]
    x = {k: v.unsqueeze(0) for k, v in conv(obs).items()}            # [T=1, B=4] time-major for the agent
    torch.manual_seed(0)
    agent = Agent.for_fields(conv.fields, 5, encoder="emma", settings=SMALL)
    out = agent(x)
    logits = out[0] if isinstance(out, tuple) else out.logits
    assert logits.shape[-1] == 5 and torch.isfinite(logits).all()
    model = DynamicsModel("emma", conv.fields, "symbols", SMALL)
    b = {k: v.unsqueeze(1) for k, v in conv(obs).items()}            # [B, T=1]
    pred, enc_out = model(b)
    assert pred.shape == (4, 1, 10, 10, 3, conv.fields["symbols"].classes)
    assert enc_out.cells.shape == (4, 1, 16, 10, 10) and enc_out.rep.shape == (4, 1, 32)
    again = DynamicsModel.from_spec(model.spec())
    again.load_state_dict(model.state_dict())
    assert torch.equal(again(b)[0], pred)
    loss = pred.logsumexp(-1).mean()
    loss.backward()
    assert model.encoder.sprite.weight.grad.abs().sum() > 0 and model.encoder.key.weight.grad.abs().sum() > 0


def test_bad_settings_are_named():
    fields = {"symbols": FieldInfo("grid", "uint8", (10, 10, 3), classes=17)}
    with pytest.raises(ValueError, match="manual as a text field"):
        build_encoder("emma", fields)
    fields["manual"] = FieldInfo("episode_text", "int64", (8,), vocab_size=5)
    with pytest.raises(ValueError, match="text_encoder 'gpt'"):
        build_encoder("emma", fields, text_encoder="gpt")
    with pytest.raises(ValueError, match="needs bert_path"):
        build_encoder("emma", fields, text_encoder="bert")


def test_local_bert_text_encoder(tmp_path):
    transformers = pytest.importorskip("transformers",
                                       reason="transformers is not installed (optional extra: ldd[bert])")
    pieces = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", "alpha", "is", "the", "en", "##emy", "goal"]
    tok = transformers.BertTokenizer(vocab={p: i for i, p in enumerate(pieces)})
    tok.save_pretrained(tmp_path)
    torch.manual_seed(0)
    cfg = transformers.BertConfig(vocab_size=len(pieces), hidden_size=16, num_hidden_layers=1,
                                  num_attention_heads=2, intermediate_size=32, max_position_embeddings=64)
    transformers.BertModel(cfg).eval().save_pretrained(tmp_path)
    words = ["<pad>", "<unk>", "alpha", "is", "the", "enemy", "goal", "zulu"]     # our vocabulary ids
    fields = {"symbols": FieldInfo("grid", "uint8", (10, 10, 3), classes=17),
              "manual": FieldInfo("episode_text", "int64", (8,), vocab_size=len(words))}
    enc = build_encoder("emma", fields, text_encoder="bert", bert_path=str(tmp_path), vocab_path=words,
                        **SMALL)
    enc.eval()
    text = "the alpha is the enemy"
    ids = torch.tensor([[words.index(w) for w in text.split()] + [0, 0, 0]])
    feats, mask = enc.text(ids)
    assert feats.shape == (1, 8, 16) and mask.tolist() == [[True] * 5 + [False] * 3]
    # the same text through the model directly: "enemy" is two pieces, its feature their mean
    ref_ids = tok(text, return_tensors="pt")
    with torch.no_grad():
        ref = transformers.BertModel.from_pretrained(tmp_path).eval()(**ref_ids).last_hidden_state[0]
    assert tok.convert_ids_to_tokens(ref_ids["input_ids"][0]) == \
        ["[CLS]", "the", "alpha", "is", "the", "en", "##emy", "[SEP]"]
    want = torch.stack([ref[1], ref[2], ref[3], ref[4], (ref[5] + ref[6]) / 2])
    assert torch.allclose(feats[0, :5], want, atol=1e-5)
    assert not any(p.requires_grad for p in enc.text.model.parameters())   # frozen as upstream
    out = enc({"symbols": torch.zeros(1, 1, 10, 10, 3, dtype=torch.uint8), "manual": ids.unsqueeze(1)})
    assert out.rep.shape == (1, 1, 32)
    with pytest.raises(ValueError, match="ids, the manual field has"):
        build_encoder("emma", fields, text_encoder="bert", bert_path=str(tmp_path), vocab_path=words[:3])
    with pytest.raises(ValueError, match="no such folder"):
        build_encoder("emma", fields, text_encoder="bert", bert_path=str(tmp_path / "none"), vocab_path=words)


def test_history_stacks_the_last_frames_and_forgets_at_episode_ends(messenger_conv):
    env, conv = messenger_conv
    torch.manual_seed(0)
    enc = build_encoder("emma", conv.fields, recurrent=False, history=3, **SMALL).eval()
    assert enc.conv.in_channels == 3 * SMALL["emb"]                   # upstream's shape: 3 frames
    obs, _ = env.reset(seed=0)
    frames = [conv([obs])]
    rng = np.random.default_rng(0)
    while len(frames) < 6:
        obs, _, term, trunc, _ = env.step(int(rng.integers(5)))
        frames.append(conv([obs]) if not (term or trunc) else conv([env.reset(seed=len(frames))[0]]))
    x = {k: torch.stack([f[k] for f in frames], 1) for k in frames[0] if k in enc.inputs}   # [1, 6, ...]
    done = torch.zeros(1, 6, dtype=torch.bool)
    with torch.no_grad():
        full = enc(x, enc.initial_state(1), done)
        a = enc({k: v[:, :4] for k, v in x.items()}, enc.initial_state(1), done[:, :4])
        b = enc({k: v[:, 4:] for k, v in x.items()}, a.state, done[:, 4:])
        assert torch.allclose(torch.cat([a.rep, b.rep], 1), full.rep, atol=1e-6)   # state carries the frames
        moved = dict(x)
        moved["symbols"] = x["symbols"].clone()
        moved["symbols"][0, 0] = torch.roll(x["symbols"][0, 0], 3, dims=0)
        changed = (enc(moved, enc.initial_state(1), done).rep - full.rep).abs().sum(-1)[0] > 1e-6
        assert changed.tolist() == [True, True, True, False, False, False]   # step 0 is seen for 3 steps
        done[0, 1] = True                                                    # an episode ends at step 1
        base = enc(x, enc.initial_state(1), done).rep
        changed = (enc(moved, enc.initial_state(1), done).rep - base).abs().sum(-1)[0] > 1e-6
        assert changed.tolist() == [True, True, False, False, False, False]
    agent = Agent.for_fields(conv.fields, 5, encoder="emma", settings={**SMALL, "history": 3})
    out = agent({k: v.unsqueeze(0) for k, v in frames[0].items()}, agent.initial_state(1))
    assert len(out.state) == 2 and out.state[1].shape == (1, 2, SMALL["emb"], 10, 10)
