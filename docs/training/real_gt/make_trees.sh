#!/bin/bash
# The [real-gt] training trees of [model-v3]: labelled pairs made by `emr synth from-real` from the
# real KITTI raw sequences in the shared data (never from the frames the model card evaluates on:
# samples/ KITTI scene flow 000000/000046 and odometry 00/01). The trees are written outside the
# repository and rebuilt byte for byte by this script on any machine (the seeds are fixed).
# Usage: docs/training/real_gt/make_trees.sh [SHARED_DATA] [OUT]
#   SHARED_DATA: the shared data folder (default ../shared/data beside the checkout)
#   OUT: where the trees go (default /work/data/real_gt); SIZE, JOBS override 640x192 and 2.
# Each tree resumes where a stopped run left it.
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
DATA=${1:-../shared/data}; OUT=${2:-/work/data/real_gt}; SIZE=${SIZE:-640x192}; JOBS=${JOBS:-2}
SEQ=$DATA/real_sequences
CALIB=emr_infer/assets/raw_calib/calib_cam_to_cam_2011_09_26.txt
make_tree() {  # name, frames folder, pairs, seed
  emr synth from-real --images "$2" --calib "$CALIB" --out "$OUT/$1" --pairs "$3" --seed "$4" \
    --size "$SIZE" --jobs "$JOBS"
}
# 268 frames of (probably) drive 0095 and 91 frames of an unknown drive, both 2011_09_26 (K known):
# three pairs a frame, each with its own camera motion, movers and photometric change.
make_tree kitti_raw_0095 "$SEQ/kitti_raw_2011_09_26_drive_0095_probably/image_02" 804 101
make_tree kitti_raw_unknown "$SEQ/kitti_raw_2011_09_26_unknown_drive/image_02" 273 102
du -sh "$OUT"/*
