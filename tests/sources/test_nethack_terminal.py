"""The terminal each recorded game was played in: inferred per part, kept in the episode's
metadata, shown by `ldd-data info` and `stats` (issue 19's first step; screens stay 24x80)."""
import shutil
from pathlib import Path

from click.testing import CliRunner

import ldd_data
from ldd_data.cli import main
from ldd_data.sources.nethack.recordings import ingest_ttyrec
from ldd_data.sources.ttyrec import scan_geometry

NLE_TESTS = Path(__import__("nle").__file__).parent / "tests"
FILES = ("2017-07-28.18_44_17.ttyrec.bz2", "2018-09-27.00_20_39.ttyrec.bz2", "nle.2783801.0.ttyrec3.bz2")


def test_inferred_terminal_size_per_episode_in_metadata_info_and_stats(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for name in FILES:
        shutil.copy(NLE_TESTS / name, src / name)
    assert ingest_ttyrec([src], tmp_path / "ds", progress=False)["summary"]["ok"] == 3
    ds = ldd_data.open(tmp_path / "ds")
    sizes = {}
    for e in ds.episode_ids():
        info = ds.episode_info(e)
        t = info["metadata"]["terminal"]
        geo = scan_geometry(NLE_TESTS / info["source_path"])
        assert t["parts"] == [{"cols": geo.cols, "rows": geo.rows, "encoding": geo.encoding}]
        assert (t["cols"], t["rows"]) == (geo.cols, geo.rows)
        sizes[info["source_path"]] = f"{geo.cols}x{geo.rows}"
        assert ds.episode(e)["tty_chars"].shape[1:] == (24, 80)  # the grids stay NLE's shape
    assert sizes["nle.2783801.0.ttyrec3.bz2"] == "80x24"
    assert sizes["2017-07-28.18_44_17.ttyrec.bz2"] != "80x24"
    out = CliRunner().invoke(main, ["info", str(tmp_path / "ds")]).output
    line = next(x for x in out.splitlines() if x.startswith("terminal sizes: "))
    assert all(f"{s} (1 episode)" in line for s in sizes.values())
    out = CliRunner().invoke(main, ["stats", str(tmp_path / "ds")]).output
    assert all(s in out for s in sizes.values()) and "terminal sizes" in out


def _v1(records: list[bytes]) -> bytes:
    import struct
    return b"".join(struct.pack("<iii", 1_600_000_000 + i, 0, len(r)) + r for i, r in enumerate(records))


def _at(row: int, col: int, text: str) -> bytes:  # 1-based cursor moves, as NetHack's tty sends them
    return f"\x1b[{row};{col}H{text}".encode()


def test_wide_terminal_language_is_read_before_the_crop(tmp_path):
    """A 100x30 terminal drawn as NetHack's tty draws it: a message longer than 80 columns, an
    inventory menu at the right edge, status lines at the bottom rows. The grids are the 24x80 crop;
    message, overlay and stats come whole from the native screen."""
    long_msg = "You hear the footsteps of a guard on patrol.  You hear a door open somewhere far off."
    status = [_at(29, 1, "Agent the Candidate St:18 Dx:11 Co:9 In:9 Wi:13 Ch:11 Neutral"),
              _at(30, 1, "Dlvl:3 $:45 HP:12(16) Pw:5(7) AC:-1 Xp:4/77 T:1203 Hungry Stun")]
    menu = [_at(1, 58, "Weapons"), _at(2, 58, "a - a blessed +2 long sword (weapon in hand)"),
            _at(3, 58, "Armor"), _at(4, 58, "b - an uncursed +1 pair of leather gloves (being worn)"),
            _at(5, 58, "(end)")]
    records = [b"\x1b[2J" + b"".join(status), _at(1, 1, long_msg), b"\x1b[1;1H\x1b[K" + b"".join(menu)]
    src = tmp_path / "in"
    src.mkdir()
    (src / "wide.ttyrec").write_bytes(_v1(records))
    assert ingest_ttyrec([src], tmp_path / "ds", progress=False)["summary"]["ok"] == 1
    ds = ldd_data.open(tmp_path / "ds")
    ep = ds.episode(0)
    assert ds.episode_info(0)["metadata"]["terminal"]["cols"] >= 100
    assert ep["tty_chars"].shape == (3, 24, 80)
    assert ep["message"][1] == long_msg and len(long_msg) > 80
    assert ep["overlay"][2] == ("Weapons\na - a blessed +2 long sword (weapon in hand)\nArmor\n"
                                "b - an uncursed +1 pair of leather gloves (being worn)")
    assert ep["message"][2] == ""
    for t in range(3):
        stats = (ep["hp"][t], ep["hp_max"][t], ep["ac"][t], ep["xp_level"][t], ep["turn"][t])
        assert stats == (12, 16, -1, 4, 1203)
        assert ep["hunger"][t] == "Hungry" and ep["condition"][t] == "Stun"
        assert ep["status"][t].endswith("T:1203 Hungry Stun")


def _wide_game(path: Path) -> None:
    """A 95x30 game written as a v1 ttyrec: a message to column 95, status lines at rows 29-30."""
    status = [_at(29, 1, "Agent the Candidate St:18 Dx:11 Co:9 In:9 Wi:13 Ch:11 Neutral"),
              _at(30, 1, "Dlvl:3 $:45 HP:12(16) Pw:5(7) AC:-1 Xp:4/77 T:1203 Hungry Stun")]
    path.write_bytes(_v1([b"\x1b[2J" + b"".join(status), _at(1, 1, "x" * 95),
                          _at(1, 60, "Weapons") + _at(2, 60, "a - a dagger") + _at(3, 60, "(end)")]))


def test_screen_native_keeps_the_whole_terminal_and_round_trips(tmp_path):
    import numpy as np

    from ldd_data.validate import validate
    from ldd_train.data.stream import WindowStream
    src = tmp_path / "in"
    src.mkdir()
    _wide_game(src / "wide.ttyrec")
    shutil.copy(NLE_TESTS / "nle.2783801.0.ttyrec3.bz2", src / "nle.2783801.0.ttyrec3.bz2")
    r = CliRunner().invoke(main, ["ingest", "ttyrec", str(src), "--out", str(tmp_path / "nat"),
                                  "--screen", "native"])
    assert r.exit_code == 0, r.output
    ingest_ttyrec([src], tmp_path / "crop", progress=False)
    nat, crop = ldd_data.open(tmp_path / "nat"), ldd_data.open(tmp_path / "crop")
    spec = {f.name: f for f in nat.fields}
    geo = scan_geometry(src / "wide.ttyrec")  # the largest terminal of the two games
    assert (geo.rows, geo.cols) == (30, 95)
    assert spec["tty_chars"].shape == spec["tty_colors"].shape == (30, 95)
    assert validate(tmp_path / "nat").ok

    def by_path(ds):
        return {ds.episode_info(e)["source_path"]: ds.episode(e) for e in ds.episode_ids()}

    a, b = by_path(nat), by_path(crop)
    for name in a:
        x, y = a[name], b[name]
        np.testing.assert_array_equal(x["tty_chars"][:, :24, :80], y["tty_chars"])  # the crop is its corner
        np.testing.assert_array_equal(x["tty_colors"][:, :24, :80], y["tty_colors"])
        for k in ("message", "status", "overlay", "hp", "hunger", "keys"):  # the same language either way
            assert list(x[k]) == list(y[k]), (name, k)
    nle_game = a["nle.2783801.0.ttyrec3.bz2"]
    assert (nle_game["tty_chars"][:, 24:] == 32).all() and (nle_game["tty_chars"][:, :, 80:] == 32).all()
    assert (nle_game["tty_colors"][:, 24:] == 0).all()  # padding: blank, no colour
    wide = a["wide.ttyrec"]
    assert wide["tty_chars"][1, 0, :95].tobytes() == b"x" * 95 and wide["message"][1] == "x" * 95
    assert bytes(wide["tty_chars"][0, 29, :6]) == b"Dlvl:3"
    # the reader, the training stream and the Hub export take the larger grids
    s = WindowStream(nat, batch_size=2, seq_len=2, fields=["tty_chars", "message"])
    batch = next(iter(s))
    assert tuple(batch["tty_chars"].shape) == (2, 2, 30, 95)
    r = CliRunner().invoke(main, ["export-hf", str(tmp_path / "nat"), str(tmp_path / "hf")])
    assert r.exit_code == 0, r.output
    hf = by_path(ldd_data.open(tmp_path / "hf"))
    np.testing.assert_array_equal(hf["wide.ttyrec"]["tty_chars"], wide["tty_chars"])
    # a run again skips what is in; games needing a larger terminal go to a new dataset
    again = ingest_ttyrec([src], tmp_path / "nat", progress=False, screen="native")["summary"]
    assert (again["ok"], again["skipped"]) == (0, 2)
    more = tmp_path / "more"
    more.mkdir()
    shutil.copy(NLE_TESTS / "2017-07-28.18_44_17.ttyrec.bz2", more / "a.ttyrec.bz2")  # 155x52
    r = CliRunner().invoke(main, ["ingest", "ttyrec", str(more), "--out", str(tmp_path / "nat"),
                                  "--screen", "native"])
    assert r.exit_code == 1 and "its screens are 95x30" in r.output and "new dataset" in r.output
    assert r.output.count("Error:") == 1 and "Traceback" not in r.output


def test_batches_of_a_wider_terminal_hold_fewer_frames_and_the_same_frames(tmp_path):
    """With ``native``, a batch also keeps the whole terminal of each frame: a 100x30 terminal's
    batches hold 3840/(3840 + 3000) as many frames (24x80 characters and colours, and the whole
    terminal), so a batch takes the memory of 24x80 frames; the frames are the same however they
    are batched."""
    import numpy as np

    from ldd_data.sources.ttyrec import decode
    path = tmp_path / "wide.ttyrec"
    path.write_bytes(_v1([b"\x1b[2J" + _at(30, 1, "Dlvl:1")] + [_at(1, 1, f"step {i:02d} " + "y" * 92)
                                                                for i in range(40)]))
    wide = list(decode(path, batch_size=10, native=True))
    narrow = list(decode(path, batch_size=10))
    assert [len(b) for b in narrow] == [10, 10, 10, 10, 1]
    assert max(len(b) for b in wide) == 10 * 3840 // (3840 + 30 * 100) == 5
    assert sum(len(b) for b in wide) == 41 and wide[0].native.shape[1:] == (30, 100)
    for name in ("tty_chars", "tty_colors", "tty_cursor", "timestamp"):
        assert np.array_equal(np.concatenate([getattr(b, name) for b in wide]),
                              np.concatenate([getattr(b, name) for b in narrow]))
    assert np.concatenate([b.native for b in wide])[5, 0, :8].tobytes() == b"step 04 "
    tall = tmp_path / "tall.ttyrec"  # taller, not wider (30 rows of 80): still a native grid kept
    tall.write_bytes(_v1([b"\x1b[2J" + _at(30, 1, "Dlvl:1")] + [_at(1, 1, f"x{i}") for i in range(20)]))
    assert max(len(b) for b in decode(tall, batch_size=10, native=True)) < 10
