from __future__ import annotations

import pytest
import torch

from ldd_train.models import ENCODERS, DynamicsModel, FieldInfo, TextEncoder, load_model, save_teacher
from ldd_train.models.base import Core, encode_distinct
from ldd_train.objectives import dynamics_terms, valid_transitions

B, T, L = 2, 3, 6


def nethack_fields(text=("message", "status")):
    f = {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256),
         "tty_colors": FieldInfo("grid", "int8", (24, 80), classes=32),
         "tty_cursor": FieldInfo("scalar", "uint8", (2,))}
    for n in text:
        f[n] = FieldInfo("text", "int64", (L,), vocab_size=20)
    return f


def nethack_obs(g):
    return {"tty_chars": torch.randint(32, 127, (B, T, 24, 80), generator=g, dtype=torch.uint8),
            "tty_colors": torch.randint(0, 16, (B, T, 24, 80), generator=g, dtype=torch.int8),
            "tty_cursor": torch.stack([torch.randint(1, 22, (B, T), generator=g),
                                       torch.randint(0, 80, (B, T), generator=g)], -1).to(torch.uint8),
            "message": torch.randint(0, 20, (B, T, L), generator=g),
            "status": torch.randint(0, 20, (B, T, L), generator=g)}


def test_registry_has_the_three_families():
    assert {"nethack", "grid_text", "text"} <= set(ENCODERS)


@pytest.mark.parametrize("name", ["nethack", "grid_text", "text"])
def test_encoder_interface_and_dynamics_shapes(name):
    g = torch.Generator().manual_seed(0)
    if name == "nethack":
        fields, obs, target, tshape = nethack_fields(), nethack_obs(g), "tty_chars", (24, 80)
    elif name == "grid_text":
        fields = {"symbols": FieldInfo("grid", "uint8", (5, 7, 2), classes=11),
                  "inventory": FieldInfo("text", "int64", (L,), vocab_size=9),
                  "manual": FieldInfo("episode_text", "int64", (L,), vocab_size=13)}
        obs = {"symbols": torch.randint(0, 11, (B, T, 5, 7, 2), generator=g, dtype=torch.uint8),
               "inventory": torch.randint(0, 9, (B, T, L), generator=g),
               "manual": torch.randint(0, 13, (B, T, L), generator=g)}
        target, tshape = "symbols", (5, 7, 2)
    else:
        fields = {"observation": FieldInfo("text", "int64", (L,), vocab_size=30),
                  "admissible": FieldInfo("text", "int64", (L,), vocab_size=30),
                  "goal": FieldInfo("episode_text", "int64", (L,), vocab_size=30)}
        obs = {n: torch.randint(0, 30, (B, T, L), generator=g) for n in fields}
        target, tshape = "observation", (L,)
    model = DynamicsModel(name, fields, target)
    assert set(model.inputs) == set(fields)   # every field given is read
    out = model.encoder(obs)
    assert out.rep.shape == (B, T, model.encoder.rep_dim)
    assert out.cells.shape[:3] == (B, T, model.encoder.cell_dim)
    logits, _ = model(obs, last=2)
    assert logits.shape == (B, 2, *tshape, model.classes)
    # an untrained decoder starts at the copy-last-frame prediction (NetHack: with a blank message row)
    ids = obs[target][:, -2:].long()
    if name == "nethack":
        ids[:, :, 0] = 32
    assert (logits.argmax(-1) == ids).float().mean() > 0.99


def test_nethack_head_is_small():
    model = DynamicsModel("nethack", nethack_fields(), "tty_chars")
    counts = model.parameter_counts()
    # the upstream Linear(512, 24*80*256) head alone is ~252M parameters
    assert counts["dynamics_head"] < 1_000_000, counts
    assert counts["total"] < 5_000_000, counts


def test_core_forgets_after_done():
    core = Core(4, 8)
    x = torch.randn(1, 5, 4)
    done = torch.tensor([[False, True, False, False, False]])
    out, _ = core(x, None, done)
    fresh, _ = core(x[:, 2:], None, None)
    assert torch.allclose(out[:, 2:], fresh, atol=1e-6)
    not_reset, _ = core(x, None, None)
    assert not torch.allclose(not_reset[:, 2:], fresh, atol=1e-4)


def test_encode_distinct_matches_direct():
    enc = TextEncoder(20, 8, 8)
    ids = torch.tensor([[3, 4, 0], [3, 4, 0], [5, 0, 0], [0, 0, 0]])
    f1, s1, m1 = encode_distinct(enc, ids)
    f2, s2, m2 = enc(ids)
    assert torch.allclose(f1, f2, atol=1e-6) and torch.allclose(s1, s2, atol=1e-6) and torch.equal(m1, m2)
    assert torch.all(s1[3] == 0)  # all padding -> zeros


def _logits(model, obs):
    with torch.no_grad():
        return model(obs, last=1)[0]


@pytest.mark.parametrize("dropped, rows", [(("message",), [0]), (("status",), [22, 23]),
                                           (("message", "status"), [0, 22, 23])])
def test_nethack_ablation_removes_text_from_input(dropped, rows):
    """With a text field dropped, neither its tokens nor its screen rows reach the prediction; with
    it kept, they do."""
    g = torch.Generator().manual_seed(1)
    keep = [n for n in ("message", "status") if n not in dropped]
    torch.manual_seed(0)
    model = DynamicsModel("nethack", nethack_fields(keep), "tty_chars").eval()
    assert not set(dropped) & set(model.inputs)
    obs = nethack_obs(g)
    base = _logits(model, obs)
    other = {k: v.clone() for k, v in obs.items()}
    for r in rows:
        other["tty_chars"][:, :, r] = torch.randint(32, 127, (B, T, 80), generator=g, dtype=torch.uint8)
    for n in dropped:
        other[n] = torch.randint(2, 20, (B, T, L), generator=g)
    changed = _logits(model, other)
    # predictions for the rows of the map are unaffected by the dropped field's rows and tokens
    assert torch.allclose(base[:, :, 1:22], changed[:, :, 1:22], atol=1e-5)
    # and a kept field does reach the model
    if keep:
        k = keep[0]
        other = {kk: v.clone() for kk, v in obs.items()}
        other[k] = torch.randint(2, 20, (B, T, L), generator=g)
        assert not torch.allclose(base, _logits(model, other), atol=1e-5)


def test_grid_text_uses_text_and_its_absence():
    g = torch.Generator().manual_seed(2)
    fields = {"symbols": FieldInfo("grid", "uint8", (4, 4), classes=5),
              "manual": FieldInfo("episode_text", "int64", (L,), vocab_size=13)}
    obs = {"symbols": torch.randint(0, 5, (B, T, 4, 4), generator=g, dtype=torch.uint8),
           "manual": torch.randint(2, 13, (B, T, L), generator=g)}
    torch.manual_seed(0)
    with_text = DynamicsModel("grid_text", fields, "symbols").eval()
    other = dict(obs, manual=torch.randint(2, 13, (B, T, L), generator=g))
    assert not torch.allclose(_logits(with_text, obs), _logits(with_text, other), atol=1e-6)
    no_text = DynamicsModel("grid_text", {"symbols": fields["symbols"]}, "symbols").eval()
    assert no_text.inputs == ("symbols",)
    assert _logits(no_text, {"symbols": obs["symbols"]}).shape == (B, 1, 4, 4, 5)


def test_dynamics_terms_numbers():
    # 1 frame of 4 cells, 3 classes; previous [0, 1, 2, 2], target [0, 1, 1, 2]
    prev = torch.tensor([[[0, 1, 2, 2]]])
    target = torch.tensor([[[0, 1, 1, 2]]])
    logits = torch.full((1, 1, 4, 3), -10.0)
    for i, c in enumerate([0, 1, 1, 0]):          # right, right, right (the changed cell), wrong
        logits[0, 0, i, c] = 10.0
    valid = torch.tensor([[True]])
    t = dynamics_terms(logits, target, prev, valid)
    assert t["cell_acc"].item() == pytest.approx(0.75)
    assert t["changed_acc"].item() == pytest.approx(1.0)
    assert t["copy_acc"].item() == pytest.approx(0.75)
    assert t["cells"].item() == 4 and t["changed"].item() == 1
    assert t["loss"].item() == pytest.approx(20.0 / 4, rel=1e-3)   # one cell costs ~20 nats
    t = dynamics_terms(logits, target, prev, torch.tensor([[False]]))
    assert t["cells"].item() == 0 and t["loss"].item() == 0


def test_valid_transitions_stop_at_episode_ends():
    mask = torch.tensor([[True, True, True, True, False]])
    done = torch.tensor([[False, True, False, True, False]])
    assert valid_transitions(mask, done).tolist() == [[True, False, True, False]]


def test_teacher_round_trip(tmp_path):
    fields = {"symbols": FieldInfo("grid", "uint8", (4, 4), classes=5)}
    model = DynamicsModel("grid_text", fields, "symbols", {"hidden": 32}, {"hidden": 16})
    save_teacher(model, tmp_path / "teacher.pt")
    again = load_model(tmp_path / "teacher.pt")
    assert again.spec() == model.spec()
    for (k, a), (_, b) in zip(model.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a, b), k


def test_build_encoder_makes_a_teachers_encoder_by_name():
    """A student shaped like a teacher: same encoder class, inputs and parameter shapes; the weights
    copy over one to one."""
    from ldd_train.models import build_encoder
    teacher = DynamicsModel("nethack", nethack_fields(), "tty_chars", {"hidden": 32, "channels": 8})
    student = build_encoder(teacher.encoder_name, teacher.fields, **teacher.settings)
    assert type(student) is type(teacher.encoder) and student.inputs == teacher.encoder.inputs
    assert student.load_state_dict(teacher.encoder.state_dict()) is not None
    obs = nethack_obs(torch.Generator().manual_seed(1))
    assert torch.equal(student(obs).rep, teacher.encoder(obs).rep)
    with pytest.raises(KeyError, match="unknown encoder 'nope'; known"):
        build_encoder("nope", teacher.fields)
