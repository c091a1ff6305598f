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
