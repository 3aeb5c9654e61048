#!/usr/bin/env bash
# didi's speed on one machine, what a GPU check runs (sized for under 5 minutes on one GPU):
# prior and skills training steps/s at didi's default shapes and the authors', in one
# process and data-parallel over every visible GPU, in one process at float32 and bf16 and
# with torch.compile at the authors' shapes; Skills.act latency at batch 1 and 64; the
# Diffuser planner against act. Every number is wall clock.
#
#   benchmarks/gpu.sh                 # on the GPUs (CUDA build of torch)
#   benchmarks/gpu.sh --cpu           # shrunk for a CPU: few steps, batches / 4, 2 gloo ranks
#   benchmarks/gpu.sh --out DIR       # keep the JSON lines in DIR/bench.jsonl
#
# PYTHON picks the interpreter (default: python, the active venv's).
set -euo pipefail

mode=gpu
keep=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --cpu) mode=cpu ;;
    --out) keep="$2"; shift ;;
    -h | --help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "gpu.sh: unknown argument $1 (use --cpu, --out DIR)" >&2; exit 2 ;;
  esac
  shift
done

cd "$(dirname "$0")/.."
py=${PYTHON:-python}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
lines="$work/bench.jsonl"
began=$SECONDS

section() { printf '\n== %s\n' "$*"; }

section "device"
if command -v nvidia-smi >/dev/null 2>&1; then
  nvidia-smi --query-gpu=index,name,memory.total,driver_version --format=csv,noheader || true
else
  echo "nvidia-smi: not found"
fi
"$py" - <<'EOF'
import os, platform, torch
print(f"torch {torch.__version__} (CUDA build: {torch.version.cuda or 'none'}), "
      f"{torch.cuda.device_count()} CUDA device(s) visible, "
      f"{len(os.sched_getaffinity(0))} CPU cores ({platform.machine()}), "
      f"load average {os.getloadavg()[0]:.2f}")
EOF
gpus=$("$py" -c 'import torch; print(torch.cuda.device_count())')

if [[ $mode == gpu ]]; then
  if [[ $gpus -lt 1 ]]; then
    echo "gpu.sh: no CUDA device visible; run benchmarks/gpu.sh --cpu" >&2
    exit 2
  fi
  device=cuda
  ranks=$gpus
  train=(--steps 200 --warmup 20)
  precisions=(fp32 bf16)
  act=(--calls 300 --warmup 50)
  plan=(--act-calls 300 --plan-calls 10)
else
  device=cpu
  ranks=2 # gloo; one torch thread each, like the single process
  train=(--steps 10 --warmup 3 --batch-scale 0.25 --bank-states 128)
  precisions=(fp32) # bf16 on a CPU without bf16 units only runs slower
  act=(--calls 50 --warmup 5)
  plan=(--act-calls 50 --plan-calls 2 --plans 16 --steps 10)
fi

# everything is shown and kept; the summary reads the JSON lines back
section "training, one process ($device, 1 torch thread, ${precisions[*]})"
"$py" benchmarks/train_speed.py --device "$device" "${train[@]}" --precision "${precisions[@]}" \
  | tee -a "$lines"

if [[ $mode == gpu ]]; then
  # compiling takes a minute or so per objective: the authors' shapes, the default precision
  section "training, torch.compile (authors' shapes, $device)"
  "$py" benchmarks/train_speed.py --device "$device" "${train[@]}" --shapes authors \
    --compile on | tee -a "$lines"
fi

if [[ $ranks -ge 2 ]]; then
  section "training, data-parallel over $ranks processes ($device, 1 torch thread each)"
  # a rank that never joins would hang the others: bounded, so the check still ends
  OMP_NUM_THREADS=1 timeout 240 "$py" -m torch.distributed.run --standalone --nproc_per_node="$ranks" \
    benchmarks/train_speed.py --device "$device" "${train[@]}" | tee -a "$lines"
else
  section "training, data-parallel: skipped (one GPU visible: it would repeat the rows above)"
fi

section "act latency (Skills.act at batch 1 and 64)"
for shapes in default authors; do
  "$py" benchmarks/act_latency.py --device "$device" --shapes "$shapes" --batch 1 64 \
    "${act[@]}" | tee -a "$lines"
done

section "planner ratio (Diffuser planner / act, batch 1)"
for shapes in default authors; do
  "$py" benchmarks/plan_latency.py --device "$device" --shapes "$shapes" "${plan[@]}" \
    | tee -a "$lines"
done

section "summary ($mode form, $((SECONDS - began)) s)"
"$py" benchmarks/train_speed.py --summary "$lines"
if [[ -n $keep ]]; then
  mkdir -p "$keep"
  cp "$lines" "$keep/bench.jsonl"
  echo "JSON lines: $keep/bench.jsonl"
fi
