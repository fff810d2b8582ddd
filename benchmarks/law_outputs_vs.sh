#!/usr/bin/env bash
# The law's outputs here against an earlier commit's, on the same inputs
# (benchmarks/law_outputs.py): the largest relative differences.
#   bash benchmarks/law_outputs_vs.sh f02473c
set -euo pipefail
rev=${1:?usage: law_outputs_vs.sh REV}
here=$(cd "$(dirname "$0")/.." && pwd)
py="$here/.venv/bin/python"
tmp=$(mktemp -d)
git -C "$here" worktree add -q -f "$tmp/base" "$rev"
trap 'git -C "$here" worktree remove --force "$tmp/base"' EXIT
(cd "$tmp/base" && PYTHONPATH="$tmp/base" "$py" "$here/benchmarks/law_outputs.py" "$tmp/old.npy")
(cd "$here" && PYTHONPATH="$here" "$py" benchmarks/law_outputs.py "$tmp/new.npy")
"$py" - "$tmp/old.npy" "$tmp/new.npy" "$rev" <<'PY'
import sys
import numpy as np
a, b = np.load(sys.argv[1]), np.load(sys.argv[2])
rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-9)
filt = np.abs(a[:, 4:22] - b[:, 4:22]).max() / np.abs(a[:, 4:22]).max()
print(f"{len(a)} steps, {sys.argv[3]} against here: largest relative difference: rates "
      f"{rel[:, :3].max():.2e}, thrust {rel[:, 3].max():.2e}, filter {filt:.2e} (of its "
      f"largest entry), rho^ and a^ {rel[:, 22:].max():.2e}")
PY
