#!/usr/bin/env bash
# ALFWorld: expert planner traces (text) -> pretrain the text-only model (next observation's tokens).
#   bash pipelines/alfworld.sh JSON_DIR [TRACES.jsonl]   (ALFWorld's json_2.1.1 and/or recorded traces;
#   record traces with `ldd-data record alfworld --episodes N --out traces.jsonl`, needs ldd[alfworld])
# Env: LDD_DATA_ROOT, RUNS, STEPS (3000)
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; STEPS=${STEPS:-3000}
[ $# -gt 0 ] || { echo "usage: bash pipelines/alfworld.sh JSON_DIR [TRACES.jsonl]" >&2; exit 2; }
ldd-data ingest alfworld "$@" --out "$ROOT/alfworld"
data_only_done
ldd-train pretrain --dataset alfworld --model text --target observation --out "$RUNS/pretrain-alfworld" \
  --steps "$STEPS" --batch-size 16 --seq-len 8 --text-len 64 --lr 1e-3 $(resume_if_started "$RUNS/pretrain-alfworld")
