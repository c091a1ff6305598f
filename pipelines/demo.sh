#!/usr/bin/env bash
# The demo on an embedded default: play a few NetHack games with NLE (random policy), write them
# through the TrajectoryWriter, check the dataset, show one frame, print its statistics, and export
# it as a Hub-ready folder that `datasets` loads. Re-running resumes (written games are skipped).
set -euo pipefail
OUT=${OUT:-demo-out}
EPISODES=${EPISODES:-8}
DS="$OUT/nethack-walk"

echo "== 1. record $EPISODES NetHack episodes (NLE, human monk, walking policy) into $DS"
ldd-data ingest rollouts --env nethack --policy walk --episodes "$EPISODES" --max-steps 300 --out "$DS"
echo "== 2. validate"
ldd-data validate "$DS"
echo "== 3. one frame"
ldd-data show "$DS" --episode 0 --step 20 | head -n 30
echo "== 4. stats"
ldd-data stats "$DS"
echo "== 5. export for the Hub and load it back with datasets"
ldd-data export-hf "$DS" "$OUT/nethack-walk-hf"
python - "$DS" "$OUT/nethack-walk-hf" <<'PY'
import sys, datasets, ldd_data
ds = ldd_data.open(sys.argv[1])
hf = datasets.load_dataset(sys.argv[2], split="train")
print(f"datasets.load_dataset: {hf.num_rows} rows; ldd-data stats: {ds.num_steps} steps")
assert hf.num_rows == ds.num_steps
PY
