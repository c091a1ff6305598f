#!/usr/bin/env bash
# Messenger stage 1: expert and random-policy rollouts -> pretrain on the expert ones -> held-out
# score; then the expert vs random comparison.
# Env: LDD_DATA_ROOT (data/ of the repository), RUNS (runs/), EPISODES (2000), STEPS (3000)
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; EPISODES=${EPISODES:-2000}; STEPS=${STEPS:-3000}
ldd-data ingest rollouts --env messenger-stage1 --policy expert --episodes "$EPISODES" --workers 2 --out "$ROOT/messenger-expert"
ldd-data ingest rollouts --env messenger-stage1 --policy random --episodes "$EPISODES" --workers 2 --out "$ROOT/messenger-random"
data_only_done
ldd-train pretrain --dataset messenger --out "$RUNS/pretrain-messenger" --steps "$STEPS" --batch-size 24 --seq-len 8 --lr 1e-3 $(resume_if_started "$RUNS/pretrain-messenger")
python "$LDD_REPO"/pipelines/expert_vs_random.py --envs messenger-stage1 --episodes "$EPISODES" --steps "$STEPS" --out "$RUNS/expert-vs-random"
