"""ALFRED trajectories and ALFWorld text-game traces, converted into the ldd trajectory format.

Two inputs share one dataset and one field set (``FIELDS``): ALFRED ``traj_data.json`` files
(``alfred``: one step per high-level PDDL subgoal) and ALFWorld JSON-lines traces (``traces``: one
step per text observation). ``record`` plays the real ALFWorld TextWorld games with the handcoded
expert to produce traces; ``ingest`` discovers files, writes, reports and resumes. docs/alfworld.md
documents the conventions.
"""
from ..report import REPORT
from .fields import FIELDS
from .ingest import ingest_alfworld
from .record import AlfworldUnavailable, record_alfworld

__all__ = ["FIELDS", "REPORT", "AlfworldUnavailable", "ingest_alfworld", "record_alfworld"]
