#!/usr/bin/env bash
# Touchdown: routes + street graph + segmentation maps -> pretrain (next segmentation window,
# with captions; DROP=caption gives the paper's no-desc ablation).
#   bash pipelines/touchdown.sh ROUTES.json... (train/dev/test.json of the Touchdown repository)
# Env: GRAPH (../shared/data/touchdown), SEGMENTATION (maj_ds_a10.npz, required: the dynamics target),
#      LDD_DATA_ROOT, RUNS, STEPS (3000), DROP
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; STEPS=${STEPS:-3000}; DROP=${DROP:-}
GRAPH=${GRAPH:-$LDD_REPO/../shared/data/touchdown}
: "${SEGMENTATION:?set SEGMENTATION to the segmentation maps (maj_ds_a10.npz): the model predicts the next window of them}"
[ $# -gt 0 ] || { echo "usage: bash pipelines/touchdown.sh ROUTES.json..." >&2; exit 2; }
ldd-data ingest touchdown "$@" --graph "$GRAPH" --segmentation "$SEGMENTATION" --out "$ROOT/touchdown"
data_only_done
ldd-train pretrain --dataset touchdown --target segmentation --out "$RUNS/pretrain-touchdown${DROP:+-no-$DROP}" \
  --steps "$STEPS" --batch-size 16 --seq-len 8 --lr 1e-3 ${DROP:+--drop "$DROP"} $(resume_if_started "$RUNS/pretrain-touchdown${DROP:+-no-$DROP}")
