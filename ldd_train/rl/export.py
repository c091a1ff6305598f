"""``policy.pt2``: a trained agent as an exported program (``torch.export.save``, no pickle) with
the contract of ``ldd_envs/checkpoint.py``, so ``ldd-data ingest rollouts --policy RUN/policy.pt2``
and ``ldd-train evaluate-policy`` play it without our classes.

The contract carries tensors only, so two things travel beside the archive in ``policy.pt2.json``
(plain JSON): the vocabularies of the text fields (the player turns the environment's text into
token ids, lower-cased ``\\w+`` words, 0 padding, 1 unknown, as ``ldd_train.data.Vocab`` does), and
``rows`` for a command list (ALFWorld's ``admissible`` when the agent scores commands): the text is a
JSON array and the player gives ``[1, rows, max_len]`` ids, one command a row, zero rows past its end
(``field``: the observation field the text is read from, where it is not the input's own name); and
``episode_start``: the player passes ``inputs["episode_start"]`` (bool ``[1]``), True at the first
step of an episode, which clears the recurrent state the program keeps in its buffers.
"""
from __future__ import annotations

import contextlib
import copy
import json
import warnings
from pathlib import Path

import torch
from torch import nn

from .acting import state_leaves, with_leaves

SIDECAR_VERSION = 1


def _encode_all(enc, ids: torch.Tensor):
    """``encode_distinct`` without the de-duplication: the exported program reads one observation, so
    there is nothing to share, and ``torch.unique`` would leave a data-dependent size in the program
    (which the policy loader refuses, and rightly cannot check)."""
    lead, L = ids.shape[:-1], ids.shape[-1]
    feats, summary, mask = enc(ids.reshape(-1, L))
    return feats.reshape(*lead, L, -1), summary.reshape(*lead, -1), mask.reshape(*lead, L)


@contextlib.contextmanager
def _without_dedup():
    import importlib
    mods = [importlib.import_module(f"ldd_train.models.{m}") for m in ("grid_text", "nethack", "text")]
    saved = [(m, m.encode_distinct) for m in mods if hasattr(m, "encode_distinct")]
    try:
        for m, _ in saved:
            m.encode_distinct = _encode_all
        yield
    finally:
        for m, f in saved:
            m.encode_distinct = f


class ExportedAgent(nn.Module):
    """forward(inputs {field: [1, ...]}, action_mask [1, A]) -> masked logits [1, A]."""

    def __init__(self, agent, fields: dict[str, torch.dtype]):
        super().__init__()
        self.agent = agent
        self.fields = dict(fields)
        self._n_state = 0
        for i, x in enumerate(state_leaves(agent.initial_state(1))):
            self.register_buffer(f"state_{i}", x.clone())
            self._n_state += 1

    def forward(self, inputs: dict[str, torch.Tensor], action_mask: torch.Tensor) -> torch.Tensor:
        keep = 1.0 - inputs["episode_start"].to(torch.float32).reshape(1, 1)
        obs = {k: inputs[k].to(dt).unsqueeze(0) for k, dt in self.fields.items() if k != "action_mask"}
        if "action_mask" in self.fields:
            obs["action_mask"] = action_mask.to(torch.bool).unsqueeze(0)
        leaves = [getattr(self, f"state_{i}") for i in range(self._n_state)]
        state = with_leaves(self.agent.initial_state(1), [x * keep.to(x.dtype) for x in leaves]) \
            if leaves else None
        out = self.agent(obs, state, None)
        for buf, new in zip(leaves, state_leaves(out.state)):
            buf.copy_(new)
        logits = out.logits[0]
        return logits.masked_fill(~action_mask.to(torch.bool), -1e9)


def export_policy(agent, setup, path: str | Path) -> Path:
    """Export ``agent`` (a CPU copy is taken) to ``path`` and write ``path.json`` beside it."""
    path = Path(path)
    conv = setup.convert
    probe_obs = _probe_obs(setup)
    example_t = conv([probe_obs])
    fields = {k: v.dtype for k, v in example_t.items()}
    mod = ExportedAgent(copy.deepcopy(agent).to("cpu").eval(), fields).eval()
    inputs, mask = {}, None
    for k, v in example_t.items():
        if k == "action_mask":
            mask = v.to(torch.bool)
        else:  # the contract's dtypes: integers as int64, floats as float32 (cast back inside)
            inputs[k] = v.to(torch.float32 if v.is_floating_point() else torch.int64)
    if mask is None:
        mask = torch.ones(1, setup.n_actions, dtype=torch.bool)
    inputs["episode_start"] = torch.ones(1, dtype=torch.bool)
    with torch.no_grad(), warnings.catch_warnings(), _without_dedup():
        # nn.GRU re-assigns its flat weight list while tracing; harmless for the exported program
        warnings.filterwarnings("ignore", message="The tensor attributes")
        program = torch.export.export(mod, (inputs, mask))
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # torch.export wants the .pt2 suffix
    torch.export.save(program, str(tmp))
    rows = conv.command_fields() if hasattr(conv, "command_fields") else {}
    sources = getattr(conv, "sources", {})
    text = {name: {"tokens": list(vocab.itos), "max_len": int(max_len), "pattern": r"\w+", "lower": True,
                   "pad_id": 0, "unk_id": 1, **({"rows": rows[name]} if name in rows else {}),
                   **({"field": sources[name]} if name in sources else {})}
            for name, (vocab, max_len) in conv.text_fields().items()}
    side = {"format": "ldd-policy", "version": SIDECAR_VERSION, "env": setup.cfg.env,
            "n_actions": setup.n_actions,
            "inputs": {k: str(v.dtype).replace("torch.", "") for k, v in inputs.items()},
            "text": text, "episode_start": True}
    stmp = path.with_name(path.name + ".json.tmp")
    stmp.write_text(json.dumps(side) + "\n")
    stmp.replace(path.with_name(path.name + ".json"))
    tmp.replace(path)
    return path


def _probe_obs(setup):
    from .envs import make_env
    env = make_env(setup.cfg.env, setup.cfg.train_split, setup.cfg.env_args)
    obs, _ = env.reset(seed=0)
    if hasattr(env, "close"):
        env.close()
    return obs
