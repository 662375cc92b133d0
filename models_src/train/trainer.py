"""The training loop: stages, epochs, steps, logging, checkpoints, resume, DDP.

``train(config, out_dir)`` runs the stages of ``config.schedule`` and writes into ``out_dir``:

- ``train_log.jsonl``: every term of every ``log_every``-th step (:mod:`models_src.train.log`);
- ``last.pt``: a resumable checkpoint (:mod:`models_src.train.state`) every
  ``checkpoint_every`` steps and at the end;
- ``final.pt``: the trained weights in the plain checkpoint format of
  :mod:`models_src.checkpoint` (config + weights + training info), what ``emr export`` reads.

``time_limit`` (seconds of wall clock, e.g. a GPU lease) stops the run cleanly before the
first step that would start after it, writing both checkpoints as at the end; a later
``--resume`` continues it. Every log record holds the step's wall ``seconds`` and its
``cpu_seconds`` (CPU time of this process, all its threads; the data loader's worker processes
are not counted, so compare CPU budgets with ``workers = 0``).

``train(..., resume=True)`` reads ``out_dir/last.pt`` and continues exactly: weights, Adam
state, step/epoch/batch position and the RNG states are restored, and the sampler skips the
batches of the current epoch already done (:mod:`models_src.train.data`).

Distributed: under ``torchrun --nproc-per-node K`` (``WORLD_SIZE`` > 1) the process group is
initialised from the environment (NCCL on CUDA, gloo on CPU), every rank reads its share of
each epoch, and rank 0 alone logs, validates and writes checkpoints (with barriers around).
The objective is wrapped in DistributedDataParallel with ``find_unused_parameters=True``:
stage 1 uses only the depth network, and switched-off losses can leave heads unused.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from emr_infer.errors import EmrError
from models_src.build import build_model
from models_src.checkpoint import load_checkpoint, save_checkpoint
from models_src.config import to_dict as model_to_dict
from models_src.train.config import (ScheduleConfig, TrainConfig, cycle_factor, learning_rate,
                                     stage_plan, step_limit, to_dict)
from models_src.train.data import (batches_per_epoch, build_dataset, describe, make_loader,
                                   sampler_for, set_epoch, targets_stage)
from models_src.train.log import LOG_NAME, JsonlLog, ProgressBar, drop_after
from models_src.train.objective import TrainingObjective, batch_tensors
from models_src.train.state import (Progress, TrainingCheckpoint, load_training_checkpoint,
                                    save_training_checkpoint, set_rng_state)
from models_src.train.validate import validate

LAST, FINAL = "last.pt", "final.pt"
#: The networks that run at image resolution (1/1 to 1/8): with ``channels_last`` weights their
#: convolutions (forward and backward) take 15-25 % less time on the CPU (oneDNN). The update
#: block at 1/8 gains nothing and stays as it is. Values are unchanged either way.
CHANNELS_LAST_NETS = ("depth_net", "fnet", "cnet")


@dataclass(frozen=True)
class DistEnv:
    """This process's place in the run."""

    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0


@dataclass(frozen=True)
class TrainResult:
    """What a finished run left: the final checkpoint, steps done, the last logged record."""

    final: Path
    steps: int
    last_record: dict[str, Any]


def init_distributed() -> DistEnv:
    """Join the torchrun process group when ``WORLD_SIZE`` > 1; pick this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank = dist.get_rank() if world > 1 else 0
    device = torch.device("cpu")
    if cuda:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    return DistEnv(rank, world, device)


def barrier(env: DistEnv) -> None:
    if env.world_size > 1:
        dist.barrier()


def mean_over_ranks(values: dict[str, float], env: DistEnv) -> dict[str, float]:
    """The mean of each logged value over the ranks (every rank has the same keys)."""
    if env.world_size == 1:
        return values
    stacked = torch.tensor(list(values.values()), dtype=torch.float64, device=env.device)
    dist.all_reduce(stacked)
    return dict(zip(values, (stacked / env.world_size).tolist()))


def sync_buffers(model: torch.nn.Module, env: DistEnv) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank.

    DDP broadcasts them at the start of every forward, so after the last step each rank holds
    its own statistics; this makes every rank hold the checkpointed state.
    """
    if env.world_size > 1:
        for buffer in model.buffers():
            dist.broadcast(buffer, 0)


def _initial_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load the weights of another checkpoint (e.g. stage 1's ``final.pt``) into ``model``."""
    source, config, _ = load_checkpoint(path)
    if model_to_dict(config) != model_to_dict(model.config):
        raise EmrError(f"--init checkpoint {path} holds a different model config")
    model.load_state_dict(source.state_dict())


def _check_moved_data(found: Mapping[str, Any], stored: Mapping[str, Any]) -> None:
    """The moved data of a resumed run must be the same data: as many samples in each part."""
    if found.get("samples_per_part") != stored.get("samples_per_part"):
        raise EmrError(f"the data given on resume hold {found.get('samples_per_part')} samples "
                       f"per part, the run was trained on {stored.get('samples_per_part')}: "
                       f"--data, --split and --real-frames may only move the same data")


class Trainer:
    """One run (see the module docstring); build it, then :meth:`run`.

    Args:
        config: the run's config (ignored on resume: the checkpoint's is used, with
            ``max_steps`` replaced when given).
        out_dir: the run folder.
        resume: continue from ``out_dir/last.pt``.
        init: checkpoint whose weights start a fresh run (e.g. stage 1's for stage 2).
        max_steps: override of ``schedule.max_steps`` (also on resume).
        cycle_steps: on resume, a longer one cycle (at least the stored ``cycle_steps``): the
            run goes on to that step, its rate from the resumed step on that of the longer
            cycle (:func:`cycle_factor` of the step; a run resumed past the stored cycle's
            warm-up sees a small step up in the rate, its line now falling to the new end).
        time_limit: stop after this many seconds of wall clock from the start of :meth:`run`.
        pack_to: also write a packed copy of ``last.pt`` here at every checkpoint (the copy a
            run keeps in a repository; see :mod:`models_src.train.state`).
        data_paths: on resume, the data at another place: ``DataConfig`` path fields
            (``raw_root``, ``split``, ``real_frames``) replacing the stored ones; the data
            found there must have the checkpoint's number of samples in every part.
        progress: show the rich progress bar (rank 0).
    """

    def __init__(self, config: TrainConfig, out_dir: str | Path, *, resume: bool = False,
                 init: str | Path | None = None, max_steps: int | None = None,
                 cycle_steps: int | None = None,
                 time_limit: float | None = None, pack_to: str | Path | None = None,
                 data_paths: Mapping[str, Any] | None = None, progress: bool = False) -> None:
        self.out = Path(out_dir)
        self.time_limit = time_limit
        self.pack_to = Path(pack_to) if pack_to is not None else None
        self.deadline: float | None = None
        self.env = init_distributed()
        checkpoint = load_training_checkpoint(self.out / LAST) if resume else None
        config = checkpoint.config if checkpoint else config
        if checkpoint is not None and data_paths:
            config = dataclasses.replace(config, data=dataclasses.replace(config.data, **data_paths))
        if max_steps is not None:
            config = dataclasses.replace(
                config, schedule=dataclasses.replace(config.schedule, max_steps=max_steps))
        if cycle_steps is not None:
            config = dataclasses.replace(
                config, schedule=_longer_cycle(config.schedule, cycle_steps, checkpoint))
        self.config = config
        torch.manual_seed(config.seed)
        self.model = build_model(config.model)
        if init is not None and checkpoint is None:
            _initial_weights(self.model, init)
        self.model.to(self.env.device).train()
        if config.channels_last:
            for name in CHANNELS_LAST_NETS:
                getattr(self.model, name).to(memory_format=torch.channels_last)
        objective = TrainingObjective(self.model, config.loss, config.iters)
        self.objective = objective
        if self.env.world_size > 1:
            ids = [self.env.device.index] if self.env.device.type == "cuda" else None
            self.objective = DistributedDataParallel(objective, device_ids=ids,
                                                     find_unused_parameters=True)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.schedule.lr,
                                          betas=config.schedule.betas)
        self.dataset = build_dataset(config.data, config.seed)
        self.sampler = sampler_for(self.dataset, config.data, self.env.world_size, self.env.rank,
                                   config.seed)
        self.info_base = {"data": describe(self.dataset, config.data)}
        if checkpoint is not None and data_paths:
            _check_moved_data(self.info_base["data"], checkpoint.training_info.get("data", {}))
        self.progress = Progress()
        self.resumed = checkpoint is not None
        if checkpoint is not None:
            self._restore(checkpoint)
        self.show_progress = progress and self.env.main
        self.last_record: dict[str, Any] = {}

    def _restore(self, checkpoint: TrainingCheckpoint) -> None:
        """Weights, Adam state, position and RNG states of a resumed run.

        Exact continuation needs the same number of processes (it decides each rank's share).
        """
        world = checkpoint.training_info.get("world_size", 1)
        if world != self.env.world_size:
            raise EmrError(f"the run was trained with {world} processes; resume it with as many "
                           f"(now {self.env.world_size})")
        self.model.load_state_dict(checkpoint.state_dict)
        self.optimizer.load_state_dict(checkpoint.optimizer)
        self.progress = checkpoint.progress
        set_rng_state(checkpoint.rng)

    def total_steps(self) -> int:
        """Steps of the whole run (the plan's epochs, capped by ``max_steps`` and ``cycle_steps``)."""
        per_epoch = batches_per_epoch(self.sampler, self.config.schedule.batch_size)
        total = sum(epochs for _, _, epochs in stage_plan(self.config.schedule)) * per_epoch
        limit = step_limit(self.config.schedule)
        return min(total, limit) if limit is not None else total

    def training_info(self) -> dict[str, Any]:
        """The checkpoint's record of how the weights were trained."""
        loss = self.config.loss
        return {**self.info_base, "alpha": loss.alpha, "loss": loss.to_dict(),
                "ablation": {k: getattr(loss, k) for k in ("emr", "mrl", "gd", "ivs")},
                "iters": self.config.iters, "stages": list(self.config.schedule.stages),
                "steps": self.progress.step, "epoch": self.progress.epoch,
                "world_size": self.env.world_size, "torch": torch.__version__,
                "train_config": to_dict(self.config), "last_losses": self.last_record}

    def save(self, final: bool = False) -> None:
        """Write ``last.pt`` (and ``final.pt``) from rank 0, with barriers around."""
        sync_buffers(self.model, self.env)
        if self.env.main:
            info = self.training_info()
            save_training_checkpoint(self.out / LAST, self.model, self.config, self.optimizer,
                                     self.progress, info)
            if self.pack_to is not None:
                save_training_checkpoint(self.pack_to, self.model, self.config, self.optimizer,
                                         self.progress, info, packed=True)
            if final:
                save_checkpoint(self.out / FINAL, self.model, info)
        barrier(self.env)

    def step(self, batch: Mapping[str, Any], stage: int) -> dict[str, float]:
        """One optimiser step; returns the logged values (mean over ranks)."""
        start, cpu = time.perf_counter(), time.process_time()
        tensors = {k: v.to(self.env.device, non_blocking=True) for k, v in batch_tensors(batch).items()}
        self.optimizer.zero_grad(set_to_none=True)
        total, terms = self.objective(tensors, stage)
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite loss at step {self.progress.step + 1}: "
                                     f"{ {k: float(v) for k, v in terms.items()} }")
        total.backward()
        clip = self.config.schedule.grad_clip
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(),
                                              clip if clip is not None else float("inf"))
        self.optimizer.step()
        values = {"loss": float(total.detach()), **{k: float(v) for k, v in terms.items()},
                  "grad_norm": float(norm)}
        values = mean_over_ranks(values, self.env)
        return {**values, "seconds": round(time.perf_counter() - start, 4),
                "cpu_seconds": round(time.process_time() - cpu, 4)}

    def run(self) -> TrainResult:
        """Train to the end of the plan (or ``max_steps``); write the final checkpoints."""
        self.out.mkdir(parents=True, exist_ok=True)
        if self.time_limit is not None:
            self.deadline = time.monotonic() + self.time_limit
        if self.resumed and self.env.main:
            drop_after(self.out / LOG_NAME, self.progress.step)
        log = JsonlLog(self.out / LOG_NAME) if self.env.main else None
        bar = ProgressBar(self.total_steps(), self.progress.step, self.show_progress)
        try:
            plan = [(stage, epoch) for stage, first, count in stage_plan(self.config.schedule)
                    for epoch in range(first, first + count) if epoch >= self.progress.epoch]
            for stage, epoch in plan:
                if not self._epoch(stage, epoch, log, bar):
                    break
        finally:
            bar.close()
            if log is not None:
                log.close()
        self.save(final=True)
        return TrainResult(self.out / FINAL, self.progress.step, self.last_record)

    def _out_of_time(self) -> bool:
        """The wall-clock limit has passed (the same answer on every rank)."""
        late = self.deadline is not None and time.monotonic() >= self.deadline
        if self.env.world_size > 1:
            flag = torch.tensor([float(late)], device=self.env.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
            late = bool(flag.item())
        return late

    def _epoch(self, stage: int, epoch: int, log: JsonlLog | None, bar: ProgressBar) -> bool:
        """Run (the rest of) one global epoch; False when ``max_steps``, the end of the one cycle
        or the time limit stopped the run."""
        schedule = self.config.schedule
        skip = self.progress.batch if epoch == self.progress.epoch else 0
        self.progress = Progress(self.progress.step, epoch, skip)
        self.sampler.set_epoch(epoch)
        self.sampler.set_start(skip * schedule.batch_size)
        set_epoch(self.dataset, epoch, targets_stage(self.config.data, stage))
        peak = learning_rate(schedule, epoch)
        limit = step_limit(schedule)
        loader = make_loader(self.dataset, self.sampler, schedule.batch_size,
                             self.config.data.workers, self.config.seed, epoch)
        for index, batch in enumerate(loader, start=skip):
            if limit is not None and self.progress.step >= limit:
                return False
            if self._out_of_time():
                return False
            lr = peak * cycle_factor(schedule, self.progress.step)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
            values = self.step(batch, stage)
            self.progress = Progress(self.progress.step + 1, epoch, index + 1)
            record = {"step": self.progress.step, "epoch": epoch, "stage": stage, "lr": lr,
                      **values}
            self.last_record = record
            bar.update(record)
            if log is not None and self.progress.step % self.config.log_every == 0:
                log.write(record)
            if self.progress.step % self.config.checkpoint_every == 0:
                self.save()
        if limit is not None and self.progress.step >= limit:
            return False
        self.progress = Progress(self.progress.step, epoch + 1, 0)
        self._validate(epoch, log)
        return True

    def _validate(self, epoch: int, log: JsonlLog | None) -> None:
        """Score the model on ``data.val_root`` (rank 0) and log the result."""
        root = self.config.data.val_root
        if not (self.config.validate and root):
            return
        barrier(self.env)
        if self.env.main:
            scores = validate(self.model, root, self.config.data.crop_wh, self.config.iters)
            log.write({"kind": "validation", "step": self.progress.step, "epoch": epoch,
                       **{k: v for k, v in scores.items() if not k.endswith(("outliers", "pixels"))}})
        barrier(self.env)


def _longer_cycle(schedule: ScheduleConfig, cycle_steps: int,
                  checkpoint: TrainingCheckpoint | None) -> ScheduleConfig:
    """``schedule`` with its one cycle lengthened to ``cycle_steps`` (a resumed run only)."""
    stored = schedule.cycle_steps
    if checkpoint is None:
        raise EmrError("a new cycle length on its own is for a resumed run; a new run takes "
                       "its cycle from the config")
    if stored is None:
        raise EmrError("the run has no one-cycle schedule (--cycle-steps) to lengthen")
    if cycle_steps < stored:
        raise EmrError(f"the cycle can only be lengthened: the run's is {stored} steps, "
                       f"{cycle_steps} given")
    return dataclasses.replace(schedule, cycle_steps=cycle_steps)


def train(config: TrainConfig, out_dir: str | Path, **options: Any) -> TrainResult:
    """Build a :class:`Trainer` and run it (``options``: see :class:`Trainer`)."""
    return Trainer(config, out_dir, **options).run()
