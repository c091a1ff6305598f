"""NetHack xlogfiles: one finished game per line, ``key=value`` fields.

NetHack 3.4.3 separates fields with ':', 3.6+ (and NLE) with tabs; the separator is decided per
line. Player names are pseudonymised for datasets (stable: the same name always gets the same
pseudonym, salted so that a corpus can choose its own).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Iterator

INT_FIELDS = ("points", "deathdnum", "deathlev", "maxlvl", "hp", "maxhp", "deaths", "deathdate", "birthdate",
              "uid", "turns", "realtime", "starttime", "endtime")
# What an episode row keeps (name pseudonymised): the fields the issue asks for, and the rest as-is.
EPISODE_KEYS = ("version", "role", "race", "gender", "align", "points", "turns", "death", "maxlvl",
                "deathlev", "starttime", "endtime", "realtime", "conduct", "achieve", "ttyrecname")


class XlogfileError(ValueError):
    pass


@dataclass
class Game:
    """One xlogfile line, parsed."""

    fields: dict[str, Any]
    source: str  # file and line number, for messages
    line: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.fields.get("name", ""))

    @property
    def starttime(self) -> int | None:
        return self.fields.get("starttime")

    @property
    def endtime(self) -> int | None:
        return self.fields.get("endtime")

    @property
    def death(self) -> str | None:
        d = self.fields.get("death")
        if d is None:
            return None
        w = self.fields.get("while")
        return f"{d} while {w}" if w else str(d)

    @property
    def won(self) -> bool:
        return str(self.fields.get("death", "")).startswith("ascended")


def parse_line(line: str, source: str = "", lineno: int = 0) -> Game:
    text = line.strip()
    sep = "\t" if "\t" in text else ":"
    out: dict[str, Any] = {}
    for part in text.split(sep):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise XlogfileError(f"{source}:{lineno}: field {part[:40]!r} is not key=value")
        if key in INT_FIELDS:
            try:
                out[key] = int(value)
            except ValueError:
                raise XlogfileError(f"{source}:{lineno}: {key}={value!r} is not a number") from None
        else:
            out[key] = value
    return Game(out, source, lineno)


def read_xlogfile(path: str | Path, problems: list[str] | None = None) -> Iterator[Game]:
    """Games of one xlogfile. A malformed line raises XlogfileError naming file and line, or, when
    a ``problems`` list is given, is recorded there and skipped."""
    p = Path(path)
    with open(p, "rb") as f:
        for i, raw in enumerate(f, 1):
            line = raw.decode("latin-1")
            if not line.strip():
                continue
            try:
                yield parse_line(line, str(p), i)
            except XlogfileError as e:
                if problems is None:
                    raise
                problems.append(str(e))


def pseudonym(name: str, salt: str = "ldd") -> str:
    return "player-" + hashlib.sha256(f"{salt}\x00{name}".encode()).hexdigest()[:12]


def episode_metadata(game: Game, salt: str = "ldd") -> dict[str, Any]:
    """The xlogfile fields an episode keeps, the player name replaced by its pseudonym."""
    meta = {k: game.fields[k] for k in EPISODE_KEYS if k in game.fields}
    meta["death"] = game.death
    meta["player"] = pseudonym(game.name, salt)
    return meta


def write_line(fields: dict[str, Any]) -> str:
    """One xlogfile line in the tab-separated (3.6+, NLE) form."""
    return "\t".join(f"{k}={v}" for k, v in fields.items()) + "\n"
