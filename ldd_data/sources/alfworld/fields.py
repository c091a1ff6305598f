"""The one field set of ALFRED and ALFWorld episodes, so both can live in one dataset.

A field a source does not have is null there (ALFRED has no text observation; ALFWorld traces have
no annotator step descriptions). List-valued per-step values (admissible commands, every
annotator's description, low-level actions) are JSON arrays in a text column: the format has no
ragged string lists, and JSON keeps empty strings and order exact.
"""
from __future__ import annotations

import json

from ...format.schema import FieldSpec

FIELDS = [
    FieldSpec("observation", "string", (), "text",
              "ALFWorld: the text the agent sees at this step (t=0 the initial scene, then the feedback "
              "to the previous command); null for ALFRED"),
    FieldSpec("admissible", "string", (), "text",
              "ALFWorld: JSON array of the admissible commands at this step; null for ALFRED"),
    FieldSpec("description", "string", (), "text",
              "ALFRED: the chosen annotator's step description (high_descs) of this subgoal; null where "
              "the annotator gave none (e.g. the final NoOp) and for ALFWorld"),
    FieldSpec("descriptions", "string", (), "text",
              "ALFRED: JSON array of every annotator's description of this subgoal (null entries where "
              "one has none); null for ALFWorld"),
    FieldSpec("subgoal", "int64", (), "scalar", "ALFRED: high_idx of the subgoal; null for ALFWorld"),
    FieldSpec("low_actions", "string", (), "text",
              "ALFRED: JSON array of the low-level action names (plan.low_actions) of this subgoal; "
              "null for ALFWorld"),
    FieldSpec("action", "string", (), "action",
              "ALFRED: the high-level PDDL action 'Action arg1 arg2'; ALFWorld: the expert's command; "
              "null in action-free ingests and on an ALFWorld episode's last step"),
]


def jlist(values) -> str:
    """A list as compact JSON text (unicode kept as is)."""
    return json.dumps(list(values), ensure_ascii=False, separators=(",", ":"))


def need(cond: bool, reason: str, error: type[Exception] = ValueError) -> None:
    """Raise ``error(reason)`` unless ``cond``: the one check both input readers are made of."""
    if not cond:
        raise error(reason)


def string_list(v, where: str, error: type[Exception] = ValueError) -> list[str]:
    need(isinstance(v, list) and all(isinstance(s, str) for s in v),
         f"{where} must be a list of strings", error)
    return v


def decode_json(data: bytes, error: type[Exception] = ValueError, lines: bool = True):
    """UTF-8 JSON bytes -> value; a clear ``error`` naming what is wrong and where."""
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise error(f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        where = f"line {e.lineno} column {e.colno}" if lines else f"column {e.colno}"
        raise error(f"not JSON ({e.msg} at {where})") from None
