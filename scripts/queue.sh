#!/usr/bin/env bash
# Work the queue (scripts/queue.txt, or $QUEUE) on one core, resumably. Start both cores so, first thing on a machine:
#   mkdir -p ~/.cache/bosa && for c in 0 1; do nohup scripts/queue.sh $c >> ~/.cache/bosa/queue-core$c.log 2>&1 & done
# (`runs/` is then a link to $BOSA_DATA/runs.)
# A line ends when its command exits; a failed line is logged and the next one starts. A line that
# exits 75 is not ready yet (scripts/after.sh): it is tried again once another line has ended, or
# after 5 minutes when only such lines are left. The queue is read again after each line, so an
# edit to queue.txt takes effect at the next line.
set -uo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
CORE="${1:?usage: scripts/queue.sh CORE}"
QUEUE="${QUEUE:-scripts/queue.txt}"
# Run folders (checkpoints) live beside the datasets, which outlast a fresh checkout of the tree.
data="${BOSA_DATA:-$HOME/.cache/bosa}"
mkdir -p "$data/runs"
[ -e runs ] || ln -s "$data/runs" runs
done_lines=()
deferred=()
while :; do
  next=""
  while IFS= read -r line; do
    [[ -z "$line" || "$line" == \#* ]] && continue
    [[ " ${done_lines[*]-} ${deferred[*]-} " == *" ${line// /_} "* ]] && continue
    next="$line"; break
  done < "$QUEUE"
  if [ -z "$next" ]; then
    [ ${#deferred[@]} -gt 0 ] || break
    sleep 300; deferred=(); continue
  fi
  echo "=== $(date -Is) core $CORE: $next"
  rc=0
  # shellcheck disable=SC2086
  taskset -c "$CORE" $next || rc=$?
  if [ "$rc" -eq 75 ]; then
    deferred+=("${next// /_}")
  else
    [ "$rc" -eq 0 ] || echo "=== $(date -Is) core $CORE: exit $rc from: $next"
    done_lines+=("${next// /_}")
    deferred=()
  fi
done
echo "=== $(date -Is) core $CORE: queue done"
