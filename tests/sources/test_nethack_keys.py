"""Every key kept: the ``keys``/``key_times`` list columns and ``ingest ttyrec --steps keypress``.

Checked against NLE's own expected keypress-indexed screens (``nle.*.frame.N.txt`` in nle/tests)
and against NLE's live observations, step by step, on a game recorded here.
"""
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.cli import main
from ldd_data.format.schema import version_tuple
from ldd_data.sources.nethack.recordings import ingest_ttyrec
from ldd_data.sources.ttyrec import decode
from ldd_data.validate import validate

NLE_TESTS = Path(__import__("nle").__file__).parent / "tests"
NLE_FILES = {"nle.2734875.0.ttyrec2.bz2": ("nle.2734875.0.frame.150.txt", 150),
             "nle.2783801.0.ttyrec3.bz2": ("nle.2783801.0.frame.44.txt", 44)}


def _screen(chars) -> list[str]:
    return [row.tobytes().decode("latin-1").rstrip() for row in chars]


@pytest.fixture(scope="module")
def nle_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("nle_files")
    for name in NLE_FILES:
        shutil.copy(NLE_TESTS / name, d / name)
    return d


def _by_source(ds):
    return {ds.episode_info(e)["source_path"]: ds.episode(e) for e in ds.episode_ids()}


def test_keypress_steps_match_nles_expected_screens_and_actions(nle_files, tmp_path):
    r = CliRunner().invoke(main, ["ingest", "ttyrec", str(nle_files), "--out", str(tmp_path / "kp"),
                                  "--steps", "keypress"])
    assert r.exit_code == 0, r.output
    assert validate(tmp_path / "kp").ok
    ds = ldd_data.open(tmp_path / "kp")
    assert version_tuple(ds.manifest["format_version"]) >= (1, 2)  # a list column is declared
    eps = _by_source(ds)
    ids = {ds.episode_info(e)["source_path"]: e for e in ds.episode_ids()}
    for name, (frame_file, n) in NLE_FILES.items():
        ep = eps[name]
        exp = [line.rstrip() for line in (NLE_TESTS / frame_file).read_text().splitlines()]
        assert _screen(ep["tty_chars"][n - 1])[:len(exp)] == exp  # frame.N = the N-th keypress
        assert ds.episode_info(ids[name])["metadata"]["steps"] == "keypress"
        # one step per key: action is that key, keys holds exactly it, at the step's time
        (whole,) = decode(NLE_TESTS / name, batch_size=100_000)
        k = whole.keys[whole.keys["frame"] >= 0]
        assert ep["action"].tolist() == k["key"].tolist()
        assert ep["keys"] == [[int(x)] for x in k["key"]]
        assert np.allclose([t[0] for t in ep["key_times"]], ep["timestamp"])
        assert set(ep["action_source"]) == {"logged"}
    nle_actions = [int(a) for a in (NLE_TESTS / "nle.2734875.0.actions.txt").read_text().split()]
    assert eps["nle.2734875.0.ttyrec2.bz2"]["action"][:150].tolist() == nle_actions
    v3 = (NLE_TESTS / "nle.2783801.0.actions.scores.txt").read_text().splitlines()
    scores = [int(s) for s in v3[1].split()][:69]
    ep = eps["nle.2783801.0.ttyrec3.bz2"]
    # reward: the change of the score logged before each key since the key before
    want = np.diff(np.array(scores, float))
    assert np.isnan(ep["reward"][0]) and np.allclose(ep["reward"][1:], want)


def test_record_steps_keep_every_key_in_order(nle_files, tmp_path):
    ingest_ttyrec([nle_files], tmp_path / "rec", progress=False)
    ds = ldd_data.open(tmp_path / "rec")
    for name, ep in _by_source(ds).items():
        (whole,) = decode(NLE_TESTS / name, batch_size=100_000)
        assert len(ep["action"]) == len(whole)  # one step per record, as before
        flat = [key for ks in ep["keys"] for key in ks]
        assert flat == whole.keys["key"][whole.keys["frame"] >= 0].tolist()
        # action is the first key of each step; steps with several keys lose none of them
        first = [ks[0] if ks else -1 for ks in ep["keys"]]
        assert first == ep["action"].tolist()
        assert sum(len(ks) > 1 for ks in ep["keys"]) > 0
        for ks, ts, t in zip(ep["keys"], ep["key_times"], ep["timestamp"]):
            assert len(ks) == len(ts) and all(x >= t for x in ts)  # pressed after the frame came


def test_v1_files_have_no_keypress_steps_and_null_keys(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(NLE_TESTS / "2018-09-27.00_20_39.ttyrec.bz2", src / "a.ttyrec.bz2")
    r = ingest_ttyrec([src], tmp_path / "kp", progress=False, steps="keypress")
    (e,) = r["sources"]
    assert e["status"] == "failed" and "logs no keypresses" in e["error"] and "a.ttyrec.bz2" in e["error"]
    ingest_ttyrec([src], tmp_path / "rec", progress=False)
    ep = ldd_data.open(tmp_path / "rec").episode(0)
    assert ep["keys"] == [None] * len(ep["keys"])  # not logged, which is not "no key pressed"


def test_keypress_steps_equal_nles_live_observations(tmp_path):
    """Play NLE with its own recorder on; the keypress view of the recording is, step by step, the
    observation NLE gave the agent before each action, and the key it took."""
    import nle  # noqa: F401
    # the Challenge task, as NLE-made datasets are recorded: it cannot be seeded, so the game differs
    # between runs (it never presses keys for the agent; NetHackScore skips --More-- by itself)
    env = gym.make("NetHackChallenge-v0", character="mon-hum-neu-mal", save_ttyrec_every=1,
                   savedir=str(tmp_path / "rec"), observation_keys=("tty_chars", "tty_colors", "tty_cursor"))
    keys = [int(a) for a in env.unwrapped.actions]
    rng = np.random.default_rng(3)
    obs, _ = env.reset()
    seen, pressed, ended = [], [], False
    for _ in range(300):
        seen.append({k: v.copy() for k, v in obs.items()})
        a = int(rng.integers(len(keys)))
        pressed.append(keys[a])
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            ended = True
            break
    env.close()
    ingest_ttyrec([tmp_path / "rec"], tmp_path / "kp", progress=False, steps="keypress")
    ingest_ttyrec([tmp_path / "rec"], tmp_path / "rec_ds", progress=False)
    ep = ldd_data.open(tmp_path / "kp").episode(0)
    # NLE presses keys itself, which the file records: a space past a --More-- at reset (2 games in
    # 20), and through the end-of-game screens after a death. The agent's keys come between.
    act = ep["action"].tolist()
    skip = next(k for k in range(len(act) - len(pressed) + 1) if act[k:k + len(pressed)] == pressed)
    assert set(act[:skip]) <= {32, 13}
    assert len(act) >= skip + len(seen) if ended else len(act) == skip + len(seen)
    exact = 0
    for i, o in enumerate(seen, start=skip):
        # A meta key typed into a prompt (Search for: ...) is echoed as a byte >= 128, which the
        # file cannot tell from an IBMgraphics glyph: the decoder folds it as NLE's converter does.
        differ = ep["tty_chars"][i] != o["tty_chars"]
        assert np.all(o["tty_chars"][differ] >= 128), i
        exact += not differ.any()
        assert np.array_equal(ep["tty_colors"][i], o["tty_colors"]), i
        (r, c), (nr, nc) = ep["tty_cursor"][i].tolist(), o["tty_cursor"].tolist()
        # a cursor waiting to wrap reads as one past the last column (the decoder's convention);
        # NLE's own screen has wrapped it already
        assert (r, c) == (nr, nc) or ((c, nc) == (80, 0) and nr == r + 1), i
    assert exact >= len(seen) // 3
    rec = ldd_data.open(tmp_path / "rec_ds").episode(0)
    recorded = [key for ks in rec["keys"] for key in ks]
    assert recorded[skip:skip + len(pressed)] == pressed  # record steps keep them all too
    assert len(rec["action"]) < len(pressed)  # random keys often share a frame (why keys exists)


def test_unknown_steps_mode_is_refused(tmp_path):
    with pytest.raises(ValueError, match="steps 'frames'"):
        ingest_ttyrec([tmp_path], tmp_path / "x", progress=False, steps="frames")
    r = CliRunner().invoke(main, ["ingest", "ttyrec", str(tmp_path), "--out", str(tmp_path / "y"),
                                  "--steps", "frames"])
    assert r.exit_code == 2 and "frames" in r.output


def test_keys_survive_validate_stats_and_hub_export(nle_files, tmp_path):
    ingest_ttyrec([nle_files], tmp_path / "rec", progress=False)
    r = CliRunner().invoke(main, ["export-hf", str(tmp_path / "rec"), str(tmp_path / "hf")])
    assert r.exit_code == 0, r.output
    a, b = ldd_data.open(tmp_path / "rec"), ldd_data.open(tmp_path / "hf")
    assert [a.episode(e)["keys"] for e in a.episode_ids()] == [b.episode(e)["keys"] for e in b.episode_ids()]
    st = a.manifest["stats"]["steps"]["keys"]
    assert st["count"] == 164 + 69 and st["nulls"] == 0  # every key, none of the steps unlogged
    r = CliRunner().invoke(main, ["stats", str(tmp_path / "rec")])
    assert r.exit_code == 0 and "keys" in r.output
