#!/usr/bin/env bash
# The demo on an embedded default, no network: record a few NetHack games with NLE (ttyrec3 +
# xlogfile, like a server would), ingest them with `ldd-data ingest ttyrec`, check the dataset,
# show one frame, print its statistics, export it as a Hub-ready folder that `datasets` loads; then
# pretrain on RTFM expert demonstrations and run LDD (teacher init + distillation) for a few frames.
# Re-running resumes: games already in are skipped.
set -euo pipefail
source "$(dirname "$0")/lib.sh"
OUT=${OUT:-$LDD_REPO/demo-out}  # in the repository, where the registry (pipelines/datasets.toml) finds it
GAMES=${GAMES:-6}
REC="$OUT/recordings"
DS="$OUT/nethack"

if [ ! -f "$REC/.done" ]; then
  echo "== 1. record $GAMES NetHack games (NLE, human monk, walking policy) into $REC"
  rm -rf "$REC"
  ldd-data record nethack --episodes "$GAMES" --max-steps 800 --out "$REC"
  touch "$REC/.done"
else
  echo "== 1. recordings already in $REC"
fi
echo "== 2. ingest them (plus the public-server samples that ship with nle)"
NLE_TESTS=$(python -c 'import nle, pathlib; print(pathlib.Path(nle.__file__).parent / "tests")')
ldd-data ingest ttyrec "$REC" "$NLE_TESTS"/2017-07-28.18_44_17.ttyrec.bz2 "$NLE_TESTS"/2020-10-03.17_27_10.ttyrec.bz2 --out "$DS"
echo "== 3. validate"
ldd-data validate "$DS"
echo "== 4. one frame"
ldd-data show "$DS" --episode 0 --step 300 | head -n 26
echo "== 5. stats"
ldd-data stats "$DS"
echo "== 6. export for the Hub and load it back with datasets"
ldd-data export-hf "$DS" "$OUT/nethack-hf"
python - "$DS" "$OUT/nethack-hf" <<'PY'
import sys, datasets, ldd_data
ds = ldd_data.open(sys.argv[1])
hf = datasets.load_dataset(sys.argv[2], split="train")
print(f"datasets.load_dataset: {hf.num_rows} rows; ldd-data stats: {ds.num_steps} steps")
assert hf.num_rows == ds.num_steps
PY
echo "== 7. expert demonstrations of a grid game: 500 RTFM stage-1 episodes on the test manuals (action-free)"
ldd-data ingest rollouts --env rtfm-s1-v0 --policy expert --episodes 500 --split test --workers 2 --out "$OUT/rtfm-expert"
ldd-data show "$OUT/rtfm-expert" --episode 0 --step 0 | head -n 20
ldd-data stats "$OUT/rtfm-expert" | head -n 12
echo "== 8. pretrain a dynamics model on them (phase 1 of LDD): next grid from the grid, manual, task, inventory"
ldd-train pretrain --dataset "$OUT/rtfm-expert" --out "$OUT/pretrain-rtfm" --steps 150 --batch-size 16 --seq-len 8 \
  --lr 1e-3 --log-every 50 --eval-every 75 $(resume_if_started "$OUT/pretrain-rtfm")
echo "   metrics: $OUT/pretrain-rtfm/metrics.csv (and tb/ for TensorBoard); teacher: $OUT/pretrain-rtfm/teacher.pt"
echo "== 9. and pretrain the NetHack model on the recorded games for a few steps (it reads 8 frames, predicts the next screens)"
ldd-train pretrain --dataset "$DS" --out "$OUT/pretrain-nethack" --steps 20 --batch-size 4 --seq-len 8 --loss-steps 2 \
  --log-every 10 --eval-every 0 --eval-batches 2 $(resume_if_started "$OUT/pretrain-nethack")
echo "== 10. RL with LDD (phase 2): start from that teacher and distil it while learning RTFM stage 1 from reward"
ldd-train rl --env rtfm-s1-v0 --method ldd --teacher "$OUT/pretrain-rtfm" --algo impala --actors 0 --frames 2000 \
  --eval-every 0 --eval-episodes 50 --out "$OUT/rl-rtfm" --resume
echo "   held-out scores: $OUT/rl-rtfm/eval.csv; the trained policy, scored again from its export:"
ldd-train evaluate-policy --policy "$OUT/rl-rtfm/policy.pt2" --env rtfm-s1-v0 --episodes 20
if [ "$OUT" = "$LDD_REPO/demo-out" ]; then
  echo "== done. The registry names now open these datasets (one of the name under data/ wins; --make builds it):"
  echo "   ldd-train pretrain --dataset nethack --out runs/nethack    # $DS"
  echo "   ldd-train pretrain --dataset rtfm --out runs/rtfm          # $OUT/rtfm-expert"
fi
