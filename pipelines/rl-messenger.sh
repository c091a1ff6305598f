#!/usr/bin/env bash
# Messenger stage 1, the paper's comparison at a CPU budget: a teacher pretrained on expert
# demonstrations (action-free), then rl | ldd | ldd-no-init (paper: LDD-init) | ldd-no-distill
# (paper: LDD-distill) | reward, SEEDS seeds each, the same frames, held-out win rate (test games)
# every EVAL_EVERY frames; finally `ldd-train compare --points 3` (IQM [CI] over seeds, at 3 points too).
# Re-running resumes every step (ingest skips episodes, pretrain and rl continue from checkpoints).
# Env: LDD_DATA_ROOT (data/ of the repository), RUNS (runs/), DEMOS (10000), PRETRAIN_STEPS (3000), FRAMES (300000),
#      SEEDS ("0 1 2"), METHODS ("rl ldd ldd-no-init ldd-no-distill reward"), ALGO (ppo, as the paper),
#      ACTORS (2, impala only), EVAL_EVERY (100000), EVAL_EPISODES (400), DEVICE (cpu),
#      PRETRAIN_ARGS, RL_ARGS (more `ldd-train pretrain` / `rl` options, e.g. for a smoke run; none)
set -euo pipefail
source "$(dirname "$0")/lib.sh"
RUNS=${RUNS:-runs}; DEMOS=${DEMOS:-10000}; PRETRAIN_STEPS=${PRETRAIN_STEPS:-3000}
FRAMES=${FRAMES:-300000}; SEEDS=${SEEDS:-"0 1 2"}; METHODS=${METHODS:-"rl ldd ldd-no-init ldd-no-distill reward"}
ALGO=${ALGO:-ppo}; ACTORS=${ACTORS:-2}; EVAL_EVERY=${EVAL_EVERY:-100000}; EVAL_EPISODES=${EVAL_EPISODES:-400}
DEVICE=${DEVICE:-cpu}
DEMO_DS="$ROOT/messenger-expert-$DEMOS"
TEACHER="$RUNS/pretrain-messenger-expert-$DEMOS"
ldd-data ingest rollouts --env messenger-stage1 --policy expert --episodes "$DEMOS" --workers 2 --out "$DEMO_DS"
ldd-train pretrain --dataset "$DEMO_DS" --out "$TEACHER" --steps "$PRETRAIN_STEPS" --batch-size 24 --seq-len 8 \
  --lr 1e-3 $(resume_if_started "$TEACHER") ${PRETRAIN_ARGS:-}
for seed in $SEEDS; do
  for method in $METHODS; do
    ldd-train rl --env messenger-stage1 --method "$method" --teacher "$TEACHER" --algo "$ALGO" --actors "$ACTORS" \
      --frames "$FRAMES" --seed "$seed" --eval-every "$EVAL_EVERY" --eval-episodes "$EVAL_EPISODES" \
      --device "$DEVICE" --out "$RUNS/rl-messenger/$method-s$seed" --resume ${RL_ARGS:-}
  done
done
ldd-train compare "$RUNS/rl-messenger" --points 3 --out "$RUNS/rl-messenger/report"
