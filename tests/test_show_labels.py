"""``ldd-data info`` lists a dataset's label sets and ``ldd-data show --labels NAME`` prints the label
set's pseudo-action and confidence beside the step's stored action."""
import json

import numpy as np
from click.testing import CliRunner

from ldd_data import Episode, TrajectoryWriter
from ldd_data.label import label_dataset
from ldd_data.sources.nethack.screen import NETHACK_TTY_FIELDS
from ldd_envs.commands import main


class Up:
    """Labels every step but an episode's last with the key ``k`` at confidence 0.75."""
    n_actions, identity = 256, {"kind": "rule", "sha256": "ab" * 32, "steps": 12}

    def label(self, ds, start, stop):
        a = np.full(stop - start, ord("k"), np.int64)
        a[-1] = -1
        return a, np.where(a >= 0, 0.75, np.nan).astype(np.float32)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_info_and_show_know_label_sets(tmp_path):
    path = tmp_path / "screens"
    chars = np.full((3, 24, 80), ord(" "), np.uint8)
    with TrajectoryWriter(path, fields=NETHACK_TTY_FIELDS) as w:
        w.add_episode(Episode(steps={"tty_chars": chars, "tty_colors": np.zeros((3, 24, 80), np.int8),
                                     "tty_cursor": np.array([[0, 5]] * 3, np.uint8),
                                     "message": [""] * 3, "status": ["\nDlvl:1"] * 3}, source="test"))
    r = run("info", path)
    assert r.exit_code == 0 and "label sets" not in r.output
    label_dataset(path, "keys", Up())
    made = json.loads((path / "labels" / "keys" / "labels.json").read_text())["created_at"]
    r = run("info", path)
    assert r.exit_code == 0, r.output
    line = r.output.splitlines()[r.output.splitlines().index("label sets:") + 1]
    assert line.split()[:2] == ["keys", "2"] and "model rule abababababab 12 steps" in line
    assert line.endswith(f"made {made}")
    r = run("show", path, "--episode", 0, "--step", 1, "--labels", "keys")
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    at = lines.index("action: None (source: none)")
    assert lines[at + 1] == "pseudo:keys: 107 ('k') (confidence 0.7500)"
    r = run("show", path, "--episode", 0, "--step", 2, "--labels", "keys")
    assert "pseudo:keys: none" in r.output
    assert "pseudo:" not in run("show", path, "--episode", 0, "--step", 1).output
    r = run("show", path, "--episode", 0, "--labels", "other")
    assert r.exit_code != 0 and "no label set 'other' (it has keys" in r.output
