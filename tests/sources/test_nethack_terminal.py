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
