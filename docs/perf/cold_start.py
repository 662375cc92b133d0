"""Time to the first output from an empty cache ([fast-infer]'s "cold start <= 2 s"), with the
quick start (the default: the first pairs on the model file opened with optimisation off, the
optimised graph built and saved behind them) and without it, then from the saved graph.

Each run is a fresh interpreter with an empty ``EMR_CACHE_DIR``: import the runtime, open the
bundled ``Predictor``, predict KITTI 2015 000000 (1242x375) once; the optimised graph's wait
and a second prediction follow. Printed per run: import, Predictor(), first predict, their
sum (the first output), the wait for the optimised graph, and the second predict. Run with
nothing else on the cores:

    python docs/perf/cold_start.py [RUNS]     (default 3)
"""
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from emr_infer.runtime.predictor import Predictor
from emr_infer.runtime.tuning import SessionTuning
t1 = time.perf_counter()
p = Predictor(tuning=SessionTuning(quick_start=sys.argv[1] == "1"))
t2 = time.perf_counter()
frames = "samples/kitti/scene_flow_2015/training/image_2/000000_1{}.png"
p.predict(frames.format(0), frames.format(1), intrinsics=(721.5377, 721.5377, 609.5593, 172.854))
t3 = time.perf_counter()
p.wait_optimised()
t4 = time.perf_counter()
p.predict(frames.format(0), frames.format(1), intrinsics=(721.5377, 721.5377, 609.5593, 172.854))
t5 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "predictor": t2 - t1, "predict": t3 - t2, "first_output": t3 - t0,
                  "wait": t4 - t3, "second_predict": t5 - t4}))
"""


def one(quick: str, cache: str) -> dict:
    env = {**os.environ, "EMR_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", CHILD, quick], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    print("| start | run | import s | Predictor() s | first predict s | first output s | wait s | second predict s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for label, quick, warm in (("cold, quick start", "1", False), ("cold, no quick start", "0", False),
                               ("saved graph", "1", True)):
        for k in range(runs):
            with tempfile.TemporaryDirectory(prefix="emr-cold-") as cache:
                if warm:
                    one("0", cache)  # fills the cache
                r = one(quick, cache)
            print(f"| {label} | {k + 1} | {r['import']:.2f} | {r['predictor']:.2f} | {r['predict']:.2f} | "
                  f"{r['first_output']:.2f} | {r['wait']:.2f} | {r['second_predict']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
