#!/usr/bin/env bash
# The GPU checks of the `cuda` build, in one run on a machine with an NVIDIA GPU and driver.
#
# Made by `cargo xtask cuda-bundle`, which puts this file beside binaries.tar.xz. Needs the CUDA 13
# runtime libraries (cuBLAS, cuRAND, cudart): from a CUDA 13 toolkit, or from the NVIDIA wheels of
# a CUDA 13 PyTorch, which this script finds through python3. Writes its figures to $OUT (or
# ./device-check-out): bundle.json, gpu.txt, tests.txt, bench-full.json, bench-small.json, pipeline.txt, nccl.txt, and
# prints a one-line summary of each bench at the end.
#
# One overall deadline bounds the whole run (DEADLINE_S, 360 s by default, so that a lent
# machine's 15 minutes, start included, leave room for a second try): each step runs under
# `timeout -k` capped by what is left of it, and a step with under MIN_STEP_S left is skipped.
set -uo pipefail

started=$(date +%s)
deadline_s=${DEADLINE_S:-360}
min_step_s=${MIN_STEP_S:-15}
# Seconds left of the deadline, less a margin for the summary.
left() { echo $((deadline_s - ($(date +%s) - started) - 10)); }
# `capped N cmd…`: runs cmd under timeout with at most N seconds, and at most what is left;
# exit status 124 when it was cut short, 125 when nothing was left to run it.
capped() {
    local want=$1
    shift
    local have
    have=$(left)
    if ((have < min_step_s)); then
        echo "skipped: only ${have} s left of the ${deadline_s} s deadline" >&2
        return 125
    fi
    timeout -k 5 $((want < have ? want : have)) "$@"
}

here=$(cd "$(dirname "$0")" && pwd)
out=${OUT:-$PWD/device-check-out}
mkdir -p "$out"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

python3 -c 'import sys, tarfile; tarfile.open(sys.argv[1]).extractall(sys.argv[2])' \
    "$here/binaries.tar.xz" "$work" || exit 1
bin=$work/convposecnn

# The runtime libraries: a wheel's nvidia/*/lib folders, then a system toolkit.
libs=$(python3 - <<'EOF' 2>/dev/null
import glob, os
try:
    import nvidia
    roots = list(nvidia.__path__)
except ImportError:
    roots = []
print(":".join(d for r in roots for d in sorted(glob.glob(os.path.join(r, "*", "lib")))))
EOF
)
export LD_LIBRARY_PATH="${libs:+$libs:}/usr/local/cuda/lib64:${LD_LIBRARY_PATH:-}"
unset RUST_BACKTRACE

step() { echo; echo "== $* ($(date +%T), $(left) s left)"; }

step "bundle: the commit and toolkit it was built from"
cat "$work/bundle.json" 2>&1 | tee "$out/bundle.json"

step "GPU"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 | tee "$out/gpu.txt"
if ! ldd "$bin" | tee -a "$out/gpu.txt" | grep -q 'libcublas'; then
    echo "the binary does not link cuBLAS: not a cuda build" | tee -a "$out/gpu.txt"
    exit 1
fi
if ldd "$bin" | grep -q 'not found'; then
    echo "missing libraries (LD_LIBRARY_PATH=$LD_LIBRARY_PATH):" | tee -a "$out/gpu.txt"
    ldd "$bin" | grep 'not found' | tee -a "$out/gpu.txt"
    exit 1
fi

status=0
step "model tests on CUDA (GPU against CPU, overfit on the GPU)"
capped 300 "$work/model-tests" cuda:: --test-threads 1 2>&1 | tee "$out/tests.txt" || status=1

step "bench: full preset, 640x480, training batch 2, on CUDA"
capped 240 "$bin" bench --device cuda --preset full --width 640 --height 480 --batch 2 \
    --train-iters 10 --frames 10 --agg 'markley-norm,wransac(0.2)' --json \
    >"$out/bench-full.json" || status=1
cat "$out/bench-full.json"

step "bench: small preset, 160x128, training batch 2, on CUDA"
capped 120 "$bin" bench --device cuda --preset small --width 160 --height 128 --batch 2 \
    --train-iters 50 --frames 50 --agg 'markley-norm' --json \
    >"$out/bench-small.json" || status=1
cat "$out/bench-small.json"

step "pipeline on CUDA: synth, train 200 steps, eval"
{
    data=$work/data
    capped 60 "$bin" synth --out "$data" --frames 48 --width 160 --height 128 \
        --objects-per-frame 2..3 --seed 3 &&
        capped 180 "$bin" train --data "$data" --out "$work/run" --device cuda --iters 200 \
            --val-every 100 --val-frames 4 --checkpoint-every 100 --seed 5 &&
        capped 120 "$bin" eval --data "$data" --split keyframe --checkpoint "$work/run" \
            --device cuda --max-frames 8 --out "$work/eval" &&
        cat "$work/eval/report.md"
} 2>&1 | tee "$out/pipeline.txt" || status=1

step "NCCL: one-process data-parallel smoke test (--distributed mpi on CUDA)"
# Needs a binary built with `--features nccl` (cli), bundled as convposecnn-nccl, its MPI library,
# and libnccl.so.2 (PyPI's nvidia-nccl wheel, found through python3 as above); skips otherwise.
# One process: MPI starts as a singleton and NCCL runs a communicator of one GPU, which checks
# the unique-id broadcast and the device sum, not a multi-GPU run.
nccl_bin=$work/convposecnn-nccl
nccl_lib=$(python3 -c 'import glob, nvidia, os; print(next(iter(sorted(glob.glob(os.path.join(list(nvidia.__path__)[0], "nccl", "lib")))), ""))' 2>/dev/null)
if [[ ! -x $nccl_bin ]]; then
    echo "skipped: the bundle has no convposecnn-nccl (cuda-bundle builds the cuda variant only)" | tee "$out/nccl.txt"
elif ! { [[ -n $nccl_lib && -e $nccl_lib/libnccl.so.2 ]] || ldconfig -p | grep -q 'libnccl.so.2'; }; then
    echo "skipped: no libnccl.so.2 (pip install nvidia-nccl-cu13)" | tee "$out/nccl.txt"
elif ldd "$nccl_bin" | grep -q 'not found'; then
    echo "skipped: convposecnn-nccl misses libraries:" | tee "$out/nccl.txt"
    ldd "$nccl_bin" | grep 'not found' | tee -a "$out/nccl.txt"
else
    {
        data=${data:-$work/data}
        [[ -d $data ]] || capped 60 "$bin" synth --out "$data" --frames 16 --width 160 \
            --height 128 --objects-per-frame 2..3 --seed 3
        LD_LIBRARY_PATH="${nccl_lib:+$nccl_lib:}$LD_LIBRARY_PATH" capped 120 "$nccl_bin" train \
            --data "$data" --out "$work/nccl-run" --device cuda --distributed mpi --iters 5 \
            --val-every 0 --val-frames 1 --checkpoint-every 5 --seed 5
    } 2>&1 | tee "$out/nccl.txt" || status=1
fi

step "summary"
python3 - "$out" <<'EOF' || true
import json, os, sys
for name in ("bench-full.json", "bench-small.json"):
    path = os.path.join(sys.argv[1], name)
    try:
        b = json.load(open(path))
    except (OSError, ValueError):
        print(f"{name}: no figures")
        continue
    print(f"{b['preset']} @ {b['width']}x{b['height']}: {b['train_it_per_s']:.2f} training it/s "
          f"at batch {b['batch']} (median step {b['train_step_s'] * 1e3:.1f} ms), "
          f"network forward {b['network_forward_s'] * 1e3:.1f} ms")
EOF

step "done: exit status $status"
exit "$status"
