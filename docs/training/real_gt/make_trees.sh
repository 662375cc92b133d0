#!/bin/bash
# The [real-gt] trees of [model-v3]: labelled pairs made by `emr synth from-real` from the real
# KITTI raw sequences of the shared data (never from the frames the model card evaluates on:
# samples/ KITTI scene flow 000000/000046 and odometry 00/01). Two trees:
#   train_kitti_raw_0095      804 pairs of the 268 frames of (probably) drive 0095, for training;
#   heldout_kitti_raw_unknown  91 pairs of the 91 frames of an unknown drive: the card's held-out
#                             from-real set, never trained on.
# Both 2011_09_26 left colour, 1242x375 (one calibration), written at 640x192 outside the
# repository and rebuilt byte for byte by this script on any machine (fixed seeds); a stopped
# run resumes where it was.
# Usage: docs/training/real_gt/make_trees.sh [SHARED_DATA] [OUT]
#   SHARED_DATA: the shared data folder (default ../shared/data beside the checkout)
#   OUT: where the trees go (default /work/data/real_gt); SIZE, JOBS override 640x192 and 2.
# Train with: emr train --data OUT/train_kitti_raw_0095 --stage 0 ... (or --sup-mix W).
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
DATA=$(realpath "${1:-../shared/data}"); OUT=${2:-/work/data/real_gt}; SIZE=${SIZE:-640x192}; JOBS=${JOBS:-2}
SEQ=$DATA/real_sequences
CALIB=emr_infer/assets/raw_calib/calib_cam_to_cam_2011_09_26.txt
make_tree() {  # name, frames folder, pairs, seed
  emr synth from-real --images "$2" --calib "$CALIB" --out "$OUT/$1" --pairs "$3" --seed "$4" \
    --size "$SIZE" --jobs "$JOBS"
}
make_tree train_kitti_raw_0095 "$SEQ/kitti_raw_2011_09_26_drive_0095_probably/image_02" 804 101
make_tree heldout_kitti_raw_unknown "$SEQ/kitti_raw_2011_09_26_unknown_drive/image_02" 91 201
du -sh "$OUT"/*
