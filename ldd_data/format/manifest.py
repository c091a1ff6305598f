"""The manifest: the commit point of a dataset and its table of contents."""
from __future__ import annotations

from typing import Any

from .schema import SUPPORTED_MAJOR, FieldSpec, SchemaError, split_problem

MANIFEST = "manifest.json"
SHARDS = "shards"
REQUIRED = ("format", "format_version", "name", "fields", "splits", "counts", "shards", "files", "stats",
            "sources", "next_episode_id", "next_shard")


def shard_dir_name(shard_id: int) -> str:
    return f"{int(shard_id):06d}"


def object_problems(m: Any, required, not_object: str) -> list[str]:
    """The first problems of a JSON file's object: not an object (``not_object``), or keys missing."""
    if not isinstance(m, dict):
        return [not_object]
    return [f"missing key {k!r}" for k in required if k not in m]


def check_manifest(m: Any) -> list[str]:
    """Structural problems of a manifest (empty when it can be read)."""
    problems = object_problems(m, REQUIRED, "manifest is not a JSON object")
    if problems:
        return problems
    if m["format"] != "ldd-trajectories":
        problems.append(f"format is {m['format']!r}, not 'ldd-trajectories'")
    try:
        major = int(str(m["format_version"]).split(".")[0])
        if major != SUPPORTED_MAJOR:
            problems.append(f"format version {m['format_version']} is not supported (this reader knows "
                            f"{SUPPORTED_MAJOR}.x); upgrade ldd")
    except ValueError:
        problems.append(f"format version {m['format_version']!r} is not a version")
    try:
        for f in m["fields"]:
            FieldSpec.from_json(f)
    except (SchemaError, KeyError, TypeError) as e:
        problems.append(f"bad field spec: {e}")
    splits = m["splits"] if isinstance(m["splits"], list) else [m["splits"]]
    problems += [p for p in map(split_problem, splits) if p]
    return problems
