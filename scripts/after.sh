#!/usr/bin/env bash
# scripts/after.sh RUN_DIR COMMAND...: run COMMAND once RUN_DIR has finished (its result.json), else
# say so and exit 75, so a queue line that copies RUN_DIR's phases (--phases-from) waits its turn.
set -uo pipefail
run="$1"; shift
if [ -f "$run/result.json" ]; then exec "$@"; fi
echo "not yet: $run has not finished: $*"
exit 75  # the queue tries this line again later (scripts/queue.sh)
