"""`ldd-data ingest nld`: a database built by nle's own functions (nle.dataset.populate_db) over the
public-server fixture that ships in nle/tests, and over NLE-made recordings, ingested from the database
and by `ingest ttyrec` of the same files: the same episodes (steps, metadata, pseudonyms); clear errors
for a file that is no such database and for a dataset it does not have."""
from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.sources.nethack import recordings
from ldd_data.sources.nethack.nld import NldError, find_games, ingest_nld
from ldd_envs.commands import main

nle = pytest.importorskip("nle")
from nle.dataset import db as nld_db  # noqa: E402
from nle.dataset import populate_db  # noqa: E402

NLE_TESTS = Path(nle.__file__).parent / "tests"


def episodes(path) -> dict:
    """Episodes by their source key: (metadata without the decoder's timing, every step field)."""
    ds = ldd_data.open(path)
    out = {}
    for e in ds.episode_ids():
        info = ds.episode_info(e)
        ep = ds.episode(e)
        out[info["source_sha256"]] = (info["metadata"], {k: ep[k] for k in ep})
    return out


def same(a, b) -> None:
    assert a.keys() == b.keys()
    for k in a:
        (ma, sa), (mb, sb) = a[k], b[k]
        assert ma == mb, k
        assert sa.keys() == sb.keys()
        for f in sa:
            if isinstance(sa[f], np.ndarray):
                np.testing.assert_array_equal(sa[f], sb[f])
            else:
                assert sa[f] == sb[f], f


# the real public-server recordings of nle/tests laid out as alt.org does (root/<player>/<date>.ttyrec.bz2,
# an xlogfile): Alice's two files are two games, bob's two files the two parts of one game, carol's
# last file a game of its own
PLAYERS = {"Alice": ["2009-02-05.10_33_51", "2012-02-16.21_09_51"],
           "bob": ["2017-07-28.18_44_17", "2018-09-27.00_20_39"],
           "carol": ["2019-11-18.08_52_15", "2020-10-03.17_27_10"]}
GAMES = [("Alice", 0, 0), ("Alice", 1, 1), ("bob", 0, 1), ("carol", 0, 0), ("carol", 1, 1)]


def file_time(stem: str) -> int:
    return int(dt.datetime.strptime(stem, "%Y-%m-%d.%H_%M_%S").replace(tzinfo=dt.UTC).timestamp())


def public_server_tree(root: Path) -> Path:
    for player, stems in PLAYERS.items():
        (root / player).mkdir(parents=True)
        for stem in stems:
            shutil.copy(NLE_TESTS / f"{stem}.ttyrec.bz2", root / player / f"{stem}.ttyrec.bz2")
    lines = []
    for i, (player, first, last) in enumerate(GAMES):
        start, end = file_time(PLAYERS[player][first]) - 60, file_time(PLAYERS[player][last]) + 3600
        fields = {"version": "3.6.6", "points": 100 + i, "deathdnum": 0, "deathlev": 1 + i, "maxlvl": 1 + i,
                  "hp": 0, "maxhp": 14, "deaths": 1, "deathdate": 20200101, "birthdate": 20200101, "uid": 5,
                  "role": "Val", "race": "Hum", "gender": "Fem", "align": "Neu", "name": player,
                  "death": "killed by a jackal", "while": "sleeping" if i % 2 else None, "conduct": "0xfce",
                  "turns": 500 + i, "achieve": "0x0", "realtime": 900, "starttime": start, "endtime": end,
                  "gender0": "Fem", "align0": "Neu", "flags": "0x4"}
        lines.append("\t".join(f"{k}={v}" for k, v in fields.items() if v is not None))
    (root / "xlogfile.nh366").write_text("\n".join(lines) + "\n")
    (root / "blacklist.txt").write_text("")
    return root


def test_public_server_database_gives_the_ttyrec_ingest(tmp_path):
    root = public_server_tree(tmp_path / "altorg")
    db = str(tmp_path / "ttyrecs.db")
    nld_db.create(db)
    populate_db.add_altorg_directory(str(root), "altorg", db)
    found, summary = find_games(db)
    assert summary["dataset"] == "altorg" and summary["ttyrec_version"] == 1 and summary["games"] == 5
    # the database's games, parts in order, real names back from the players' folders
    assert sorted((g.game.name, len(g.parts)) for g in found.games) == [
        ("Alice", 1), ("Alice", 1), ("bob", 2), ("carol", 1), ("carol", 1)]
    r = ingest_nld(db, tmp_path / "from-db", progress=False)
    assert r.summary()["ok"] == 5 and r.summary()["nld"]["games"] == 5
    recordings.ingest_ttyrec([root], tmp_path / "from-files", progress=False)
    from_db, from_files = episodes(tmp_path / "from-db"), episodes(tmp_path / "from-files")
    assert len(from_db) == 5
    same(from_db, from_files)
    deaths = sorted(m["xlogfile"]["death"] for m, _ in from_db.values())
    assert deaths.count("killed by a jackal while sleeping") == 2
    # a rerun skips every game, and the report still says where they came from
    again = ingest_nld(db, tmp_path / "from-db", progress=False)
    assert again.summary()["skipped"] == 5
    written = json.loads((tmp_path / "from-db" / "ingest-report.json").read_text())
    assert written["summary"]["nld"]["dataset"] == "altorg" and len(written["history"]) == 1


def test_nle_made_games_and_moved_files(tmp_path):
    base = tmp_path / "nle_data"
    for i, f in enumerate(sorted(NLE_TESTS.glob("nle.*.ttyrec*.bz2"))):
        pid = f.name.split(".")[1]
        run = base / f"run{i}"
        run.mkdir(parents=True)
        shutil.copy(f, run / f.name)
        fields = {"version": "3.6.6", "points": 10 * i, "deathdnum": 0, "deathlev": 1, "maxlvl": 1, "hp": 0,
                  "maxhp": 12, "deaths": 1, "deathdate": 20210101, "birthdate": 20210101, "uid": 1000,
                  "role": "Val", "race": "Hum", "gender": "Fem", "align": "Neu", "name": "Agent",
                  "death": "killed by a jackal", "conduct": "0x0", "turns": 100, "achieve": "0x0",
                  "realtime": 10, "starttime": 1600000000 + i, "endtime": 1600000100 + i, "gender0": "Fem",
                  "align0": "Neu", "flags": "0x0", "ttyrecname": f.name}
        (run / f"nle.{pid}.xlogfile").write_text("\t".join(f"{k}={v}" for k, v in fields.items()) + "\n")
    db = str(tmp_path / "ttyrecs.db")
    nld_db.create(db)
    populate_db.add_nledata_directory(str(base), "nletest", db)
    found, summary = find_games(db, "nletest")
    assert summary["ttyrec_version"] != 1 and summary["games"] == 2
    assert all(g.game.fields["ttyrecname"] == g.parts[0].name for g in found.games)
    ingest_nld(db, tmp_path / "from-db", dataset="nletest", progress=False)
    recordings.ingest_ttyrec([base], tmp_path / "from-files", progress=False)
    same(episodes(tmp_path / "from-db"), episodes(tmp_path / "from-files"))
    # the files moved: --root says where they are now
    moved = tmp_path / "elsewhere"
    shutil.move(str(base), moved)
    with pytest.raises(NldError, match="--root"):
        find_games(db, "nletest")
    res = CliRunner().invoke(main, ["ingest", "nld", db, "--dataset", "nletest", "--root", str(moved),
                                    "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    assert ldd_data.open(tmp_path / "ds").num_episodes == 2


def test_errors_name_the_database(tmp_path):
    bad = tmp_path / "notes.db"
    bad.write_text("not sqlite")
    res = CliRunner().invoke(main, ["ingest", "nld", str(bad), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 1 and "not an sqlite database" in res.output and "Traceback" not in res.output
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(NldError, match="not an nle.dataset database"):
        find_games(other)
    db = str(tmp_path / "ttyrecs.db")
    nld_db.create(db)
    with pytest.raises(NldError, match="holds 0 datasets"):
        find_games(db)
    with pytest.raises(NldError, match="no dataset 'nld-aa'"):
        find_games(db, "nld-aa")
    assert not (tmp_path / "ds").exists() or not any((tmp_path / "ds").iterdir())
    assert os.path.exists(db)
