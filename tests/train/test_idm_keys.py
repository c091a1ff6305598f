"""The inverse model's ``eval.json`` names NetHack keys per class (``'h'``, ``CR``), other actions by
number."""
import numpy as np
import torch

import ldd_data
from ldd_data import Episode, FieldSpec, TrajectoryWriter
from ldd_data.sources.nethack.screen import NETHACK_TTY_FIELDS
from ldd_train.loops.idm import action_names
from ldd_train.objectives.inverse import confusion, confusion_summary


def test_keypress_classes_are_named(tmp_path):
    with TrajectoryWriter(tmp_path / "tty", fields=NETHACK_TTY_FIELDS) as w:
        w.add_episode(Episode(steps={"tty_chars": np.zeros((2, 24, 80), np.uint8),
                                     "tty_colors": np.zeros((2, 24, 80), np.int8),
                                     "tty_cursor": np.zeros((2, 2), np.uint8), "message": [""] * 2,
                                     "status": [""] * 2}, source="test"))
    with TrajectoryWriter(tmp_path / "grid", fields=[FieldSpec("grid", "uint8", (3, 3))]) as w:
        w.add_episode(Episode(steps={"grid": np.zeros((2, 3, 3), np.uint8)}, source="test"))
    names = action_names(ldd_data.open(tmp_path / "tty"), 128)
    assert names[ord("h")] == "'h'" and names[13] == "CR" and names[27] == "ESC" and len(names) == 128
    assert action_names(ldd_data.open(tmp_path / "grid"), 5) is None
    conf = confusion(torch.tensor([104, 106, 13]), torch.tensor([104, 104, 13]), 128)
    ev = confusion_summary(conf, 104, names)
    assert ev["per_class"]["'h'"] == {"count": 2, "recall": 0.5, "precision": 1.0}
    assert ev["per_class"]["CR"]["recall"] == 1.0 and ev["majority_accuracy"] == 2 / 3
