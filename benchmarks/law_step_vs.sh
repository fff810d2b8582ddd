#!/usr/bin/env bash
# The law step's time against an earlier commit (issue 11: "within today's time or
# better"): bench_law_step.py run alternately on a worktree of REV and on this checkout,
# N times each (the machine's speed drifts; compare the minimum of the medians).
#   bash benchmarks/law_step_vs.sh 43fafda 3 > docs/figures/bench_law_step_vs.txt
set -euo pipefail
rev=${1:?usage: law_step_vs.sh REV [N]}
n=${2:-3}
here=$(cd "$(dirname "$0")/.." && pwd)
py="$here/.venv/bin/python"
base=$(mktemp -d)/base
git -C "$here" worktree add -q -f "$base" "$rev"
trap 'git -C "$here" worktree remove --force "$base"' EXIT
echo "\$ bash benchmarks/law_step_vs.sh $rev $n   # at $(git -C "$here" rev-parse --short HEAD)"
for i in $(seq 1 "$n"); do
  (cd "$base" && PYTHONPATH="$base" "$py" benchmarks/bench_law_step.py 2>&1 | sed "s/^/$rev $i: /")
  (cd "$here" && "$py" benchmarks/bench_law_step.py 2>&1 | sed "s/^/HEAD $i: /")
done
