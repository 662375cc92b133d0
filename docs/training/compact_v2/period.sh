#!/bin/bash
# One working period of the compact_v2 run (MODEL.md, "compact_v2"): resume the run from the
# packed checkpoint kept here (or start it), train for LIMIT, export N = 12, score it with
# `emr card`, and refresh the records of this folder. Commit the folder afterwards.
# Usage: period.sh LIMIT NAME     e.g. period.sh 100m p1
# Environment: DATA (default /work/data/v2), RUN (/work/runs/compact_v2), CARD_TREE
# (/work/data/card_tree), THREADS (2), INIT (weights of a fresh start).
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
LIMIT=${1:?usage: period.sh LIMIT NAME}; NAME=${2:?usage: period.sh LIMIT NAME}
DOC=docs/training/compact_v2
DATA=${DATA:-/work/data/v2}; RUN=${RUN:-/work/runs/compact_v2}
CARD_TREE=${CARD_TREE:-/work/data/card_tree}; THREADS=${THREADS:-2}
export OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS

$DOC/data.sh "$DATA"
[ -f "$CARD_TREE/training/image_2/000000_10.png" ] || \
  emr synth scene-flow --out "$CARD_TREE" --seed 900000 --count 50 --size 1242x375 --jobs "$(nproc)"

# A fresh machine: put the packed checkpoint and the log kept here into the run folder.
if [ ! -f "$RUN/last.pt" ] && [ -f "$DOC/last.pt" ]; then
  mkdir -p "$RUN"
  cp "$DOC/last.pt" "$RUN/last.pt"
  gzip -dc "$DOC/train_log.jsonl.gz" > "$RUN/train_log.jsonl"
fi
if [ -f "$RUN/last.pt" ]; then
  emr train --out "$RUN" --resume --time-limit "$LIMIT" --pack-to "$DOC/last.pt" --quiet
else
  emr train --config compact --data "$DATA/merged" --split "$DATA/merged/kitti_train.txt" \
    --stage 0 --epochs 200 --batch-size 2 --iters 6 --workers 0 --seed 0 \
    --log-every 5 --checkpoint-every 50 ${INIT:+--init "$INIT"} \
    --time-limit "$LIMIT" --pack-to "$DOC/last.pt" --out "$RUN" --quiet
fi
gzip -9nc "$RUN/train_log.jsonl" > "$DOC/train_log.jsonl.gz"
emr export --checkpoint "$RUN/final.pt" --iters 12 --size 400x120 -o "$RUN/$NAME.onnx"
emr card --model "$RUN/$NAME.onnx" --synthetic-tree "$CARD_TREE" --json "$DOC/card_$NAME.json" \
  --markdown "$DOC/card_$NAME.md"
emr curves docs/training/warm_start/B1_train_log.jsonl "$DOC/train_log.jsonl.gz" -o "$DOC/curves.png" \
  --terms loss,sup_flow,sup_disp,sup_twist_t,sup_ego_t,sup_rigidity --size 800x450
