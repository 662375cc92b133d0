"""Benchmark of `emr synth from-real` at KITTI size: pairs/s and peak memory per depth source.

Usage: python docs/perf/from_real_bench.py [--pairs 16] [--jobs 2] [--out /tmp/emr_from_real_bench]
(run with nothing else on the cores).

Each row is one whole `emr synth from-real` command in a fresh process, timed from outside
(start-up included), on the four shipped 1241x376 stereo frames of KITTI odometry sequence 00
(`samples/`; a benchmark input, never a training source) with the 2011_10_03 calibration:

- `--depth DIR`: depth maps computed beforehand (SGBM), so the row is the rendering and the
  writing alone;
- `--depth stereo`: OpenCV SGBM on each pair, then the rendering;
- `--depth model`: the bundled model's depth (one onnxruntime thread a process), then the rendering.

The last row is the rendering itself, in process (the issue's target: at least 2 pairs/s on 2
cores): ``jobs`` processes each draw and render pairs with
:func:`emr_infer.synth.real_pair.make_pair` from the same frames and depth maps, nothing written.

Peak memory is the largest resident set of the command's processes (``RUSAGE_CHILDREN``
of a wrapper that runs only that command).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SEQUENCE = ROOT / "samples" / "kitti" / "odometry" / "sequences" / "00"
CALIB = ROOT / "emr_infer" / "assets" / "raw_calib" / "calib_cam_to_cam_2011_10_03.txt"
#: Runs one command and prints its wall seconds and the peak RSS (KiB) of its processes.
WRAPPER = """
import json, resource, subprocess, sys, time
start = time.perf_counter()
code = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode
wall = time.perf_counter() - start
print(json.dumps({"code": code, "wall_s": wall, "peak_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def depth_maps(folder: Path) -> Path:
    """SGBM depth of each left frame as ``<stem>.npy`` (metres), for the rendering-only row."""
    sys.path.insert(0, str(ROOT))
    from emr_infer.cli.infer_cmd import read_camera_file
    from emr_infer.runtime.images import load_image
    from emr_infer.synth.real_depth import stereo_depth

    camera = read_camera_file(CALIB)
    folder.mkdir(parents=True, exist_ok=True)
    for left in sorted((SEQUENCE / "image_2").glob("*.png")):
        right = SEQUENCE / "image_3" / left.name
        np.save(folder / f"{left.stem}.npy", stereo_depth(load_image(left), load_image(right), camera.intrinsics,
                                                          camera.baseline).astype(np.float32))
    return folder


def run_row(name: str, out: Path, pairs: int, jobs: int, extra: list[str]) -> dict[str, object]:
    target = out / name
    shutil.rmtree(target, ignore_errors=True)
    command = [sys.executable, "-m", "emr_infer.cli", "synth", "from-real", "--images", str(SEQUENCE / "image_2"),
               "--calib", str(CALIB), "--out", str(target), "--pairs", str(pairs), "--seed", "0",
               "--jobs", str(jobs), *extra]
    result = subprocess.run([sys.executable, "-c", WRAPPER, *command], capture_output=True, text=True, cwd=ROOT,
                            check=True)
    row = json.loads(result.stdout.strip().splitlines()[-1])
    if row["code"] != 0:
        raise SystemExit(f"{name}: the command failed (exit {row['code']}): {' '.join(command)}")
    return {"depth": name, "pairs": pairs, "jobs": jobs, "wall_s": round(row["wall_s"], 2),
            "pairs_per_s": round(pairs / row["wall_s"], 2), "peak_mib": round(row["peak_kib"] / 1024)}


RENDER = """
import json, resource, sys, time
from pathlib import Path
import numpy as np
sys.path.insert(0, sys.argv[1])
from emr_infer.cli.infer_cmd import read_camera_file
from emr_infer.runtime.images import load_image
from emr_infer.synth.real_draws import draw_ego, draw_movers, draw_response
from emr_infer.synth.real_pair import make_pair
camera = read_camera_file(Path(sys.argv[2]))
frames = sorted(Path(sys.argv[3]).glob("*.png"))
count, worker = int(sys.argv[5]), int(sys.argv[6])
inputs = [(load_image(f), np.load(Path(sys.argv[4]) / (f.stem + ".npy")).astype(np.float64)) for f in frames]
start = time.perf_counter()
for i in range(count):
    image, depth = inputs[i % len(inputs)]
    rng = np.random.default_rng([0, worker, i])
    ego = draw_ego(rng)
    movers = draw_movers(depth, camera.intrinsics, 1.65, ego, int(rng.integers(1, 5)), rng)
    make_pair(image, depth, camera.intrinsics, camera.baseline, ego, movers, draw_response(rng), rng)
print(json.dumps({"wall_s": time.perf_counter() - start,
                  "peak_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def render_row(depth_dir: Path, pairs: int, jobs: int) -> dict[str, object]:
    """``jobs`` processes rendering ``pairs`` pairs in all (timed inside, after the start-up)."""
    each = max(1, pairs // jobs)
    workers = [subprocess.Popen([sys.executable, "-c", RENDER, str(ROOT), str(CALIB), str(SEQUENCE / "image_2"),
                                 str(depth_dir), str(each), str(k)], stdout=subprocess.PIPE, text=True)
               for k in range(jobs)]
    rows = [json.loads(w.communicate()[0].strip().splitlines()[-1]) for w in workers]
    wall = max(r["wall_s"] for r in rows)
    return {"depth": "rendering alone, in process", "pairs": each * jobs, "jobs": jobs, "wall_s": round(wall, 2),
            "pairs_per_s": round(each * jobs / wall, 2), "peak_mib": round(max(r["peak_kib"] for r in rows) / 1024)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=16)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("/tmp/emr_from_real_bench"))
    args = parser.parse_args()
    depth_dir = depth_maps(args.out / "depth_maps")
    rows = [run_row("dir (rendering only)", args.out, args.pairs, args.jobs, ["--depth", str(depth_dir)]),
            run_row("stereo", args.out, args.pairs, args.jobs, ["--depth", "stereo", "--right",
                                                                   str(SEQUENCE / "image_3")]),
            run_row("model", args.out, args.pairs, args.jobs, ["--depth", "model"]),
            render_row(depth_dir, args.pairs, args.jobs)]
    print("| --depth | pairs | jobs | wall s | pairs/s | peak RSS MiB |")
    print("|---|---:|---:|---:|---:|---:|")
    for row in rows:
        print(f"| {row['depth']} | {row['pairs']} | {row['jobs']} | {row['wall_s']} | {row['pairs_per_s']} | "
              f"{row['peak_mib']} |")
    (args.out / "rows.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
