#!/bin/bash
# The [fast-infer] benchmark: the same weights exported before and after the merged Dense-SE3
# pass, timed side by side in one run on this machine (nodes, file size, start-up, latency
# against torch eager, session settings, and emr infer end to end on a folder).
# Usage: docs/perf/fast_infer.sh CHECKPOINT BEFORE_COMMIT [OUT]     (run with nothing else on the cores)
# BEFORE_COMMIT: a commit whose export is "before" (e.g. 3a60177, the last one with the tile loop
# in every export). OUT (default /tmp/emr_fast_infer) receives both exports, the JSON rows and
# the tables.
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
CKPT=${1:?usage: fast_infer.sh CHECKPOINT BEFORE_COMMIT [OUT]}; BEFORE=${2:?usage: fast_infer.sh CHECKPOINT BEFORE_COMMIT [OUT]}
OUT=${3:-/tmp/emr_fast_infer}; THREADS=${THREADS:-2}
mkdir -p "$OUT"
export OMP_NUM_THREADS=$THREADS
OLD_TREE=$OUT/before_tree
[ -d "$OLD_TREE" ] || git worktree add --detach "$OLD_TREE" "$BEFORE" >/dev/null
node_count() { python -c "import onnx,sys; print(len(onnx.load(sys.argv[1], load_external_data=False).graph.node))" "$1"; }
for side in before after; do
  onnx_file=$OUT/$side.onnx
  if [ ! -f "$onnx_file" ]; then
    start=$(date +%s.%N)
    if [ "$side" = before ]; then
      (cd "$OLD_TREE" && PYTHONPATH="$OLD_TREE" python -m emr_infer.cli export --checkpoint "$CKPT" --iters 12 \
        --size 400x120 -o "$onnx_file" >/dev/null)
    else
      emr export --checkpoint "$CKPT" --iters 12 --size 400x120 -o "$onnx_file" >/dev/null
    fi
    echo "$side export: $(python -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$start" "$(date +%s.%N)") s" | tee -a "$OUT/summary.txt"
  fi
  echo "$side: $(node_count "$onnx_file") nodes, $(du -k "$onnx_file" | cut -f1) KiB" | tee -a "$OUT/summary.txt"
done
emr bench --model "$OUT/before.onnx" --torch-checkpoint "$CKPT" --threads "$THREADS" --runs 10 \
  --json "$OUT/bench_before.json" | tee "$OUT/bench_before.txt"
emr bench --model "$OUT/after.onnx" --torch-checkpoint "$CKPT" --threads "$THREADS" --runs 10 \
  --session default --session mode=parallel --session mem_pattern=0,arena=0 --session opt=extended \
  --folder samples/kitti/odometry/sequences/01/image_0 --pairs 9 --prefetch 0,2 \
  --json "$OUT/bench_after.json" | tee "$OUT/bench_after.txt"
# The README's first command, from an empty graph cache and again from the saved graph.
PAIR="samples/kitti/scene_flow_2015/training/image_2/000000_10.png samples/kitti/scene_flow_2015/training/image_2/000000_11.png"
for model in before after; do
  cache=$(mktemp -d)
  for run in cold cached; do
    rm -rf "$OUT/infer_$model"
    start=$(date +%s.%N)
    # shellcheck disable=SC2086  # two frame paths
    EMR_CACHE_DIR=$cache emr infer $PAIR --model "$OUT/$model.onnx" --format npz,kitti,png -o "$OUT/infer_$model" >/dev/null
    echo "emr infer, $model, $run graph cache: $(python -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.2f}')" "$start" "$(date +%s.%N)") s" | tee -a "$OUT/summary.txt"
  done
  rm -rf "$cache"
done
git worktree remove --force "$OLD_TREE"
