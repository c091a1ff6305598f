"""``ldd-data label --stop-after N``: the progress bar's total is the steps of the shards this run
labels, not of every shard still to do (the bar ended short of its total before)."""
from __future__ import annotations

import moves
import pytest
from test_labels import TruthLabeller

import ldd_data
import ldd_data.label
from ldd_data.label import label_dataset


class Bar:
    """Stands in for tqdm to read what the labelling run told its bar."""
    made: list = []

    def __init__(self, total=None, disable=False, **kw):
        self.total, self.n = total, 0
        Bar.made.append(self)

    def update(self, n):
        self.n += n

    def close(self):
        pass


@pytest.mark.parametrize("stop_after", [2, 0, None])
def test_the_bar_totals_the_shards_this_run_labels(tmp_path, monkeypatch, stop_after):
    path, truth = moves.make(tmp_path / "ds", 24, length=10, seed=3, logged=False, shard_bytes=3000)
    shards = ldd_data.open(path).shards
    assert len(shards) > 3
    monkeypatch.setattr(ldd_data.label, "tqdm", Bar)
    Bar.made = []
    out = label_dataset(path, "truth", TruthLabeller(truth), progress=True, stop_after=stop_after)
    labelled = shards if stop_after is None else shards[:stop_after]
    assert out["committed_now"] == len(labelled)
    (bar,) = Bar.made
    assert bar.total == bar.n == sum(int(s["steps"]) for s in labelled)
    if stop_after:   # a second run: the bar counts only what is left
        Bar.made = []
        label_dataset(path, "truth", TruthLabeller(truth), progress=True)
        assert Bar.made[0].total == Bar.made[0].n == sum(int(s["steps"]) for s in shards[stop_after:])
