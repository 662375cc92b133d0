"""Where the cold start goes ([fast-infer]): onnxruntime session creation from a model file at
each optimisation level, from a copy pre-optimised at the basic level (standard ONNX operators;
the bundled file is one since `emr export --preoptimise`), from the extended graph the runtime's
cache keeps with CUDA, and from the fully optimised graph it keeps for the CPU (opened with
optimisation off); and the cost of the 16-bit PNG encodes of the kitti output group by
compression level. Run with nothing else on the cores:

    python docs/perf/startup_levels.py [MODEL.onnx]     (default: the bundled model)
"""
import os
import sys
import tempfile
import time

import cv2
import numpy as np
import onnx
import onnxruntime as ort

M = sys.argv[1] if len(sys.argv) > 1 else "emr_infer/assets/models/emr_compact_n12.onnx"
def opts(level, save=None):
    o = ort.SessionOptions(); o.intra_op_num_threads = 2; o.log_severity_level = 3
    o.graph_optimization_level = level
    if save: o.optimized_model_filepath = save
    return o
L = ort.GraphOptimizationLevel
d = tempfile.mkdtemp()
for name, level in (("disabled", L.ORT_DISABLE_ALL), ("basic", L.ORT_ENABLE_BASIC), ("extended", L.ORT_ENABLE_EXTENDED), ("all", L.ORT_ENABLE_ALL)):
    t = time.perf_counter(); ort.InferenceSession(M, opts(level), providers=["CPUExecutionProvider"]); print(f"session from shipped file at {name}: {time.perf_counter()-t:.2f} s", flush=True)
basic = os.path.join(d, "basic.onnx")
t = time.perf_counter(); ort.InferenceSession(M, opts(L.ORT_ENABLE_BASIC, basic), providers=["CPUExecutionProvider"]); print(f"save basic: {time.perf_counter()-t:.2f} s")
print("basic nodes", len(onnx.load(basic).graph.node), "MiB", round(os.path.getsize(basic)/2**20, 1), "shipped nodes", len(onnx.load(M).graph.node))
for name, level in (("extended", L.ORT_ENABLE_EXTENDED), ("all", L.ORT_ENABLE_ALL)):
    t = time.perf_counter(); ort.InferenceSession(basic, opts(level), providers=["CPUExecutionProvider"]); print(f"session from basic file at {name}: {time.perf_counter()-t:.2f} s")
ext = os.path.join(d, "ext.onnx")
ort.InferenceSession(M, opts(L.ORT_ENABLE_EXTENDED, ext), providers=["CPUExecutionProvider"])
t = time.perf_counter(); ort.InferenceSession(ext, opts(L.ORT_ENABLE_ALL), providers=["CPUExecutionProvider"]); print(f"session from extended file at all: {time.perf_counter()-t:.2f} s")
full = os.path.join(d, "all.onnx")
t = time.perf_counter(); ort.InferenceSession(M, opts(L.ORT_ENABLE_ALL, full), providers=["CPUExecutionProvider"]); print(f"session at all saving the graph: {time.perf_counter()-t:.2f} s")
t = time.perf_counter(); ort.InferenceSession(full, opts(L.ORT_DISABLE_ALL), providers=["CPUExecutionProvider"]); print(f"session from all-level file, optimisation off: {time.perf_counter()-t:.2f} s")
# PNG encode of KITTI-size 16-bit images like the kitti group's
cv2.setNumThreads(1)
rng = np.random.default_rng(0)
y, x = np.mgrid[0:376, 0:1241]
flow = np.stack([(x * 0.05 + y * 0.02) * 64 + 2**15, (y * 0.03) * 64 + 2**15, np.ones_like(x)], -1).astype(np.uint16)
flow = flow + rng.integers(0, 64, flow.shape, dtype=np.uint16)
disp = ((x * 0.02 + y * 0.1) * 256 + rng.integers(0, 256, x.shape)).astype(np.uint16)
for lvl in (None, 0, 1, 3):
    for name, img in (("flow", flow), ("disp", disp)):
        p = [] if lvl is None else [cv2.IMWRITE_PNG_COMPRESSION, lvl]
        t = time.perf_counter()
        for _ in range(5): ok, b = cv2.imencode(".png", img, p)
        print(f"png level {lvl} {name}: {(time.perf_counter()-t)/5*1000:.1f} ms, {len(b)//1024} KiB")
