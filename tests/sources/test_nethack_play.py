"""Live NetHack rollouts through NLE, written by the writer."""

import ldd_data
from ldd_data.sources.rollouts import ingest_rollouts
from ldd_data.validate import validate


def test_nethack_rollouts_are_real_screens_and_resume(tmp_path):
    path = tmp_path / "nh"
    r = ingest_rollouts("nethack", path, episodes=2, policy="walk", max_steps=60, progress=False)
    assert r["written"] == 2 and r["skipped"] == 0
    r = ingest_rollouts("nethack", path, episodes=3, policy="walk", max_steps=60, progress=False)
    assert r["written"] == 1 and r["skipped"] == 2
    ds = ldd_data.open(path)
    assert ds.num_episodes == 3 and validate(path).ok
    for eid in ds.episode_ids():
        ep = ds.episode(eid)
        n = len(ep["message"])
        assert 1 <= n <= 60
        assert ep["message"][0]  # a game opens with a message (the welcome, or what lies at the start)
        for t in range(n):  # language fields are read off the very screen they sit beside
            row0 = ep["tty_chars"][t, 0].tobytes().decode("latin-1").rstrip()
            want = "" if row0.startswith(" ") else row0.removesuffix("--More--").rstrip()
            assert ep["message"][t] == want
            assert "Dlvl:" in ep["status"][t]
            assert ep["dlvl"][t] >= 1 and ep["hp_max"][t] >= 1
        assert len({ep["tty_chars"][t].tobytes() for t in range(n)}) > 1  # live screens, not one buffer

        assert set(ep["action_source"]) == {"logged"} and (ep["action"] > 0).all()
        info = ds.episode_info(eid)
        assert info["source"] == "rollout:nethack:walk" and info["licence"] == "NetHack General Public License"
        assert info["metadata"]["character"] == "mon-hum-neu-mal"
        assert "Agent the Candidate" in ep["status"][0]  # a level-1 monk's title


def test_action_free_rollouts(tmp_path):
    path = tmp_path / "nh"
    ingest_rollouts("nethack", path, episodes=1, policy="random", max_steps=20, action_free=True, progress=False)
    ep = ldd_data.open(path).episode(0)
    assert set(ep["action_source"]) == {"none"} and (ep["action"] == -1).all()
