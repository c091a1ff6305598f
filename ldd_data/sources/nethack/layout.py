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

Every file under a directory is accounted for: a ``*.ttyrec[23][.bz2|.gz|.xz]`` file that no layout
claims (public-server names beside NLE ones, files at the top of a server tree) is a loose game;
what cannot be read as a plain file (FIFOs, devices, sockets, broken symlinks), a symlink leading out
of the directory (unless ``follow_symlinks``), a blacklisted file and a file that is a recording by
its content but not by its name come back as ``ignored`` entries with the reason.
"""
from __future__ import annotations

import datetime as dt
import os
import re
import stat
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..ttyrec.container import TtyrecError, detect
from .xlogfile import Game, read_xlogfile

TTYREC_RE = re.compile(r"\.ttyrec[23]?(\.bz2|\.gz|\.xz)?$")
ALTORG_NAME_RE = re.compile(r"^(\d{4}-\d{2}-\d{2})\.(\d{2})[:_](\d{2})[:_](\d{2})\.ttyrec(\.bz2|\.gz|\.xz)?$")
NLE_NAME_RE = re.compile(r"^nle\.(\d+)\.(\d+)\.ttyrec([23]?)(\.bz2|\.gz|\.xz)?$")
COMPANION_RE = re.compile(r"^(xlogfile.*|nle\.\d+\.xlogfile|blacklist\.txt)$")  # read, never games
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


@dataclass
class Inputs:
    """Everything found under the paths given: games, what was ignored and why, problems."""

    games: list[GameFiles] = field(default_factory=list)
    ignored: list[dict[str, Any]] = field(default_factory=list)
    """Report entries (``source``, ``status`` "ignored", ``reason``) of files that are no game."""
    problems: list[str] = field(default_factory=list)
    empty: list[str] = field(default_factory=list)
    """Directories given in which no game was found."""
    followed: list[str] = field(default_factory=list)
    """``link -> target`` of every symlink out of its directory that was followed."""

    def ignore(self, path: Path, reason: str) -> None:
        self.ignored.append({"source": str(path), "status": "ignored", "reason": reason, "frames": 0})


def altorg_time(name: str) -> float | None:
    m = ALTORG_NAME_RE.match(name)
    if not m:
        return None
    d, hh, mm, ss = m.group(1), m.group(2), m.group(3), m.group(4)
    return dt.datetime.fromisoformat(f"{d}T{hh}:{mm}:{ss}").replace(tzinfo=dt.UTC).timestamp()


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a regular file"


def _scan(root: Path, follow: bool, found: Inputs) -> list[Path]:
    """The regular files under ``root`` (paths as under root, sorted); everything else is ignored with
    its reason. Symlinks to files: followed when their target is inside ``root`` (or ``follow``);
    to directories: only out of the tree with ``follow``, never into one scanned already (no loops)."""
    top = root.resolve()
    seen = {top}
    files: list[Path] = []
    stack = [root]
    while stack:
        d = stack.pop()
        try:
            entries = sorted(os.scandir(d), key=lambda e: e.name)
        except OSError as e:
            found.ignore(d, f"unreadable directory ({e.strerror or e})")
            continue
        subdirs = []
        for e in entries:
            p = Path(e.path)
            try:
                link = e.is_symlink()
                st = os.stat(p)  # follows a symlink
            except OSError as err:
                found.ignore(p, "broken symlink" if link else f"cannot stat ({err.strerror or err})")
                continue
            if link:
                target = p.resolve()
                what = "directory" if stat.S_ISDIR(st.st_mode) else "file"
                if not target.is_relative_to(top) and not follow:
                    found.ignore(p, f"symlink to a {what} outside {root} ({target}): not followed "
                                    "(give --follow-symlinks to follow it)")
                    continue
                if not target.is_relative_to(top):
                    found.followed.append(f"{p} -> {target}")
            if stat.S_ISDIR(st.st_mode):
                real = p.resolve()
                if link and (real.is_relative_to(top) or real in seen):  # scanned as itself (no loops)
                    found.ignore(p, f"symlink to a directory scanned as itself ({real})")
                    continue
                seen.add(real)
                subdirs.append(p)
            elif stat.S_ISREG(st.st_mode):
                files.append(p)
            else:
                found.ignore(p, f"{'symlink to ' if link else ''}{_kind(st.st_mode)}, not a regular file")
        stack += reversed(subdirs)
    return sorted(files)


def _looks_recorded(p: Path) -> bool:
    """Whether the bytes of ``p`` parse as a ttyrec (a cheap look at its start)."""
    try:
        detect(p)
    except (TtyrecError, OSError):
        return False
    return True


def find_inputs(sources: list[str | Path], follow_symlinks: bool = False) -> Inputs:
    """Games under the given files and directories, what was ignored (with reasons), problems (e.g.
    a bad xlogfile line) and the directories in which no game was found."""
    found = Inputs()
    for src in map(Path, sources):
        if src.is_dir():
            files = _scan(src, follow_symlinks, found)
            before = len(found.games)
            _directory(src, files, found)
            if len(found.games) == before:
                found.empty.append(str(src))
        elif src.exists():
            mode = src.stat().st_mode
            if stat.S_ISREG(mode):
                found.games.append(GameFiles(src.parent, [src], "loose"))
            else:
                found.ignore(src, f"{_kind(mode)}, not a regular file")
        elif src.is_symlink():
            found.ignore(src, "broken symlink")
        else:
            found.problems.append(f"{src}: no such file or directory")
    return found


def discover(sources: list[str | Path], follow_symlinks: bool = False) -> tuple[list[GameFiles], list[str]]:
    """Games under the given files and directories, and problems found (e.g. a bad xlogfile line)."""
    found = find_inputs(sources, follow_symlinks)
    return found.games, found.problems


def _directory(root: Path, files: list[Path], found: Inputs) -> None:
    """The games of one directory: its layout's, then every other recording in it as a loose game."""
    top = [p for p in files if p.parent == root]
    if any(NLE_NAME_RE.match(p.name) or (p.name.startswith("nle.") and p.name.endswith(".xlogfile"))
           for p in top):
        games = _nle_dir(root, top, found.problems)
    elif any(p.name.startswith("xlogfile") for p in top) or any(
            ALTORG_NAME_RE.match(p.name) for p in files if p.parent.parent == root):
        games = _altorg_dir(root, files, found)
    else:
        games = []
        # NLE writes a folder per run (nle_data/<run>/nle.<pid>.*): each such folder below is an NLE
        # directory (parts named relative to the root given, as an nle.dataset database names them)
        below: dict[Path, list[Path]] = defaultdict(list)
        for p in files:
            if p.parent != root:
                below[p.parent].append(p)
        for d in sorted(below):
            if any(NLE_NAME_RE.match(p.name) for p in below[d]):
                games += _nle_dir(root, below[d], found.problems)
    claimed = {p for g in games for p in g.parts} | {Path(e["source"]) for e in found.ignored}
    for p in files:
        if p in claimed or COMPANION_RE.match(p.name):
            continue
        if TTYREC_RE.search(p.name):
            games.append(GameFiles(root, [p], "loose"))
        elif _looks_recorded(p):
            found.ignore(p, "a ttyrec by its content, but not named *.ttyrec[23][.bz2|.gz|.xz]: "
                            "give the file itself to ingest it")
    found.games += games


def _read_games(paths: list[Path], problems: list[str]) -> list[Game]:
    out = []
    for p in paths:
        try:
            out += list(read_xlogfile(p, problems))
        except OSError as e:
            problems.append(f"{p}: unreadable ({e})")
    return out


def _nle_dir(root: Path, top: list[Path], problems: list[str]) -> list[GameFiles]:
    rows = {}
    logs = [p for p in top if p.name.startswith("nle.") and p.name.endswith(".xlogfile")]
    for g in _read_games(logs, problems):
        name = g.fields.get("ttyrecname")
        if name:
            rows[name] = g
    files = sorted((p for p in top if NLE_NAME_RE.match(p.name)),
                   key=lambda p: tuple(int(x) for x in NLE_NAME_RE.match(p.name).groups()[:2]))
    return [GameFiles(root, [p], "nle", rows.get(p.name)) for p in files]


def _altorg_dir(root: Path, files: list[Path], found: Inputs) -> list[GameFiles]:
    problems = found.problems
    black = set()
    if (root / "blacklist.txt").is_file():
        black = {line.strip() for line in (root / "blacklist.txt").read_text().splitlines() if line.strip()}
    # Several xlogfiles may list the same game (3.4.3 and 3.6 logs side by side): keep one.
    seen, by_player = set(), defaultdict(list)
    logs = [p for p in files if p.parent == root and p.name.startswith("xlogfile")]
    for g in _read_games(logs, problems):
        key = (g.name.lower(), g.starttime, g.endtime)
        if key in seen or g.starttime is None or g.endtime is None:
            continue
        seen.add(key)
        by_player[g.name.lower()].append(g)
    per_player: dict[Path, list[Path]] = defaultdict(list)
    for p in files:
        if p.parent.parent == root and TTYREC_RE.search(p.name):
            per_player[p.parent].append(p)
    out: list[GameFiles] = []
    for d in sorted(per_player):
        timed = []
        for p in per_player[d]:
            rel = p.relative_to(root).as_posix()
            if rel in black:
                found.ignore(p, f"listed in {root / 'blacklist.txt'}")
                continue
            t = altorg_time(p.name)
            if t is None:
                problems.append(f"{p}: name is not <YYYY-MM-DD.HH:MM:SS>.ttyrec[.bz2|.gz|.xz]; "
                                "taken as a game of its own")
                out.append(GameFiles(root, [p], "altorg"))
                continue
            timed.append((t, p))
        timed.sort()
        out += _assign(root, timed, sorted(by_player.get(d.name.lower(), []), key=lambda g: g.starttime))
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
