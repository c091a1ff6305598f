"""The idm and bc configs as ``training_config`` makes them: the shared fields stand where each config
names them (the order of ``--help`` and of the options), with their help, types and ranges."""
from __future__ import annotations

import dataclasses
import re
import typing

import pytest
from click.testing import CliRunner

from ldd_train.cli import main
from ldd_train.config import ConfigError, from_dict, to_dict
from ldd_train.loops.configs import OPTIMISATION, RUN_CONTROL, SHARED, BcConfig, IdmConfig


def test_shared_fields_stand_where_each_config_names_them():
    names = [f.name for f in dataclasses.fields(IdmConfig)]
    assert names == ["dataset", "out", "model", "model_args", "head_args", "drop", "n_actions", "steps",
                     "batch_size", "seq_len", *OPTIMISATION, "eval_split", "holdout", "eval_every",
                     "eval_episodes", *RUN_CONTROL]
    names = [f.name for f in dataclasses.fields(BcConfig)]
    assert names[names.index("min_confidence") + 1:names.index("eval_split")] == [
        "steps", "batch_size", "seq_len", *OPTIMISATION]
    assert names[-len(RUN_CONTROL):] == list(RUN_CONTROL)


@pytest.mark.parametrize("cls", [IdmConfig, BcConfig])
def test_config_fields_types_help_and_ranges(cls):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, (typ, make) in SHARED.items():
        assert hints[name] is typ and fields[name].metadata == make().metadata
    assert hints["model_args"] is dict and hints["drop"] is list
    c = cls(dataset="d")
    assert (c.steps, c.lr, c.progress, c.drop) == (1000, 1e-3, True, [])
    assert cls.__module__ == "ldd_train.loops.configs"
    assert cls(dataset="d", drop=["x"]).drop == ["x"] and c.drop is not cls().drop   # fresh defaults
    assert from_dict(cls, to_dict(c)) == c
    with pytest.raises(ConfigError, match="--holdout 1.0: must be >= 0 and < 1"):
        cls(holdout=1.0)
    with pytest.raises(ConfigError, match="--seq-len 0"):
        cls(seq_len=0)


def test_help_lists_the_options_in_the_configs_order():
    for cls, cmd in ((IdmConfig, "idm"), (BcConfig, "bc")):
        out = CliRunner().invoke(main, [cmd, "--help"], terminal_width=200).output.split("Options:")[1]
        at = [re.search(rf"--{f.name.replace('_', '-')}[ /]", out).start() for f in dataclasses.fields(cls)]
        assert at == sorted(at), cmd
        assert "optimiser steps [default: 1000]" in " ".join(out.split())
        assert "[default: --progress]" in out
