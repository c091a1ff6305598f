"""Exported policies load and play; crafted archives that would run code in torch.export.load are
refused before anything in them is unpickled, exec'd, eval'd or imported."""
from __future__ import annotations

import builtins
import copy
import io
import json
import pickle
import sys
import warnings
import zipfile
from pathlib import Path

import pytest
import torch

import ldd_envs
from ldd_envs.checkpoint import UnsafeCheckpointError, load_exported

ENV = "messenger-stage2"


class Stay(torch.nn.Module):
    """Logits = lin(mean of the grid) with a zero weight and a bias that prefers action 0 ("stay")."""

    def __init__(self, n_actions: int):
        super().__init__()
        self.lin = torch.nn.Linear(1, n_actions)
        with torch.no_grad():
            self.lin.weight.zero_()
            self.lin.bias.copy_(torch.linspace(1.0, 0.0, n_actions))

    def forward(self, obs: dict[str, torch.Tensor], mask: torch.Tensor) -> torch.Tensor:
        x = torch.stack([v.float().mean() for v in obs.values()]).mean().reshape(1, 1)
        return self.lin(x) + 0.0 * mask.float()


def _example(env):
    obs, _ = env.reset(seed=0)
    dense = {}
    for f in env.fields:
        if f.dense:
            a = obs[f.name]
            dense[f.name] = torch.from_numpy(a.astype("float32" if a.dtype.kind == "f" else "int64"))[None]
    return dense, torch.from_numpy(obs["action_mask"])[None]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    env = ldd_envs.make(ENV)
    example = _example(env)
    path = tmp_path_factory.mktemp("policy") / "stay.pt2"
    torch.export.save(torch.export.export(Stay(example[1].shape[1]), example), str(path))
    return path, example


def test_an_exported_policy_loads_and_plays(exported):
    path, _ = exported
    env = ldd_envs.make(ENV)
    policy = ldd_envs.make_policy(str(path), env)
    obs, _ = env.reset(seed=3)
    policy.reset(env, seed=3)
    for _ in range(5):
        a = policy.act(obs, env)
        assert a == 0  # the bias prefers "stay", which is always valid
        obs, _, done, *_ = env.step(a)
        if done:
            break


class Recurrent(torch.nn.Module):
    """What the RL loops export: embeddings, a convolution, an LSTM whose state lives in buffers
    updated in place, a lifted tensor constant, masked logits."""

    def __init__(self):
        super().__init__()
        self.emb = torch.nn.Embedding(20, 8)
        self.conv = torch.nn.Conv2d(8, 4, 3, padding=1)
        self.lstm = torch.nn.LSTM(12, 16, batch_first=True)
        self.head = torch.nn.Sequential(torch.nn.LayerNorm(16), torch.nn.Linear(16, 5))
        self.register_buffer("h", torch.zeros(1, 1, 16))
        self.register_buffer("c", torch.zeros(1, 1, 16))

    def forward(self, inputs: dict[str, torch.Tensor], action_mask: torch.Tensor) -> torch.Tensor:
        keep = 1.0 - inputs["episode_start"].to(torch.float32).reshape(1, 1, 1)
        g = torch.relu(self.conv(self.emb(inputs["symbols"]).permute(0, 3, 1, 2))).mean(dim=(2, 3))
        x = torch.cat([g, self.emb(inputs["text"]).mean(dim=1)], -1).unsqueeze(1)
        out, (h, c) = self.lstm(x, (self.h * keep, self.c * keep))
        self.h.copy_(h)
        self.c.copy_(c)
        logits = self.head(out[:, -1]) + torch.tensor([0.0, 0.1, 0.0, 0.0, 0.0])
        return logits.masked_fill(~action_mask, -1e9)


def test_a_recurrent_policy_with_state_in_buffers_loads_and_computes_the_same(tmp_path):
    torch.manual_seed(0)
    model = Recurrent().eval()
    eager = copy.deepcopy(model)
    mask = torch.tensor([[True, True, False, True, True]])
    steps = [{"symbols": torch.randint(0, 20, (1, 6, 6)), "text": torch.randint(0, 20, (1, 7)),
              "episode_start": torch.tensor([i == 0])} for i in range(3)]
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # LSTM flat weights notice
        torch.export.save(torch.export.export(model, (steps[0], mask)), str(tmp_path / "policy.pt2"))
    loaded = load_exported(tmp_path / "policy.pt2")
    with torch.no_grad():
        for inp in steps:  # the state carries over between calls, as in the eager module
            want, got = eager(inp, mask), loaded(inp, mask)
            assert torch.allclose(want, got, atol=1e-6), (want, got)
    assert not torch.equal(loaded.h, torch.zeros(1, 1, 16))


# ---- crafted archives ---------------------------------------------------------------------------

class _Payload:
    """Unpickling it creates the marker file (what an attacker's pickle would do instead)."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return builtins.open, (self.marker, "w")


def _records(path: Path) -> tuple[str, dict[str, bytes]]:
    with zipfile.ZipFile(path) as z:
        prefix = z.namelist()[0].split("/")[0] + "/"
        return prefix, {n[len(prefix):]: z.read(n) for n in z.namelist()}


def _write(path: Path, prefix: str, recs: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for n, b in recs.items():
            z.writestr(prefix + n, b)
    return path


def _json(recs, name, edit):
    obj = json.loads(recs[name])
    edit(obj)
    recs[name] = json.dumps(obj).encode()


def pickled_weight(recs, marker):
    def edit(c):
        meta = c["config"]["lin.weight"]
        meta["use_pickle"] = True
        recs["data/weights/" + meta["path_name"]] = pickle.dumps(_Payload(marker), protocol=2)
    _json(recs, "data/weights/model_weights_config.json", edit)


def pickled_constant(recs, marker):
    weights = json.loads(recs["data/weights/model_weights_config.json"])["config"]
    recs["data/constants/tensor_0"] = pickle.dumps(_Payload(marker), protocol=2)
    _json(recs, "data/constants/model_constants_config.json", lambda c: c["config"].update(
        c0={"path_name": "tensor_0", "is_param": False, "use_pickle": True,
            "tensor_meta": weights["lin.bias"]["tensor_meta"]}))


def pickled_object(recs, marker):
    recs["data/constants/opaque_obj_0"] = pickle.dumps(_Payload(marker), protocol=2)
    _json(recs, "data/constants/model_constants_config.json", lambda c: c["config"].update(
        c0={"path_name": "opaque_obj_0", "is_param": False, "use_pickle": True, "tensor_meta": None}))


def sample_inputs(recs, marker):
    buf = io.BytesIO()
    torch.save(_Payload(marker), buf)  # the safe load fails on it, and torch retries it unrestricted
    recs["data/sample_inputs/model.pt"] = buf.getvalue()


def guard_code(recs, marker):
    _json(recs, "models/model.json", lambda m: m.update(guards_code=[f"open({marker!r}, 'w') is not None"]))


def shape_expression(recs, marker):
    def edit(m):
        tv = m["graph_module"]["graph"]["tensor_values"]
        expr = f"__import__('builtins').open({marker!r}, 'w') and 1"
        tv[next(iter(tv))]["sizes"][0] = {"as_expr": {"expr_str": expr, "hint": {"as_int": 1}}}
    _json(recs, "models/model.json", edit)


def attribute_name(recs, marker):
    # pasted unquoted into the Python source that torch generates for the module
    bad = json.dumps(f'lin.x",0)or open({marker!r},"w")or getattr(self,"y').encode()
    for n in ("models/model.json", "data/weights/model_weights_config.json"):
        recs[n] = recs[n].replace(b'"lin.weight"', bad)


def enum_import(recs, marker):
    # an enum key in the input spec: torch imports the module it names (here one that writes the marker)
    def edit(m):
        sig = m["graph_module"]["module_call_graph"][0]["signature"]
        spec = json.loads(sig["in_spec"])
        obs = spec[1]["children_spec"][0]["children_spec"][0]
        obs["context"] = json.dumps([{"__enum__": True, "fqn": "ldd_marker_module:E", "name": "A"}])
        sig["in_spec"] = json.dumps(spec)
    _json(recs, "models/model.json", edit)


def python_callable(recs, marker):
    def edit(m):
        m["graph_module"]["graph"]["nodes"].insert(0, {
            "target": "torch.os.mkdir", "inputs": [{"name": "p", "arg": {"as_string": marker}, "kind": 1}],
            "outputs": [{"as_none": True}], "metadata": {}, "is_hop_single_tensor_return": None,
            "name": "evil"})
    _json(recs, "models/model.json", edit)


def compiled_library(recs, marker):
    recs["data/aotinductor/model/model.so"] = b"\x7fELF not really"


# (craft, whether plain torch.export.load + running the module runs the payload: the control)
VECTORS = {"pickled_weight": (pickled_weight, True), "pickled_constant": (pickled_constant, True),
           "pickled_object": (pickled_object, True), "sample_inputs": (sample_inputs, True),
           "guard_code": (guard_code, True), "shape_expression": (shape_expression, True),
           "attribute_name": (attribute_name, True), "enum_import": (enum_import, True),
           "python_callable": (python_callable, False), "compiled_library": (compiled_library, False)}


def _torch_runs_it(path: Path, example) -> None:
    try:
        torch.export.load(str(path)).module()(*example)
    except Exception:
        pass


@pytest.mark.parametrize("vector", list(VECTORS))
def test_a_crafted_archive_is_refused_and_runs_nothing(exported, tmp_path, monkeypatch, vector):
    base, example = exported
    craft, control = VECTORS[vector]
    marker = tmp_path / "marker"
    if vector == "enum_import":
        (tmp_path / "ldd_marker_module.py").write_text(
            f"import enum\nopen({str(marker)!r}, 'w').close()\nclass E(enum.Enum):\n    A = 1\n")
        monkeypatch.syspath_prepend(str(tmp_path))
    prefix, recs = _records(base)
    craft(recs, str(marker))
    path = _write(tmp_path / f"{vector}.pt2", prefix, recs)
    env = ldd_envs.make(ENV)
    with pytest.raises(UnsafeCheckpointError) as ei:
        ldd_envs.make_policy(str(path), env)
    assert str(path) in str(ei.value) and "refused" in str(ei.value), str(ei.value)
    assert not marker.exists(), f"{vector}: the payload ran"
    if control:  # the vector is real: torch's own loader runs it
        sys.modules.pop("ldd_marker_module", None)
        _torch_runs_it(path, example)
        assert marker.exists(), f"{vector}: torch.export.load did not run it (the test would prove nothing)"


def test_torchscript_is_refused(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(tmp_path / "policy.pt"))
    with pytest.raises(UnsafeCheckpointError, match="TorchScript") as ei:
        ldd_envs.make_policy(str(tmp_path / "policy.pt"), ldd_envs.make(ENV))
    assert str(tmp_path / "policy.pt") in str(ei.value)


@pytest.mark.parametrize("content", [b"", b"not a zip", b"PK\x03\x04broken"])
def test_other_files_are_not_exported_policies(tmp_path, content):
    (tmp_path / "junk.pt2").write_bytes(content)
    with pytest.raises(UnsafeCheckpointError, match="not an exported policy"):
        ldd_envs.make_policy(str(tmp_path / "junk.pt2"), ldd_envs.make(ENV))


def test_a_zip_that_is_not_an_export_is_refused(tmp_path):
    with zipfile.ZipFile(tmp_path / "other.pt2", "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps(_Payload(str(tmp_path / "marker"))))
    with pytest.raises(UnsafeCheckpointError):
        ldd_envs.make_policy(str(tmp_path / "other.pt2"), ldd_envs.make(ENV))
    assert not (tmp_path / "marker").exists()
