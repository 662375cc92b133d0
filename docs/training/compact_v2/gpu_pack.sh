#!/bin/bash
# Packs the real training frames for a GPU burst (gpu_burst.sh): the folders of real_frames.py
# (DATA/real, written by data.sh when missing) as JPEGs (quality 90) under
# .gpu/real with the same intrinsics.txt, because ../shared does not travel and the device takes
# at most 64 MiB of tracked files plus carried folders. Prints the total it would carry.
# Usage: gpu_pack.sh            then:  run(command="OUT=$OUT docs/training/compact_v2/gpu_burst.sh 8m",
#                                          carry=[".gpu"])
# Environment: DATA (/work/data/v2), SHARED (data.sh's).
set -euo pipefail
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
DOC=docs/training/compact_v2
DATA=${DATA:-/work/data/v2}
$DOC/data.sh "$DATA"
rm -rf .gpu/real.partial && mkdir -p .gpu/real.partial
python3 - "$DATA/real" .gpu/real.partial <<'PY'
import sys
from pathlib import Path
import cv2
source, target = Path(sys.argv[1]), Path(sys.argv[2])
lines = (source / "intrinsics.txt").read_text().splitlines()
for line in lines:
    folder = line.split()[0]
    (target / folder).mkdir()
    for png in sorted((source / folder).glob("*.png")):
        image = cv2.imread(str(png), cv2.IMREAD_COLOR)
        cv2.imwrite(str(target / folder / (png.stem + ".jpg")), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
(target / "intrinsics.txt").write_text("\n".join(lines) + "\n")
PY
rm -rf .gpu/real && mv .gpu/real.partial .gpu/real
tracked=$(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1)
carried=$(du -sb .gpu | cut -f1)
echo "gpu_pack: $(find .gpu/real -name '*.jpg' | wc -l) frames; tracked $((tracked / 1048576)) MiB +" \
  "carried $((carried / 1048576)) MiB = $(((tracked + carried) / 1048576)) MiB of 64"
[ $((tracked + carried)) -lt $((64 * 1048576)) ] || { echo "gpu_pack: over the device's 64 MiB" >&2; exit 1; }
