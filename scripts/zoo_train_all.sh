#!/usr/bin/env bash
# Train the zoo's 9 variants one after another, on one core, resumable: rerun this script after
# a kill or a reboot and every variant continues where its last checkpoint left it.
#   nohup scripts/zoo_train_all.sh > "${BOSA_DATA:-$HOME/.cache/bosa}/zoo-runs/train_all.log" 2>&1 &
# Progress: tail that log, or `bosa zoo status`; curves in zoo-runs/VARIANT/curve.png.
# A variant whose run folder another trainer holds (lock) is skipped, not waited for.
set -uo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
STEPS="${ZOO_STEPS:-1000000}"
CORE="${ZOO_CORE:-1}"
VARIANTS="${ZOO_VARIANTS:-hopper hopper-mass walker2d walker2d-joint hopper-joint walker2d-mass halfcheetah halfcheetah-mass halfcheetah-joint}"
for v in $VARIANTS; do
  echo "=== $(date -Is) $v: $STEPS steps"
  taskset -c "$CORE" bosa zoo train "$v" --steps "$STEPS" --resume || echo "=== $(date -Is) $v: not trained (see above)"
done
echo "=== $(date -Is) all done"
