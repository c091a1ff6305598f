"""Finding games in recording directories; xlogfile parsing and matching."""
import json
from pathlib import Path

import pytest

from ldd_data.sources.nethack.layout import discover
from ldd_data.sources.nethack.xlogfile import XlogfileError, episode_metadata, parse_line, pseudonym

ALTORG = Path(__import__("nle").__file__).parent / "tests" / "altorg"


@pytest.mark.skipif(not ALTORG.is_dir(), reason="nle's altorg test directory is not installed")
def test_altorg_assignment_matches_nle_database_fixture():
    games, problems = discover([ALTORG])
    assert problems == []
    # nle ships the games its own populate_db assigns (db.json): file -> (game id, part)
    rows = json.loads((ALTORG / "db.json").read_text())
    want: dict[int, list[str]] = {}
    for r in rows:
        want.setdefault(r[4], []).insert(r[1], r[0])
    ours = {tuple(g.rel): (g.game.starttime, g.game.endtime) for g in games if g.game is not None}
    assert sorted(ours) == sorted(tuple(v) for v in want.values())
    times = {r[0]: (r[27], r[28]) for r in rows}
    for parts, t in ours.items():
        assert all(times[p] == t for p in parts)
    unmatched = [g.rel[0] for g in games if g.game is None]
    assert unmatched == ["aartist/2008-09-08.06_37_20.ttyrec.bz2", "aartist/2008-09-09.02_29_21.ttyrec.bz2",
                         "aartist/2008-10-11.04_39_04.ttyrec.bz2", "aartist/2008-10-11.04_53_42.ttyrec.bz2"]
    assert not any("2019-08-03.18_44_49" in p for g in games for p in g.rel)  # blacklisted


def test_xlogfile_lines_both_separators():
    new = parse_line("version=3.6.3\tpoints=1254\tname=Bob\tdeath=killed by an elf zombie\twhile=frozen\t"
                     "turns=2662\tstarttime=1564092226\tendtime=1564100187\trole=Kni")
    old = parse_line("version=3.4.3:points=537:name=Ann:death=ascended:turns=1346:starttime=1:endtime=2")
    assert new.fields["points"] == 1254 and not new.won
    assert new.death == "killed by an elf zombie while frozen"
    assert old.fields["version"] == "3.4.3" and old.won and old.fields["turns"] == 1346
    meta = episode_metadata(new, salt="s")
    assert meta["player"] == pseudonym("Bob", "s") != pseudonym("Bob", "t") and "Bob" not in json.dumps(meta)
    assert meta["role"] == "Kni" and meta["points"] == 1254
    with pytest.raises(XlogfileError, match="f.xlog:3: points='many' is not a number"):
        parse_line("points=many\tname=x", "f.xlog", 3)


def test_nle_directory_and_loose_files(tmp_path):
    d = tmp_path / "nle_data"
    d.mkdir()
    for n in (0, 1, 2, 10):
        (d / f"nle.77.{n}.ttyrec3.bz2").write_bytes(b"")
    (d / "nle.77.xlogfile").write_text(
        "version=3.6.6\tname=Agent\tdeath=quit\tturns=9\tstarttime=1\tendtime=2\t"
        "ttyrecname=nle.77.1.ttyrec3.bz2\n"
        "version=3.6.6\tname=Agent\tdeath=died\tturns=5\tstarttime=3\tendtime=4\t"
        "ttyrecname=nle.77.10.ttyrec3.bz2\n")
    loose = tmp_path / "x.ttyrec"
    loose.write_bytes(b"")
    games, problems = discover([d, loose, tmp_path / "missing"])
    assert problems == [f"{tmp_path / 'missing'}: no such file or directory"]
    assert [g.rel for g in games] == [["nle.77.0.ttyrec3.bz2"], ["nle.77.1.ttyrec3.bz2"],
                                      ["nle.77.2.ttyrec3.bz2"], ["nle.77.10.ttyrec3.bz2"], ["x.ttyrec"]]
    assert [g.game and g.game.fields["turns"] for g in games] == [None, 9, None, 5, None]
    assert [g.layout for g in games] == ["nle"] * 4 + ["loose"]


def test_bad_xlogfile_line_is_reported_not_fatal(tmp_path):
    root = tmp_path / "srv"
    (root / "bob").mkdir(parents=True)
    (root / "bob" / "2020-01-01.10:00:00.ttyrec").write_bytes(b"")
    (root / "xlogfile").write_text("name=bob\tstarttime=1577872800\tendtime=1577880000\tturns=3\n"
                                   "garbage line\n")
    games, problems = discover([root])
    assert len(games) == 1 and games[0].game.fields["turns"] == 3  # the good line still counts
    assert len(problems) == 1 and "xlogfile:2" in problems[0] and "not key=value" in problems[0]


def test_record_lists_every_game_in_the_xlogfile(tmp_path):
    from click.testing import CliRunner

    from ldd_data.cli import main
    r = CliRunner().invoke(main, ["record", "nethack", "--episodes", "3", "--out", str(tmp_path / "rec"),
                                  "--max-steps", "50", "--policy", "random"])
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in (tmp_path / "rec").iterdir())
    assert len([f for f in files if f.endswith(".ttyrec3.bz2")]) == 3
    assert len([f for f in files if f.endswith(".xlogfile")]) == 1
    games, problems = discover([tmp_path / "rec"])
    assert problems == [] and len(games) == 3
    for g in games:
        assert g.game is not None and g.game.fields["ttyrecname"] == g.parts[0].name
        assert g.parts[0].stat().st_size > 100
        assert g.game.fields["role"] == "Mon" and g.game.fields["turns"] >= 1
    assert "3 games recorded" in r.output


def test_recorded_xlogfile_is_readable_by_nle_dataset(tmp_path):
    """nle.dataset matches NLE directories by `ttyrecname=` read to the end of the line."""
    import nle.dataset as nld
    from nle.dataset import populate_db

    from ldd_data.sources.nethack.record import record
    rec = tmp_path / "data" / "run1"
    record(rec, 2, "random", 0, 30, progress=False)
    db = str(tmp_path / "ttyrecs.db")
    nld.db.create(db)
    populate_db.add_nledata_directory(str(tmp_path / "data"), "mine", db)
    with nld.db.connect(db) as conn:
        n = conn.execute("SELECT COUNT(*) FROM datasets WHERE dataset_name = 'mine'").fetchone()[0]
    assert n == 2
