"""The paper's "expert vs random demonstrations" comparison for the grid games: pretrain the same
dynamics model on expert rollouts and on random-policy rollouts (same number of episodes, same
steps), then score both on held-out expert demonstrations (other seeds, never trained on).

    python pipelines/expert_vs_random.py [--envs rtfm-s1-v0,messenger-stage1] [--episodes 400]
        [--steps 300] [--out runs/expert-vs-random]

Prints a table (held-out cell accuracy, accuracy on the cells that change, and copying the last
frame on the same cells) and, last, one JSON line. Re-running reuses the datasets and finished runs.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ldd_envs.rollouts import ingest_rollouts  # noqa: E402
from ldd_train.config import PretrainConfig  # noqa: E402
from ldd_train.loops.evaluate import evaluate_teacher  # noqa: E402
from ldd_train.loops.pretrain import pretrain  # noqa: E402

HELD_OUT_SEED = 10_000


def dataset(out: Path, env: str, policy: str, episodes: int, seed: int) -> str:
    if not (out / "manifest.json").exists() or not (out / "ingest-report.json").exists():
        ingest_rollouts(env, out, episodes, policy=policy, seed=seed, workers=2, progress=False)
    return str(out)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="rtfm-s1-v0,messenger-stage1")
    p.add_argument("--episodes", type=int, default=400)
    p.add_argument("--held-out", type=int, default=100)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--seq-len", type=int, default=8)
    p.add_argument("--eval-batches", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/expert-vs-random")
    a = p.parse_args(argv)
    out = Path(a.out)
    results: dict = {}
    for env in a.envs.split(","):
        held = dataset(out / env / "data" / "expert-held-out", env, "expert", a.held_out, HELD_OUT_SEED)
        results[env] = {}
        for policy in ("expert", "random"):
            train = dataset(out / env / "data" / f"{policy}-train", env, policy, a.episodes, a.seed)
            run = out / env / f"pretrain-{policy}"
            if not (run / "teacher.pt").exists():
                cfg = PretrainConfig(dataset=train, out=str(run), steps=a.steps, batch_size=a.batch_size,
                                     seq_len=a.seq_len, seed=a.seed, eval_every=0, holdout=0.0, progress=True,
                                     log_every=50, lr=1e-3)
                pretrain(cfg, resume=(run / "config.json").exists())  # continue a started run
            ev = evaluate_teacher(str(run / "teacher.pt"), held, batches=a.eval_batches,
                                  batch_size=a.batch_size, seed=a.seed + 1)
            results[env][policy] = {k: ev[k] for k in
                                    ("cell_acc", "changed_acc", "copy_acc", "cells", "changed")}
    print("\n| environment | trained on | held-out expert cell acc | changed-cell acc "
          "| copy-last-frame acc |")
    print("| --- | --- | --- | --- | --- |")
    for env, by in results.items():
        for policy, r in by.items():
            print(f"| {env} | {policy} ({a.episodes} episodes) | {r['cell_acc']:.4f} "
                  f"| {r['changed_acc']:.4f} | {r['copy_acc']:.4f} |")
    summary = {"steps": a.steps, "episodes": a.episodes, "results": results}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
