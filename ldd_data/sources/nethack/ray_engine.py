"""The same ttyrec conversion on Ray Data, for corpora that want a cluster (NLD-scale).

Games are the rows of a Ray dataset; each task converts a batch of games into a dataset directory
of its own under ``<out>/_workers/`` (shards written by the workers), and the driver absorbs them
all into ``out`` at the end: one manifest merge for all task directories. Locally, ``ray.init`` starts a
single-node cluster with ``workers`` CPUs; on a cluster, set RAY_ADDRESS and every node must see
``out`` at the same path (a shared file system).
"""
from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any
from collections.abc import Iterator

import numpy as np

from ... import parallel
from ...format.writer import TrajectoryWriter
from .convert import convert_game
from .layout import GameFiles
from .screen import NETHACK_TTY_FIELDS
from .xlogfile import Game


def _to_row(g: GameFiles) -> dict[str, Any]:
    return {"root": str(g.root), "parts": json.dumps([str(p) for p in g.parts]), "layout": g.layout,
            "game": json.dumps(None if g.game is None else {"fields": g.game.fields, "source": g.game.source,
                                                            "line": g.game.line})}


def _from_row(r) -> GameFiles:
    game = json.loads(r["game"])
    return GameFiles(Path(r["root"]), [Path(p) for p in json.loads(r["parts"])], r["layout"],
                     None if game is None else Game(game["fields"], game["source"], game["line"]))


def run_ray(games: list[GameFiles], out: Path, workers: int, split: str, salt: str,
            known: frozenset[str] = frozenset(), codec: str = "blosc",
            steps: str = "record") -> Iterator[dict[str, Any]]:
    import ray  # optional (ldd[ray]): imported only when this engine runs

    if not games:
        return
    started = False
    if not ray.is_initialized():
        ray.init(num_cpus=None if os.environ.get("RAY_ADDRESS") else workers, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
        started = True
    try:
        ctx = ray.data.DataContext.get_current()
        ctx.enable_progress_bars = False
        workdir = str(out / parallel.WORKERS_DIR)

        def convert(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            d = os.path.join(workdir, f"ray-{uuid.uuid4().hex[:12]}")
            entries = []
            with TrajectoryWriter(d, fields=NETHACK_TTY_FIELDS, name=os.path.basename(d), codec=codec) as w:
                for i in range(len(batch["root"])):
                    row = {k: batch[k][i] for k in batch}
                    entries.append(json.dumps(convert_game(w, _from_row(row), split, salt, known, steps)))
            return {"entry": np.array(entries, dtype=object)}

        per_task = max(1, len(games) // (4 * workers))
        ds = ray.data.from_items([_to_row(g) for g in games],
                                 override_num_blocks=max(1, len(games) // per_task))
        results = ds.map_batches(convert, batch_size=per_task, batch_format="numpy", concurrency=workers)
        for row in results.iter_rows():
            yield json.loads(row["entry"])
    finally:
        if started:
            ray.shutdown()
    parallel.recover(out, NETHACK_TTY_FIELDS)
