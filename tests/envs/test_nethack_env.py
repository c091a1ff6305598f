"""The NetHack environment: NLE with the observation fields of a ttyrec dataset; rollouts into datasets."""
import numpy as np
from click.testing import CliRunner

import ldd_data
import ldd_envs
from ldd_envs.commands import main
from ldd_data.sources.nethack.screen import NETHACK_TTY_FIELDS, language_fields
from ldd_data.validate import validate
from ldd_envs.rollouts import ingest_rollouts


def test_observation_has_exactly_the_dataset_fields():
    env = ldd_envs.make("nethack")
    obs, info = env.reset()
    # the action and the keys pressed on a screen are the agent's, not the observation's
    dataset_fields = {f.name for f in NETHACK_TTY_FIELDS} - {"action", "keys", "key_times"}
    assert set(obs) == dataset_fields | {"action_mask"} and set(env.step_values(obs)) == dataset_fields
    assert obs["tty_chars"].shape == (24, 80) and obs["tty_chars"].dtype == np.uint8
    assert obs["tty_colors"].dtype == np.int8 and obs["tty_cursor"].shape == (2,)
    policy = ldd_envs.make_policy("walk", env, seed=1)
    policy.reset(env, seed=1)
    frames = [obs["tty_chars"]]
    for _ in range(40):
        obs, r, term, trunc, info = env.step(policy.act(obs, env))
        frames.append(obs["tty_chars"])
        # the same functions a ttyrec ingest uses give the same language
        lang = language_fields(obs["tty_chars"][None])
        differ = {k: (obs[k], lang[k][0]) for k in lang if obs[k] != lang[k][0]}
        assert not differ, differ
        assert info["key"] in env.keys and "won" in info
    assert len({f.tobytes() for f in frames}) > 1  # copies, not NLE's reused buffer
    assert "Agent the Candidate" in obs["status"] and obs["hp_max"] >= 1
    assert "|" in env.render() or "-" in env.render()
    env.close()


def test_rollouts_resume_workers_and_actions(tmp_path):
    out = tmp_path / "nh"
    r = ingest_rollouts("nethack", out, 2, policy="walk", max_steps=30, progress=False)
    assert (r["summary"]["ok"], r["summary"]["steps"]) == (2, 62)  # T actions -> T+1 steps
    r = ingest_rollouts("nethack", out, 4, policy="walk", max_steps=30, workers=2, progress=False)
    assert (r["summary"]["ok"], r["summary"]["skipped"]) == (2, 2)
    ds = ldd_data.open(out)
    assert ds.num_episodes == 4 and validate(out).ok
    ep = ds.episode(0)
    assert set(ep["action_source"]) == {"none"}  # action-free by default
    info = ds.episode_info(0)
    assert info["source"] == "rollout:nethack:walk" and info["metadata"]["end"] == "max_steps"
    r = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "nethack", "--policy", "walk",
                                  "--episodes", "1", "--max-steps", "10", "--with-actions",
                                  "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    ep = ldd_data.open(tmp_path / "a").episode(0)
    assert ep["action_source"] == ["logged"] * 10 + ["none"] and (ep["action"][:10] > 0).all()
    r = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "nope", "--episodes", "1",
                                  "--out", str(tmp_path / "b")])
    assert r.exit_code == 1 and "unknown environment 'nope'" in r.output
    r = CliRunner().invoke(main, ["ingest", "rollouts", "--env", "nethack", "--policy", "clever",
                                  "--episodes", "1", "--out", str(tmp_path / "c")])
    assert r.exit_code == 1 and "policy 'clever'" in r.output and "walk" in r.output


def test_lazy_language_equals_the_batch_reader_over_a_random_game():
    """The observation reads its language only when asked, remembering status blocks and message
    rows by their bytes; whatever it remembers, every field equals language_fields of the screen."""
    env = ldd_envs.make("nethack")
    policy = ldd_envs.make_policy("random", env, seed=4)
    obs, _ = env.reset()
    policy.reset(env, seed=4)
    env._language.limit = 64  # the caches fill and are cleared many times
    seen = []
    for i in range(600):
        if i % 3 == 0:  # left unread: its fields must still come right when read later
            seen.append(obs)
        else:
            lang = language_fields(obs["tty_chars"][None])
            assert {k: obs[k] for k in lang} == {k: v[0] for k, v in lang.items()}, i
        obs, _, term, trunc, _ = env.step(policy.act(obs, env))
        if term or trunc:
            obs, _ = env.reset()
    assert "message" not in seen[-1]._values  # never asked: never read
    for o in seen:
        lang = language_fields(o["tty_chars"][None])
        assert {k: o[k] for k in lang} == {k: v[0] for k, v in lang.items()}
    assert set(dict(seen[0])) == set(seen[0])
    # a window over a stale message (random games do not always open one)
    menu = seen[0]["tty_chars"].copy()
    for r, text in ((0, "Weapons"), (1, "a - a dagger"), (2, "(end)")):
        menu[r, 40:] = 32
        menu[r, 40:40 + len(text)] = np.frombuffer(text.encode(), np.uint8)
    got, want = env._language.read(menu), language_fields(menu[None])
    assert got == {k: v[0] for k, v in want.items()} and got["overlay"] == "Weapons\na - a dagger"
    env.close()
