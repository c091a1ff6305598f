"""Rollouts of the grid games into datasets: expert demonstrations, random ones, checkpoint policies."""
import numpy as np
import pytest
import torch

import ldd_data
import ldd_envs
from ldd_data.validate import validate
from ldd_envs.rollouts import ingest_rollouts


@pytest.mark.parametrize("env_id", ["rtfm-s1-v0", "messenger-stage2"])
def test_expert_rollouts_into_a_dataset(env_id, tmp_path):
    out = tmp_path / env_id
    r = ingest_rollouts(env_id, out, 40, policy="expert", split="test", seed=3, progress=False)
    s = r["summary"]
    assert s["ok"] == 40 and s["win_rate"] >= 0.95
    ds = ldd_data.open(out)
    assert validate(out).ok and ds.num_episodes == 40 and ds.num_steps == s["steps"]
    info = ds.episode_info(0)
    assert info["source"] == f"rollout:{env_id}:expert" and info["split"] == "test" and info["manual"]
    ep = ds.episode(0)
    assert set(ep["action_source"]) == {"none"} and ep["symbols"].ndim == 4
    # identical seeds give identical trajectories; a rerun skips
    again = ingest_rollouts(env_id, tmp_path / "again", 40, policy="expert", split="test", seed=3,
                            progress=False)
    b = ldd_data.open(tmp_path / "again")
    np.testing.assert_array_equal(ds.steps(0, ds.num_steps)["symbols"], b.steps(0, b.num_steps)["symbols"])
    assert again["summary"]["steps"] == s["steps"]
    rerun = ingest_rollouts(env_id, out, 40, policy="expert", split="test", seed=3, progress=False)
    assert rerun["summary"]["skipped"] == 40


def test_random_rollouts_win_less_and_workers_agree(tmp_path):
    a = ingest_rollouts("rtfm-s1-v0", tmp_path / "one", 60, policy="random", progress=False)["summary"]
    b = ingest_rollouts("rtfm-s1-v0", tmp_path / "two", 60, policy="random", workers=2,
                        progress=False)["summary"]
    assert a["win_rate"] < 0.4 and a["steps"] == b["steps"] and a["win_rate"] == b["win_rate"]
    x, y = ldd_data.open(tmp_path / "one"), ldd_data.open(tmp_path / "two")

    def key(ds):
        return sorted((ds.episode_info(e)["source_sha256"], ds.episode_info(e)["length"])
                      for e in ds.episode_ids())

    assert key(x) == key(y) and validate(tmp_path / "two").ok


class PreferStay(torch.nn.Module):
    def forward(self, obs: dict[str, torch.Tensor], mask: torch.Tensor) -> torch.Tensor:
        # "stay" (always valid) wins; the grid enters the graph so the contract is exercised
        return torch.nn.functional.one_hot(torch.zeros(1, dtype=torch.long), mask.shape[1]).float() \
            + 0.0 * obs["symbols"].float().mean()


def test_checkpoint_policy(tmp_path):
    env = ldd_envs.make("messenger-stage2")
    obs, _ = env.reset(seed=0)
    example = ({"symbols": torch.from_numpy(obs["symbols"].astype("int64"))[None]},
               torch.from_numpy(obs["action_mask"])[None])
    path = tmp_path / "stay.pt2"
    torch.export.save(torch.export.export(PreferStay(), example), str(path))
    out = tmp_path / "ds"
    ingest_rollouts("messenger-stage2", out, 3, policy=str(path), max_steps=10, action_free=False,
                    progress=False)
    ep = ldd_data.open(out).episode(0)
    logged = [a for a, s in zip(ep["action"], ep["action_source"]) if s == "logged"]
    assert len(logged) >= 1 and set(logged) == {0}
    with pytest.raises(ValueError, match="no such checkpoint"):
        ldd_envs.make_policy(str(tmp_path / "missing.pt"), env)
    (tmp_path / "junk.pt").write_bytes(b"not torchscript")
    with pytest.raises(ValueError, match="not an exported policy"):
        ldd_envs.make_policy(str(tmp_path / "junk.pt"), env)
