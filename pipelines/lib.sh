# Shared by the pipeline scripts (sourced). `ldd-train pretrain --resume` refuses a run folder that
# does not exist (a mistyped --out must not silently start over), so a re-runnable recipe asks for
# --resume only where a run was started.
resume_if_started() {  # RUN_DIR
  if [ -e "$1/config.json" ]; then echo --resume; fi
}
