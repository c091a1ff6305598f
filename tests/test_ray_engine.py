"""The one Ray path of ldd_data.parallel (run_ray) for every bulk job: rollouts on a local Ray with 2
CPUs give the episodes the local engine gives (same slots, same steps), leave no task folder behind,
and a rerun skips every slot; `ingest rollouts --engine ray` from the command line. (ttyrec on Ray is
tested in tests/sources/test_nethack_recordings.py, nle.dataset databases go through the same code.)"""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.validate import validate
from ldd_envs.commands import main
from ldd_envs.rollouts import ingest_rollouts

ray = pytest.importorskip("ray", reason="ray is an optional extra (pip install 'ldd[ray]')")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray of 2 CPUs for the module (run_ray joins a running Ray and leaves it running)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def by_source(path) -> dict:
    ds = ldd_data.open(path)
    return {ds.episode_info(e)["source_sha256"]: ds.episode(e) for e in ds.episode_ids()}


def test_rollouts_on_ray_equal_local(tmp_path):
    local = ingest_rollouts("two-exits-v0", tmp_path / "local", 12, seed=3, progress=False)
    ray_run = ingest_rollouts("two-exits-v0", tmp_path / "ray", 12, seed=3, workers=2, engine="ray",
                              progress=False)
    assert ray_run.summary()["ok"] == local.summary()["ok"] == 12 and ray_run.summary()["engine"] == "ray"
    a, b = by_source(tmp_path / "local"), by_source(tmp_path / "ray")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k]["symbols"], b[k]["symbols"])
    assert validate(tmp_path / "ray").ok and not (tmp_path / "ray" / "_workers").exists()
    again = ingest_rollouts("two-exits-v0", tmp_path / "ray", 12, seed=3, workers=2, engine="ray",
                            progress=False)
    assert again.summary()["skipped"] == 12


def test_cli_engine_option(tmp_path):
    res = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "two-exits-v0", "--episodes", "4",
                                    "--workers", "2", "--engine", "ray", "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    assert ldd_data.open(tmp_path / "ds").num_episodes == 4

