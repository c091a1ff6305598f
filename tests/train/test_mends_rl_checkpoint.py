"""An exported policy that reads a command list one command a row (ALFWorld's admissible, as ``ldd-train
rl`` exports it): a list that is not JSON, or a sidecar whose spec of a text input is unusable, ends in an
error naming the input, the observation field and the file."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ldd_envs.checkpoint import CheckpointPolicy, UnsafeCheckpointError, _sidecar, _token_ids

K, LC = 4, 3
WORDS = ["<pad>", "<unk>", "go", "to", "fridge", "look", "1"]


class ScoreRows(torch.nn.Module):
    """Logits = the number of known words in each slot's command (a plain, exportable program)."""

    def forward(self, obs: dict[str, torch.Tensor], mask: torch.Tensor) -> torch.Tensor:
        return (obs["admissible_rows"] > 1).sum(-1).float() + 0.0 * mask.float()


def sidecar(text: dict) -> dict:
    return {"format": "ldd-policy", "inputs": {"admissible_rows": "int64"}, "text": text,
            "episode_start": False}


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "rows.pt2"
    example = ({"admissible_rows": torch.zeros(1, K, LC, dtype=torch.int64)},
               torch.ones(1, K, dtype=torch.bool))
    torch.export.save(torch.export.export(ScoreRows(), example), str(path))
    spec = {"tokens": WORDS, "max_len": LC, "rows": K, "field": "admissible"}
    path.with_name(path.name + ".json").write_text(json.dumps(sidecar({"admissible_rows": spec})))
    return path


def test_a_command_list_that_is_not_json_names_the_input_the_field_and_the_policy(policy):
    pol = CheckpointPolicy(policy)
    env = SimpleNamespace(fields=[], episode_values=lambda: {})
    pol.reset(env)
    mask = np.ones(K, bool)
    assert pol.act({"admissible": json.dumps(["look", "go to fridge 1"]), "action_mask": mask}, env) == 1
    for bad, why in (("go to fridge 1", "Expecting value"), ('{"go": 1}', "a JSON dict")):
        with pytest.raises(ValueError) as e:
            pol.act({"admissible": bad, "action_mask": mask}, env)
        msg = str(e.value)
        assert msg.startswith(f"policy {policy}: text input 'admissible_rows' wants observation field "
                              f"'admissible' as a JSON list of commands") and why in msg, msg
        assert repr(bad[:80]) in msg
    spec = _sidecar(policy)["text"]["admissible_rows"]
    assert _token_ids('["look", "go to fridge 1", "take"]', spec, "admissible_rows").tolist()[:3] == \
        [[5, 0, 0], [2, 3, 4], [1, 0, 0]]
    with pytest.raises(ValueError, match=r"^text input 'admissible_rows' wants observation field 'admis"):
        _token_ids("look", spec, "admissible_rows")   # no file known: the message starts at the input


@pytest.mark.parametrize("spec, why", [
    ({"tokens": WORDS, "max_len": LC, "rows": -2}, "rows -2: max_len must be >= 1, rows >= 0"),
    ({"tokens": WORDS, "max_len": 0}, "max_len 0"),
    ({"tokens": WORDS, "max_len": "three"}, "ValueError: invalid literal"),
    ({"max_len": LC}, "KeyError: 'tokens'"),
    (["go", "to"], "TypeError"),
])
def test_an_unusable_text_spec_names_the_sidecar_and_the_input(tmp_path, spec, why):
    path = tmp_path / "p.pt2"
    path.with_name("p.pt2.json").write_text(json.dumps(sidecar({"admissible_rows": spec})))
    with pytest.raises(UnsafeCheckpointError) as e:
        _sidecar(path)
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'p.pt2.json'}: text input 'admissible_rows': not a usable spec") \
        and why in msg, msg
