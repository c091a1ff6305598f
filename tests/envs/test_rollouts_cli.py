"""`ldd-data ingest rollouts` options from the command line."""
from __future__ import annotations

from click.testing import CliRunner

import ldd_data
from ldd_envs.commands import main


def test_env_args_reach_the_environment(tmp_path):
    """`ingest rollouts --env-arg`: a JSON value (width=5) reaches the environment, and is part of the
    slot key (the same slots with other arguments are other episodes)."""
    res = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "two-exits-v0", "--episodes", "3",
                                    "--env-arg", "width=5", "--out", str(tmp_path / "w5")])
    assert res.exit_code == 0, res.output
    ds = ldd_data.open(tmp_path / "w5")
    assert {f.name: f for f in ds.fields}["symbols"].shape == (3, 5)
    bad = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "two-exits-v0", "--episodes", "3",
                                    "--env-arg", "width", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "is not KEY=VALUE" in bad.output
