#!/usr/bin/env bash
# The paper's language ablation on NetHack: the full dynamics model against no-msg (--drop message) and
# no-msg,stats (--drop message,status): same games, same steps, each with SEEDS seeds; then the held-out
# table (cell, map-row, message-row, status-row and changed-cell accuracy, each beside copying the last
# frame; mean and spread over seeds). The stages are pipelines/ablation.py --env nethack (which also runs
# Touchdown's no-desc); this keeps the environment-variable interface.
#   bash pipelines/nethack-ablation.sh [-- EXTRA PRETRAIN OPTIONS]
# Env: LDD_DATA_ROOT (data/), RUNS (runs/nethack-ablation), GAMES (12, recorded with NLE), MAX_STEPS (1000
# per game), STEPS (pretrain's default), SEEDS ("0 1 2"), STAGE=data (datasets only). Re-runnable: finished
# runs are kept.
set -euo pipefail
source "$(dirname "$0")/lib.sh"
[ "${1:-}" = "--" ] && shift
SEEDS=${SEEDS:-0 1 2}
only=(); [ "$STAGE" = data ] && only=(--data-only)
exec python "$LDD_REPO/pipelines/ablation.py" --env nethack --runs "${RUNS:-runs/nethack-ablation}" \
  --games "${GAMES:-12}" --max-steps "${MAX_STEPS:-1000}" --seeds "${SEEDS// /,}" ${STEPS:+--steps "$STEPS"} \
  "${only[@]}" -- "$@"
