#!/usr/bin/env bash
# The paper's `inverse` baseline (section 4.2): train a base agent, record its rollouts with actions, fit
# the inverse-dynamics model on them, label the action-free expert demonstrations with it, clone the
# labelled demonstrations (behavioural cloning), then fine-tune the clone with RL. Held-out scores: the
# inverse model's accuracy on the base agent's held-out rollouts (RUNS/.../idm/eval.json), the clone's
# win rate (bc/eval.json), and RL from the clone (rl/eval.csv). Re-running resumes every step (ingest
# skips episodes, label skips labelled shards, idm/bc/rl continue from their checkpoints).
# Env: LDD_DATA_ROOT (data/), RUNS (runs/), ENV (messenger-stage1), BASE_FRAMES (100000), ROLLOUTS (2000),
#      DEMOS (10000), IDM_STEPS (2000), BC_STEPS (2000), FRAMES (300000), SEED (0), ALGO (ppo), DEVICE (cpu),
#      MODEL_ARGS (space-separated KEY=VALUE encoder settings of the base agent, the inverse model and the
#      clone; default: the encoders' own), EVAL_EPISODES (200: held-out games of each win-rate evaluation)
# Smallest end-to-end run (every step, a few minutes of CPU; no test runs it, it is not seconds-long):
#   ENV=two-exits-v0 BASE_FRAMES=2000 ROLLOUTS=40 DEMOS=40 IDM_STEPS=20 BC_STEPS=20 FRAMES=2000 \
#   EVAL_EPISODES=20 MODEL_ARGS="hidden=32 channels=16" RUNS=/tmp/runs LDD_DATA_ROOT=/tmp/data pipelines/inverse.sh
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; ENV=${ENV:-messenger-stage1}; BASE_FRAMES=${BASE_FRAMES:-100000}; ROLLOUTS=${ROLLOUTS:-2000}
DEMOS=${DEMOS:-10000}; IDM_STEPS=${IDM_STEPS:-2000}; BC_STEPS=${BC_STEPS:-2000}; FRAMES=${FRAMES:-300000}
SEED=${SEED:-0}; ALGO=${ALGO:-ppo}; DEVICE=${DEVICE:-cpu}; EVAL_EPISODES=${EVAL_EPISODES:-200}
MARGS=(); for kv in ${MODEL_ARGS:-}; do MARGS+=(--model-args "$kv"); done
OUT="$RUNS/inverse-$ENV-s$SEED"
DEMO_DS="$ROOT/$ENV-expert-$DEMOS"            # the action-free demonstrations (the paper's setting)
ROLL_DS="$ROOT/$ENV-base-rollouts-$ROLLOUTS"  # the base agent's play, actions logged

resume_run() {  # RUN_DIR: --resume where a run was started (ldd-train refuses --resume of nothing)
  if [ -e "$1/checkpoints/last" ]; then echo --resume; fi
}

# 1. a base agent (tabula rasa RL), exported as policy.pt2
ldd-train rl --env "$ENV" --method rl --algo "$ALGO" --frames "$BASE_FRAMES" --seed "$SEED" --device "$DEVICE" \
  --eval-episodes "$EVAL_EPISODES" ${MARGS[@]+"${MARGS[@]}"} --out "$OUT/base" $(resume_run "$OUT/base")
# 2. its rollouts with actions (train and held-out games), and the action-free expert demonstrations
ldd-data ingest rollouts --env "$ENV" --policy "$OUT/base/policy.pt2" --episodes "$ROLLOUTS" --with-actions \
  --seed "$SEED" --out "$ROLL_DS"
ldd-data ingest rollouts --env "$ENV" --policy expert --episodes "$DEMOS" --workers 2 --out "$DEMO_DS"
data_only_done
# 3. the inverse model on the base agent's rollouts, then the demonstrations labelled with it
ldd-train idm --dataset "$ROLL_DS" --out "$OUT/idm" --steps "$IDM_STEPS" --device "$DEVICE" \
  ${MARGS[@]+"${MARGS[@]}"} $(resume_run "$OUT/idm")
ldd-data label "$DEMO_DS" --model "$OUT/idm" --name "idm-$ENV-s$SEED"
# 4. behavioural cloning of the labelled demonstrations, scored in the environment
ldd-train bc --dataset "$DEMO_DS" --labels "idm-$ENV-s$SEED" --env "$ENV" --steps "$BC_STEPS" --device "$DEVICE" \
  --env-episodes "$EVAL_EPISODES" ${MARGS[@]+"${MARGS[@]}"} --out "$OUT/bc" $(resume_run "$OUT/bc")
# 5. RL fine-tuning from the clone
ldd-train rl --env "$ENV" --method rl --init "$OUT/bc/agent.pt" --algo "$ALGO" --frames "$FRAMES" --seed "$SEED" \
  --device "$DEVICE" --eval-episodes "$EVAL_EPISODES" --out "$OUT/rl" $(resume_run "$OUT/rl")
cat "$OUT/idm/result.json" "$OUT/bc/eval.json"
