#!/usr/bin/env bash
# The paper's language ablation on NetHack: the full dynamics model against no-msg (--drop message) and
# no-msg,stats (--drop message,status): same games, same steps, each with SEEDS seeds; then the held-out
# table (pipelines/nethack-ablation.py: cell, map-row, message-row, status-row and changed-cell accuracy,
# each beside copying the last frame; mean and spread over seeds).
#   bash pipelines/nethack-ablation.sh [-- EXTRA PRETRAIN OPTIONS]
# Env: LDD_DATA_ROOT (data/), RUNS (runs/nethack-ablation), GAMES (12, recorded with NLE), MAX_STEPS (1000
# per game), STEPS (pretrain's default), SEEDS ("0 1 2"). Re-runnable: finished runs are kept.
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs/nethack-ablation}; GAMES=${GAMES:-12}; SEEDS=${SEEDS:-0 1 2}
[ "${1:-}" = "--" ] && shift
REC="$ROOT/recordings/nethack-ablation-$GAMES"
DS="$ROOT/nethack-ablation-$GAMES"
[ -f "$REC/.done" ] || { ldd-data record nethack --episodes "$GAMES" --max-steps "${MAX_STEPS:-1000}" \
  --out "$REC"; touch "$REC/.done"; }
[ -f "$DS/manifest.json" ] || ldd-data ingest ttyrec "$REC" --out "$DS"
data_only_done
for seed in $SEEDS; do
  for drop in "" message message,status; do
    name=full; [ -n "$drop" ] && name="no-${drop//,/-}"
    run="$RUNS/$name-seed$seed"
    [ -f "$run/result.json" ] && continue
    ldd-train pretrain --dataset "$DS" --out "$run" --seed "$seed" ${STEPS:+--steps "$STEPS"} --no-progress \
      ${drop:+--drop "$drop"} "$@" $(resume_if_started "$run") > /dev/null
  done
done
python "$LDD_REPO/pipelines/nethack-ablation.py" "$RUNS"
