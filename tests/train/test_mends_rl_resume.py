"""A checkpoint whose weights do not fit the agent this code builds for the run's config (an ALFWorld
run started with ``--init TEACHER_FILE`` when that gave a slot head, now a command scorer) ends in one
error naming the run and the checkpoint, not a traceback from ``load_state_dict``."""
from __future__ import annotations

import pytest
import torch

from ldd_train.config import ConfigError
from ldd_train.models.agent import Agent
from ldd_train.rl.config import RLConfig
from ldd_train.rl.experiment import Learner, LoopState, Setup
from ldd_train.runs import RunDir
from tests.train.test_rl_observations import K, converter


def test_a_checkpoint_of_another_policy_head_is_refused_in_one_line(tmp_path):
    fields, small = converter().fields, {"emb": 8, "text_hidden": 8, "hidden": 16}
    slots = Agent("text", fields, K, small)                                   # what the run saved
    scorer = Agent("text", fields, K, {**small, "command_scorer": True})     # what the code builds now
    run = RunDir(tmp_path / "run")
    opt = torch.optim.Adam(slots.parameters())
    run.save(10, {"version": 1, "updates": 10, "frames": 80, "next_eval": None, "model": slots.state_dict(),
                  "optimizer": opt.state_dict(), "generator": torch.Generator().get_state(), "rng": {},
                  "tally": {}})
    setup = Setup(RLConfig(env="alfworld-v0"), run, 10, K)
    learner = Learner(scorer, torch.optim.Adam(scorer.parameters()), scorer, None, None, torch.Generator())
    with pytest.raises(ConfigError) as e:
        LoopState.begin(setup, learner)
    msg = str(e.value)
    assert msg.startswith(f"{run.path}: checkpoint 10 does not fit the agent this code builds") and \
        "policy.fc.weight" in msg and msg.endswith("start it afresh") and "\n" not in msg, msg
