"""Finding the games in a directory of NetHack recordings, whatever its layout.

Three layouts are recognised, per directory given:
- public server (alt.org, NAO): ``<player>/<YYYY-MM-DD.HH:MM:SS>.ttyrec[.bz2|.gz]`` with
  ``xlogfile*`` in the root and an optional ``blacklist.txt``. A game may be split over several
  files: a player plays one game at a time, so each file belongs to the game of that player whose
  [start - 5 min, end] contains the file's creation time (in its name); files are joined in time order.
  Files that fall in no game (a game still running, a crash, no xlogfile row) are games of their own
  with no xlogfile metadata.
- NLE save directory: ``nle.<pid>.<n>.ttyrec{2,3}.bz2`` + ``nle.<pid>.xlogfile``, whose rows name
  their file (``ttyrecname=``).
- loose files: each file is one game.
"""
from __future__ import annotations

import datetime as dt
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from .xlogfile import Game, read_xlogfile

TTYREC_RE = re.compile(r"\.ttyrec[23]?(\.bz2|\.gz)?$")
ALTORG_NAME_RE = re.compile(r"^(\d{4}-\d{2}-\d{2})\.(\d{2})[:_](\d{2})[:_](\d{2})\.ttyrec(\.bz2|\.gz)?$")
NLE_NAME_RE = re.compile(r"^nle\.(\d+)\.(\d+)\.ttyrec([23]?)(\.bz2|\.gz)?$")
SLACK = 5 * 60  # file creation vs xlogfile starttime: they differ by up to a few minutes


@dataclass
class GameFiles:
    """One game: its ttyrec parts in order, relative to ``root``, and its xlogfile row if known."""

    root: Path
    parts: list[Path]
    layout: str
    game: Game | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def rel(self) -> list[str]:
        return [p.relative_to(self.root).as_posix() if p.is_relative_to(self.root) else p.name
                for p in self.parts]


def altorg_time(name: str) -> float | None:
    m = ALTORG_NAME_RE.match(name)
    if not m:
        return None
    d, hh, mm, ss = m.group(1), m.group(2), m.group(3), m.group(4)
    return dt.datetime.fromisoformat(f"{d}T{hh}:{mm}:{ss}").replace(tzinfo=dt.UTC).timestamp()


def _is_ttyrec(p: Path) -> bool:
    return p.is_file() and bool(TTYREC_RE.search(p.name))


def discover(sources: list[str | Path]) -> tuple[list[GameFiles], list[str]]:
    """Games under the given files and directories, and problems found (e.g. a bad xlogfile line)."""
    games: list[GameFiles] = []
    problems: list[str] = []
    for src in map(Path, sources):
        if src.is_file():
            games.append(GameFiles(src.parent, [src], "loose"))
        elif src.is_dir():
            if any(src.glob("nle.*.xlogfile")) or any(NLE_NAME_RE.match(p.name) for p in src.iterdir()):
                games += _nle_dir(src, problems)
            elif any(src.glob("xlogfile*")) or any(
                    ALTORG_NAME_RE.match(p.name) for d in src.iterdir() if d.is_dir() for p in d.iterdir()):
                games += _altorg_dir(src, problems)
            else:
                for p in sorted(src.rglob("*")):
                    if _is_ttyrec(p):
                        games.append(GameFiles(src, [p], "loose"))
        else:
            problems.append(f"{src}: no such file or directory")
    return games, problems


def _read_games(paths: list[Path], problems: list[str]) -> list[Game]:
    out = []
    for p in paths:
        try:
            out += list(read_xlogfile(p, problems))
        except OSError as e:
            problems.append(f"{p}: unreadable ({e})")
    return out


def _nle_dir(root: Path, problems: list[str]) -> list[GameFiles]:
    rows = {}
    for g in _read_games(sorted(root.glob("nle.*.xlogfile")), problems):
        name = g.fields.get("ttyrecname")
        if name:
            rows[name] = g
    files = sorted((p for p in root.iterdir() if NLE_NAME_RE.match(p.name)),
                   key=lambda p: tuple(int(x) for x in NLE_NAME_RE.match(p.name).groups()[:2]))
    return [GameFiles(root, [p], "nle", rows.get(p.name)) for p in files]


def _altorg_dir(root: Path, problems: list[str]) -> list[GameFiles]:
    black = set()
    if (root / "blacklist.txt").is_file():
        black = {line.strip() for line in (root / "blacklist.txt").read_text().splitlines() if line.strip()}
    # Several xlogfiles may list the same game (3.4.3 and 3.6 logs side by side): keep one.
    seen, by_player = set(), defaultdict(list)
    for g in _read_games(sorted(root.glob("xlogfile*")), problems):
        key = (g.name.lower(), g.starttime, g.endtime)
        if key in seen or g.starttime is None or g.endtime is None:
            continue
        seen.add(key)
        by_player[g.name.lower()].append(g)
    out: list[GameFiles] = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        files = []
        for p in d.iterdir():
            rel = p.relative_to(root).as_posix()
            if not _is_ttyrec(p) or rel in black:
                continue
            t = altorg_time(p.name)
            if t is None:
                problems.append(f"{p}: name is not <YYYY-MM-DD.HH:MM:SS>.ttyrec[.bz2|.gz]; "
                                "taken as a game of its own")
                out.append(GameFiles(root, [p], "altorg"))
                continue
            files.append((t, p))
        files.sort()
        out += _assign(root, files, sorted(by_player.get(d.name.lower(), []), key=lambda g: g.starttime))
    return out


def _assign(root: Path, files: list[tuple[float, Path]], games: list[Game]) -> list[GameFiles]:
    """One pass over a player's files and games, both in time order."""
    out: list[GameFiles] = []
    current: GameFiles | None = None
    gi = 0
    for t, p in files:
        while gi < len(games) and t > games[gi].endtime:
            gi += 1
            current = None
        g = games[gi] if gi < len(games) else None
        if g is not None and t >= g.starttime - SLACK:
            if current is None or current.game is not g:
                current = GameFiles(root, [], "altorg", g)
                out.append(current)
            current.parts.append(p)
        else:
            out.append(GameFiles(root, [p], "altorg", None, ["no xlogfile game covers this file"]))
    return out
