#!/bin/bash
# The training data of the compact_v2 run, regenerated from fixed seeds (disjoint from the
# card's 900000). `emr synth raw --exact` trees joined into KITTI raw roots, each tree's drives
# linked under dates of its own year so that their names cannot collide:
# - merged (periods 1-5): KITTI look, seed 1000 (year 2001); varied look, seed 2000 (2000);
# - merged2 (period 6): those two and as many again, KITTI look seed 3000 (2002) and varied
#   look seed 4000 (2003);
# - merged3 (period 7 on): those four and 70 drives more, KITTI look seed 5000 (2004) and varied
#   look seed 6000 (2005);
# - merged4 (period 18 on): those six and 80 drives at highway speeds (1.2-3.2 m a frame, 43-115
#   km/h; the others drive at the town speeds 0.3-1.5), KITTI look seed 7000 (2006) and varied
#   look seed 8000 (2007);
# - merged4h (period 19 on): the six and the first 15 drives of each fast tree (30 of 240
#   drives fast, against 80 of 290 in merged4).
# The real frames of real_frames.py go to DATA_DIR/real when SHARED (../shared beside the
# checkout) holds the real sequences (the device's copy has none).
# Usage: data.sh DATA_DIR   (skips what exists; JOBS rendering processes, default all cores:
# the same bytes whatever JOBS is)
set -euo pipefail
D=${1:?usage: data.sh DATA_DIR}
JOBS=${JOBS:-$(nproc)}
mkdir -p "$D"
# tree, seed, drives, look, ego speeds (one line per tree; the roots below join the first 2, 4,
# 6 and 8)
while read -r tree seed drives look speed; do
  [ -f "$D/$tree/kitti_full.txt" ] || emr synth raw --out "$D/$tree" --seed "$seed" --size 400x120 \
    --drives "$drives" --frames 20 --exact --look "$look" --speed "$speed" --jobs "$JOBS" < /dev/null
done <<'TREES'
kitti 1000 30 kitti 0.3,1.5
varied 2000 40 varied 0.3,1.5
kitti2 3000 30 kitti 0.3,1.5
varied2 4000 40 varied 0.3,1.5
kitti3 5000 30 kitti 0.3,1.5
varied3 6000 40 varied 0.3,1.5
kitti4 7000 40 kitti 1.2,3.2
varied4 8000 40 varied 1.2,3.2
TREES
python3 - "$D" <<'PY'
import sys
from pathlib import Path
root = Path(sys.argv[1])
TREES = (("kitti", "2001"), ("varied", "2000"), ("kitti2", "2002"), ("varied2", "2003"),
         ("kitti3", "2004"), ("varied3", "2005"), ("kitti4", "2006"), ("varied4", "2007"))  # each tree's year
# a third element: only that tree's drives 1..N
ROOTS = {"merged": TREES[:2], "merged2": TREES[:4], "merged3": TREES[:6], "merged4": TREES[:8],
         "merged4h": TREES[:6] + tuple(tree + (15,) for tree in TREES[6:8])}
for name, trees in ROOTS.items():
    merged = root / name
    merged.mkdir(exist_ok=True)
    for split in ("kitti_train.txt", "kitti_valid.txt", "kitti_full.txt"):
        lines = []
        for tree, year, *most in trees:
            for line in (root / tree / split).read_text().splitlines():
                drive, frame = line.split()
                if most and int(drive.split("_drive_")[1][:4]) > most[0]:
                    continue
                old_date = drive[:10]
                date = year + old_date[4:]
                new_drive = date + drive[10:]
                (merged / date).mkdir(exist_ok=True)
                calib = merged / date / "calib_cam_to_cam.txt"
                if not calib.exists():
                    calib.symlink_to((root / tree / old_date / "calib_cam_to_cam.txt").resolve())
                link = merged / date / new_drive
                if not link.exists():
                    link.symlink_to((root / tree / old_date / drive).resolve())
                lines.append(f"{new_drive} {frame}")
        (merged / split).write_text("\n".join(lines) + "\n")
    print(f"{merged}: {sum(1 for _ in open(merged / 'kitti_full.txt'))} frames")
PY
SHARED=${SHARED:-$(cd "$(dirname "$0")/../../.." && pwd)/../shared}
# (again when intrinsics.txt is of the older two-column form, without the camera heights)
if { [ ! -f "$D/real/intrinsics.txt" ] || awk 'NF < 3 { found = 1 } END { exit !found }' \
       "$D/real/intrinsics.txt"; } && [ -d "$SHARED/data/real_sequences" ]; then
  python3 "$(dirname "$0")/real_frames.py" "$SHARED/data/real_sequences" "$D/real" --size 400x120
fi
