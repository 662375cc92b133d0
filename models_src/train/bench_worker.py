"""One measurement of ``emr train-bench``: K timed training steps of one stage, in a fresh interpreter.

``python models_src/train/bench_worker.py SPEC_JSON`` prints one JSON line (the result, or
``{"error": ...}``). The spec names the source tree to measure (``tree``): its directory is put
first on ``sys.path`` before anything of emr is imported, so this file (from any checkout) times
the training code of another checkout (an older commit's worktree) with exactly that checkout's
model, losses, data pipeline and trainer. It uses only the training API that has been stable
since the first trainer: ``train_preset``, ``Trainer`` (its objective, optimiser, dataset,
sampler) and ``make_loader``.

A step is timed as the trainer runs it, split into phases:

- ``data``: waiting for the next batch of the loader (the run's own DataLoader and workers);
- ``forward``: the network's forward (stage 1: the depth network; stage 2: the whole model,
  both directions), measured by wrapping that module's ``forward``;
- ``loss``: the rest of the objective's forward (the loss terms on the network's outputs);
- ``backward``: ``total.backward()``;
- ``optimizer``: ``zero_grad`` + ``Adam.step``.

Peak RSS is ``ru_maxrss`` of this process (it runs one stage only). With ``profile``, one more
step runs under ``torch.profiler`` (the top ops by self CPU time) and one under
``FlopCounterMode`` (convolution and matmul FLOPs, forward and backward), and a 1024 x 1024
float32 matmul loop measures this machine's rate at the same thread count. Extra config fields
(``overrides``: ``{"loss": {...}, "train": {...}, "model": {...}}``) are applied with
``dataclasses.replace``; a field the measured tree does not know is reported as an error.
"""

from __future__ import annotations

import json
import resource
import sys
import time


def _phase_timer(module, sink: list[float]):
    """Wrap ``module.forward`` so that every outermost call adds its seconds to ``sink``."""
    inner = module.forward
    depth = [0]

    def timed(*args, **kwargs):
        depth[0] += 1
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            depth[0] -= 1
            if depth[0] == 0:
                sink.append(time.perf_counter() - start)

    module.forward = timed


def _replace(obj, values: dict):
    import dataclasses

    names = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"this tree's {type(obj).__name__} has no field(s) {unknown}")
    return dataclasses.replace(obj, **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _config(spec: dict):
    import dataclasses

    from models_src.train.config import train_preset

    base = train_preset(spec["preset"])
    overrides = spec.get("overrides") or {}
    stages = (spec["stage"],)
    schedule = dataclasses.replace(base.schedule, stages=stages, batch_size=spec["batch_size"],
                                   max_steps=spec["warmup"] + spec["steps"])
    data = dataclasses.replace(base.data, raw_root=spec["data"], workers=spec["workers"],
                               val_root=None, resize_wh=tuple(spec["resize_wh"]),
                               crop_wh=tuple(spec["crop_wh"]))
    config = dataclasses.replace(base, data=data, schedule=schedule, iters=spec["iters"],
                                 validate=False, seed=spec["seed"],
                                 model=_replace(base.model, overrides.get("model", {})),
                                 loss=_replace(base.loss, overrides.get("loss", {})))
    return _replace(config, overrides.get("train", {}))


def measure(spec: dict) -> dict:
    """Time ``spec["warmup"]`` + ``spec["steps"]`` steps; returns per-step phase seconds."""
    import tempfile

    import torch

    torch.set_num_threads(spec["threads"])
    from models_src.train.config import stage_plan
    from models_src.train.data import make_loader
    from models_src.train.objective import TENSOR_KEYS
    from models_src.train.trainer import Trainer

    config = _config(spec)
    with tempfile.TemporaryDirectory(prefix="emr-train-bench-") as out:
        trainer = Trainer(config, out)
        model, objective, optimizer = trainer.model, trainer.objective, trainer.optimizer
        forward: list[float] = []
        _phase_timer(model.depth_net if spec["stage"] == 1 else model, forward)
        stage, epoch, _ = stage_plan(config.schedule)[0]
        trainer.sampler.set_epoch(epoch)
        loader = iter(make_loader(trainer.dataset, trainer.sampler, config.schedule.batch_size,
                                  config.data.workers, config.seed, epoch))
        steps = []
        for index in range(spec["warmup"] + spec["steps"]):
            start = time.perf_counter()
            try:
                batch = next(loader)
            except StopIteration:
                raise ValueError("the benchmark data holds too few batches for the steps asked") from None
            tensors = {k: batch[k] for k in TENSOR_KEYS}
            t_data = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            forward.clear()
            total, _ = objective(tensors, stage)
            t_objective = time.perf_counter()
            total.backward()
            t_backward = time.perf_counter()
            optimizer.step()
            t_end = time.perf_counter()
            if not torch.isfinite(total):
                raise FloatingPointError(f"non-finite loss at benchmark step {index}")
            if index >= spec["warmup"]:
                fwd = sum(forward)
                steps.append({"data": t_data - start, "forward": fwd,
                              "loss": t_objective - t_data - fwd, "backward": t_backward - t_objective,
                              "optimizer": t_end - t_backward, "step": t_end - start,
                              "loss_value": float(total.detach())})
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
        result = {"steps": steps, "peak_rss_mb": peak, "torch": torch.__version__,
                  "threads": torch.get_num_threads(), "iters": config.iters,
                  "params": sum(p.numel() for p in model.parameters())}
        if spec.get("profile"):
            def one_step():
                try:
                    batch = next(loader)
                except StopIteration:
                    raise ValueError("the benchmark data holds too few batches to profile") from None
                optimizer.zero_grad(set_to_none=True)
                total, _ = objective({k: batch[k] for k in TENSOR_KEYS}, stage)
                total.backward()
                optimizer.step()

            result.update(_profile(one_step))
    return result


def _profile(one_step) -> dict:
    """Top ops of one step, its convolution/matmul FLOPs, and the machine's matmul rate."""
    import torch
    from torch.profiler import ProfilerActivity, profile
    from torch.utils.flop_counter import FlopCounterMode

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        one_step()
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    whole = sum(e.self_cpu_time_total for e in events) or 1.0
    top = [{"op": e.key, "ms": e.self_cpu_time_total / 1e3, "share": e.self_cpu_time_total / whole,
            "calls": e.count} for e in events[:8]]
    counter = FlopCounterMode(display=False)
    start = time.perf_counter()
    with counter:
        one_step()
    counted = time.perf_counter() - start
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    start = time.perf_counter()
    for _ in range(20):
        a @ b
    rate = 20 * 2 * 1024**3 / (time.perf_counter() - start) / 1e9
    return {"top_ops": top, "gflop": counter.get_total_flops() / 1e9, "flop_step_s": counted,
            "matmul_gflops": rate}


def main(argv: list[str]) -> int:
    spec = json.loads(argv[1])
    sys.path.insert(0, spec["tree"])
    try:
        result = measure(spec)
    except Exception as err:  # one line back to the driver, whatever the tree raised
        print(json.dumps({"error": f"{type(err).__name__}: {err}"}))
        return 2
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    # This file's own folder must not shadow modules of the measured tree.
    sys.path.pop(0)
    sys.exit(main(sys.argv))
