#!/usr/bin/env bash
# NetHack: ingest ttyrec recordings -> pretrain the dynamics model -> score it on held-out games.
#   bash pipelines/nethack.sh [SRC...]     SRC: public-server or NLE recording directories (e.g. NLD-NAO);
#                                          without SRC, records $GAMES games here with NLE first.
# Env: LDD_DATA_ROOT (data/ of the repository), RUNS (runs/), GAMES (40), STEPS (2000), DROP ("" | message | message,status)
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; STEPS=${STEPS:-2000}; DROP=${DROP:-}
DS="$ROOT/nethack"
if [ $# -eq 0 ]; then
  REC="$ROOT/recordings/nethack"
  [ -f "$REC/.done" ] || { ldd-data record nethack --episodes "${GAMES:-40}" --max-steps 2000 --out "$REC"; touch "$REC/.done"; }
  set -- "$REC"
fi
ldd-data ingest ttyrec "$@" --out "$DS" --workers 2
ldd-data validate "$DS" --no-checksums
data_only_done
RUN="$RUNS/pretrain-nethack${DROP:+-no-${DROP//,/-}}"
# the paper's NetHack model reads 32 frames; predicting only the last 8 keeps the 24x80x256 logits small
ldd-train pretrain --dataset "$DS" --out "$RUN" --steps "$STEPS" --batch-size 16 --seq-len 32 --loss-steps 8 \
  --lr 1e-3 ${DROP:+--drop "$DROP"} $(resume_if_started "$RUN")
python - "$RUN" <<'PY'
import json, sys
r = json.load(open(sys.argv[1] + "/result.json"))["eval"]
print(f"held-out games: cell accuracy {r['cell_acc']:.4f} (copying the last frame: {r['copy_acc']:.4f}), "
      f"changed cells {r['changed_acc']:.4f}")
PY
