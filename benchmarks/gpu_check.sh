#!/usr/bin/env bash
# One-GPU check, within 8 minutes: install hfojax with CUDA JAX, then run the
# environment and training-loop throughput benchmarks and a short slice of the
# paper preset; figures go to $OUT (or ./gpu_results) as JSON.
#   bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-gpu_results}"
mkdir -p "$OUT"
# Use the machine's own CUDA JAX (with flax, optax, chex) where it has one: GPU
# machines are often offline. Otherwise install one into a venv.
if python3 -c "import jax, flax, optax, chex; assert jax.devices('gpu')" 2>/dev/null; then
    export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
else
    python3 -m venv .venv-gpu
    . .venv-gpu/bin/activate
    pip install --quiet -e . "jax[cuda12]"
fi
python -c "import jax; print(jax.devices())" | tee "$OUT/devices.txt"
timeout 150 python benchmarks/env_throughput.py --batches 1024 16384 65536 262144 \
    --numpy-steps 5000 --json "$OUT/env_throughput.json" | tee "$OUT/env_throughput.txt"
timeout 200 python benchmarks/train_throughput.py --quick-envs 1024 16384 --seeds 1 15 \
    --paper-envs 64 1024 --iters 20 --json "$OUT/train_throughput.json" \
    | tee "$OUT/train_throughput.txt"
timeout 90 python benchmarks/learn_throughput.py --batches 32 256 --updates 50 --repeats 2 \
    --skip-torch --json "$OUT/learn_throughput.json" | tee "$OUT/learn_throughput.txt"
