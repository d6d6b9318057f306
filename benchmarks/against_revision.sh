#!/usr/bin/env bash
# The whole training loop, this checkout against a git revision, in one command: one
# `train_throughput.py --one` process per core side by side, then with the cores swapped,
# PAIRS times; prints ms per iteration. Read the ratio within a pair.
#   benchmarks/against_revision.sh REV PAIRS quick ce-rmr 128 5 100 [FIELD=VALUE ...]
# Needs cores 0 and 1. REV is checked out in a temporary git worktree.
# CHECKOUT_XLA_FLAGS, if set, is the checkout's XLA_FLAGS (REV keeps the caller's): with
# REV=HEAD that times XLA options on the same code, e.g.
#   CHECKOUT_XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type= benchmarks/against_revision.sh HEAD 2 quick ce-rmr 128 5 100
set -euo pipefail
rev=$1; pairs=$2; shift 2; args=("$@")
root=$(cd "$(dirname "$0")/.." && pwd)
old=$(mktemp -d); trap 'git -C "$root" worktree remove --force "$old"' EXIT
git -C "$root" worktree add --detach -q "$old" "$rev"
one() {  # label, source tree, core[, XLA_FLAGS]
  XLA_FLAGS=${4-${XLA_FLAGS-}} PYTHONPATH=$2 taskset -c "$3" python "$root/benchmarks/train_throughput.py" --one "${args[@]}" \
    | tail -1 | python -c "import json, sys; print(sys.argv[1], 'core', sys.argv[2] + ':',
      round(json.load(sys.stdin)['ms_per_iter'], 1), 'ms per iteration')" "$1" "$3"
}
for ((p = 0; p < pairs; p++)); do
  one "$rev" "$old" 0 & one checkout "$root" 1 ${CHECKOUT_XLA_FLAGS+"$CHECKOUT_XLA_FLAGS"} & wait
  one "$rev" "$old" 1 & one checkout "$root" 0 ${CHECKOUT_XLA_FLAGS+"$CHECKOUT_XLA_FLAGS"} & wait
done
