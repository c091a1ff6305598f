# Shared by the pipeline scripts (sourced). LDD_REPO: the repository, so that a recipe runs from any
# directory; ROOT: where datasets go, the registry's data root ($LDD_DATA_ROOT, default $LDD_REPO/data,
# as ldd_train/registry.py); STAGE=data stops a recipe once its datasets are made (`pretrain --make`).
LDD_REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
ROOT=${LDD_DATA_ROOT:-$LDD_REPO/data}
export LDD_DATA_ROOT=$ROOT  # the names a recipe passes to --dataset resolve under the same root
STAGE=${STAGE:-all}

# `ldd-train pretrain --resume` refuses a run folder that does not exist (a mistyped --out must not
# silently start over), so a re-runnable recipe asks for --resume only where a run was started.
resume_if_started() {  # RUN_DIR
  if [ -e "$1/config.json" ]; then echo --resume; fi
}

data_only_done() {  # after a recipe's ingest steps: with STAGE=data, stop there
  if [ "$STAGE" = data ]; then echo "datasets made under $ROOT (STAGE=data: no training)"; exit 0; fi
}
