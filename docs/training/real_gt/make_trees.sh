#!/bin/bash
# The [real-gt] training tree of [model-v3]: labelled pairs made by `emr synth from-real` from the
# real KITTI raw sequences of the shared data (never from the frames the model card evaluates on:
# samples/ KITTI scene flow 000000/000046 and odometry 00/01). The tree is written outside the
# repository and rebuilt byte for byte by this script on any machine (fixed seed and frame list);
# a stopped run resumes where it was.
# Usage: docs/training/real_gt/make_trees.sh [SHARED_DATA] [OUT]
#   SHARED_DATA: the shared data folder (default ../shared/data beside the checkout)
#   OUT: where the tree goes (default /work/data/real_gt); SIZE, JOBS override 640x192 and 2.
# Train on it with: emr train --data OUT/kitti_raw_2011_09_26 --stage 0 ... (or --sup-mix W).
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
DATA=$(realpath "${1:-../shared/data}"); OUT=${2:-/work/data/real_gt}; SIZE=${SIZE:-640x192}; JOBS=${JOBS:-2}
SEQ=$DATA/real_sequences
mkdir -p "$OUT"
# 268 frames of (probably) drive 0095 and 91 frames of an unknown drive, both 2011_09_26 left
# colour, 1242x375 (one calibration): 359 frames, three pairs each, each pair with its own camera
# motion, movers and photometric change.
LIST=$OUT/kitti_raw_2011_09_26_frames.txt
ls "$SEQ"/kitti_raw_2011_09_26_drive_0095_probably/image_02/*.jpg "$SEQ"/kitti_raw_2011_09_26_unknown_drive/image_02/*.jpg \
  > "$LIST"
emr synth from-real --images "$LIST" --calib emr_infer/assets/raw_calib/calib_cam_to_cam_2011_09_26.txt \
  --out "$OUT/kitti_raw_2011_09_26" --pairs 1077 --seed 101 --size "$SIZE" --jobs "$JOBS"
du -sh "$OUT/kitti_raw_2011_09_26"
