"""NetHack games that an ``nle.dataset`` database already knows (``ttyrecs.db``, sqlite, as
``nle.dataset.populate_db`` makes it for NLD-AA, NLD-NAO or any NLE-recorded directory): the games,
their ordered parts and their xlogfile rows are read from the database and the files where they
are, without moving anything; the conversion is ``ingest ttyrec``'s, so the same files give the same
episodes (tested: a database built by nle's own functions over the public-server fixture of
``nle/tests`` against ``ingest ttyrec`` of that directory).

What the database changes, and how it is undone:

- NLE's populate step pseudonymises alt.org player names as ``Player<i>`` (a per-database index).
  Our pseudonyms are salted hashes of the real name, which alt.org's layout keeps as the folder of
  each player's recordings (``<root>/<name>/<date>.ttyrec.bz2``): that folder's name is used.
- It folds ``while`` into ``death`` ("killed by a rothe while sleeping"): the same text our episodes
  store. Columns a line did not have are ``-1`` there, and are left out here.
- NLE-made games (``ttyrec_version`` 2 or 3) lose the ``ttyrecname`` column: it is the file's name.
- Its part assignment (file times against xlogfile start and end times) and its purge of games
  quit within 10 turns are the database's: ``ingest nld`` takes the games it has, as it has them.
"""
from __future__ import annotations

import os
import re
import sqlite3
from pathlib import Path

from .layout import GameFiles, Inputs
from .xlogfile import Game

TABLES = ("games", "ttyrecs", "datasets", "roots")
PSEUDONYM_RE = re.compile(r"^Player\d+$")


class NldError(ValueError):
    """A database that is not an nle.dataset one, or a dataset it does not have."""


def connect(db: str | os.PathLike) -> sqlite3.Connection:
    p = Path(db)
    if not p.is_file():
        raise NldError(f"{p}: no such database file")
    try:
        conn = sqlite3.connect(f"file:{p.resolve()}?mode=ro", uri=True)
        have = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.DatabaseError as e:
        raise NldError(f"{p}: not an sqlite database ({e})") from None
    missing = [t for t in TABLES if t not in have]
    if missing:
        conn.close()
        raise NldError(f"{p}: not an nle.dataset database (no table {', '.join(missing)}; "
                       f"nle.dataset.populate_db makes one)")
    return conn


def datasets(conn: sqlite3.Connection) -> dict[str, tuple[str, int]]:
    """Dataset name -> (root, ttyrec version)."""
    rows = conn.execute("SELECT dataset_name, root, ttyrec_version FROM roots")
    return {n: (r, int(v)) for n, r, v in rows}


def find_games(db: str | os.PathLike, dataset: str | None = None, root: str | os.PathLike | None = None
               ) -> tuple[Inputs, dict]:
    """The games of ``dataset`` (the database's only one when None) as ``ingest ttyrec`` finds games:
    parts in order under ``root`` (default: the root the database records), with their xlogfile rows.
    Returns the inputs and a summary (dataset, root, ttyrec version, games, parts missing on disk)."""
    conn = connect(db)
    try:
        known = datasets(conn)
        if dataset is None:
            if len(known) != 1:
                raise NldError(f"{db}: holds {len(known)} datasets ({', '.join(sorted(known)) or 'none'}); "
                               f"choose one with --dataset")
            dataset = next(iter(known))
        if dataset not in known:
            raise NldError(f"{db}: no dataset {dataset!r} (it has {', '.join(sorted(known)) or 'none'})")
        db_root, version = known[dataset]
        base = Path(root) if root is not None else Path(db_root)
        if not base.is_dir():
            raise NldError(f"{db}: the files of {dataset!r} are not at {base} (give their folder with "
                           f"--root)")
        conn.row_factory = sqlite3.Row
        rows = conn.execute("SELECT games.* FROM games JOIN datasets ON games.gameid = datasets.gameid "
                            "WHERE datasets.dataset_name = ? ORDER BY games.gameid", (dataset,)).fetchall()
        parts: dict[int, list[str]] = {}
        for gid, path in conn.execute(
                "SELECT ttyrecs.gameid, ttyrecs.path FROM ttyrecs JOIN datasets ON ttyrecs.gameid = "
                "datasets.gameid WHERE datasets.dataset_name = ? ORDER BY ttyrecs.gameid, ttyrecs.part",
                (dataset,)):
            parts.setdefault(int(gid), []).append(path)
    finally:
        conn.close()
    found = Inputs()
    layout = "altorg" if version == 1 else "nle"
    missing = 0
    for row in rows:
        files = [base / p for p in parts.get(int(row["gameid"]), [])]
        if not files:
            continue
        absent = [f for f in files if not f.is_file()]
        if absent:
            missing += len(absent)
            found.problems.append(f"{db}: game {row['gameid']} of {dataset!r}: {absent[0]} is not there")
            continue
        found.games.append(GameFiles(base, files, layout, _game(row, files, layout, db)))
    return found, {"database": str(db), "dataset": dataset, "root": str(base), "ttyrec_version": version,
                   "games": len(found.games), "missing_parts": missing}


def _game(row: sqlite3.Row, files: list[Path], layout: str, db) -> Game:
    fields = {}
    for k in row.keys():
        v = row[k]
        if k == "gameid" or v is None or v == -1 or v == "-1":
            continue
        fields[k] = v
    if layout == "altorg" and PSEUDONYM_RE.match(str(fields.get("name", ""))):
        fields["name"] = files[0].parent.name      # the player's folder holds the real name
    if layout == "nle":
        fields.setdefault("ttyrecname", files[0].name)
    return Game(fields, f"{db}:games", int(row["gameid"]))


def ingest_nld(db: str | os.PathLike, out: str | os.PathLike, dataset: str | None = None,
               root: str | os.PathLike | None = None, **options):
    """Ingest the games of an nle.dataset database into dataset ``out`` (``options``: those of
    ``ingest_ttyrec``: workers, engine, split, salt, steps, codec, progress, ...). Returns the report,
    whose details also say which database, dataset and root were read."""
    from .recordings import ingest_ttyrec
    found, summary = find_games(db, dataset, root)
    return ingest_ttyrec([], out, inputs=found, allow_empty=True, details={"nld": summary}, **options)
