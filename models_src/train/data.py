"""Training data: the datasets a :class:`DataConfig` names, a resumable sampler, the loader.

Order and augmentation are pure functions of (seed, epoch, position): the sampler permutes the
dataset with a generator seeded by ``seed + epoch`` (as ``DistributedSampler``) and every
sample draws its augmentation from ``sample_rng(seed, epoch, index)``. A run resumed at
(epoch, batch b) therefore skips the first ``b * batch_size`` indices of this rank's share of
the epoch and sees exactly the batches the uninterrupted run would have seen.

With ``DataConfig.real_ratio`` the epoch (as long as the whole data set) is drawn as
``round(ratio * len)`` real monocular samples and the rest raw (synthetic or KITTI) samples,
each part cycled through its own permutations, then shuffled -- all from the generator seeded
by ``seed + epoch``, so it resumes the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, DistributedSampler

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.kitti.datasets import KittiRaw, RawFrame
from models_src.data.augment import AugmentConfig
from models_src.data.raw import KittiRawDataset, MonocularFolderDataset
from models_src.train.config import DataConfig


def raw_frames(root: str | Path) -> list[RawFrame]:
    """Every frame t of every ``<date>/<date>_drive_XXXX_sync`` drive under ``root`` whose
    frame t+1 exists in both colour cameras, sorted by drive then frame."""
    raw = KittiRaw(root)
    frames = []
    for drive_dir in sorted(raw.root.glob("*/*_drive_*_sync")):
        drive = drive_dir.name
        if drive[:10] != drive_dir.parent.name or not (drive_dir / "image_02").is_dir():
            continue
        both = set(raw.frames(drive, 2)) & set(raw.frames(drive, 3))
        frames += [RawFrame(drive, f) for f in sorted(both) if f + 1 in both]
    if not frames:
        raise EmrError(f"no KITTI raw drives with consecutive stereo frames under {raw.root}")
    return frames


def build_dataset(cfg: DataConfig, seed: int) -> Dataset:
    """The training set of ``cfg``: KITTI raw pairs and monocular folders, concatenated.

    Raises:
        EmrError: no data given, or a path is missing.
    """
    augment = AugmentConfig(resize_wh=cfg.resize_wh, crop_wh=cfg.crop_wh, grey_p=cfg.grey_p,
                            saturation=cfg.saturation)
    parts: list[Dataset] = []
    if cfg.raw_root is not None:
        frames = cfg.split if cfg.split is not None else raw_frames(cfg.raw_root)
        parts.append(KittiRawDataset(cfg.raw_root, frames, augment, seed, cfg.skip_missing,
                                     exact=cfg.exact_gt))
    heights = cfg.real_camera_heights or (0.0,) * len(cfg.real_frames)
    for folder, intrinsics, height, gap in zip(cfg.real_frames, cfg.folder_intrinsics(), heights,
                                               cfg.folder_max_gaps()):
        parts.append(MonocularFolderDataset(folder, Intrinsics(*intrinsics), augment, seed,
                                            with_targets=cfg.exact_gt, camera_height=height,
                                            max_gap=gap))
    if not parts:
        raise EmrError("no training data: give a raw root (--data) or --real-frames")
    return parts[0] if len(parts) == 1 else ConcatDataset(parts)


def set_epoch(dataset: Dataset, epoch: int, stage: int | None = None) -> None:
    """Select the augmentation draws of ``epoch`` (and, given, the supervised samples'
    augmentation rule of ``stage``) in ``dataset`` and its parts."""
    for part in getattr(dataset, "datasets", [dataset]):
        part.set_epoch(epoch)
        if stage is not None:
            part.set_stage(stage)


def targets_stage(cfg: DataConfig, stage: int) -> int:
    """The stage whose augmentation rule the supervised samples follow in ``stage``: stage 0's
    (targets kept, no time swap, flips mirrored) with ``cfg.dense_targets``, else its own."""
    return 0 if cfg.dense_targets else stage


def sampler_for(dataset: Dataset, cfg: DataConfig, num_replicas: int, rank: int,
                seed: int) -> "ResumableSampler":
    """The run's sampler: every sample once an epoch, or the ``real_ratio`` mix."""
    if cfg.real_ratio is None:
        return ResumableSampler(dataset, num_replicas, rank, seed)
    return ResumableSampler(dataset, num_replicas, rank, seed, cfg.real_ratio,
                            len(getattr(dataset, "datasets", [dataset])[0]))


def describe(dataset: Dataset, cfg: DataConfig) -> dict[str, Any]:
    """JSON-able description of the training data for the checkpoint's training info."""
    parts = getattr(dataset, "datasets", [dataset])
    return {
        "raw_root": cfg.raw_root, "split": cfg.split, "real_frames": list(cfg.real_frames),
        "exact_gt": cfg.exact_gt, "real_ratio": cfg.real_ratio,
        "real_camera_heights": list(cfg.real_camera_heights), "dense_targets": cfg.dense_targets,
        "real_max_gaps": list(cfg.folder_max_gaps()),
        "samples": len(dataset), "samples_per_part": [len(p) for p in parts],
        "skipped_frames": sum(getattr(p, "skipped", 0) for p in parts),
        "resize_wh": list(cfg.resize_wh), "crop_wh": list(cfg.crop_wh), "grey_p": cfg.grey_p,
        "saturation": None if cfg.saturation is None else list(cfg.saturation),
    }


class ResumableSampler(DistributedSampler):
    """``DistributedSampler`` that can start an epoch at a given position of its share.

    Works without a process group (pass ``num_replicas``/``rank``). ``set_start(n)`` skips the
    first ``n`` indices of this rank's share of the current epoch (once: the next
    ``set_epoch`` resets it). ``real_ratio`` (with ``real_start``, the index of the first real
    sample in the concatenated data set) draws each epoch in that proportion (module docstring).
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int,
                 real_ratio: float | None = None, real_start: int | None = None) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed)
        self.start = 0
        if real_ratio is not None and not (real_start and 0 < real_start < len(dataset)):
            raise ValueError("real_ratio needs both raw and real samples")
        self.real_ratio, self.real_start = real_ratio, real_start

    def set_epoch(self, epoch: int) -> None:
        super().set_epoch(epoch)
        self.start = 0

    def set_start(self, start: int) -> None:
        """Skip the first ``start`` indices of this epoch's share."""
        self.start = int(start)

    def _mixed_order(self) -> list[int]:
        """This epoch's indices for every rank, ``real_ratio`` of them real (then padded)."""
        generator = torch.Generator().manual_seed(self.seed + self.epoch)
        total = len(self.dataset)
        n_real = round(self.real_ratio * total)

        def cycled(first: int, end: int, count: int) -> torch.Tensor:
            rounds = -(-count // (end - first)) if count else 0
            order = [torch.randperm(end - first, generator=generator) + first for _ in range(rounds)]
            return torch.cat(order)[:count] if order else torch.zeros(0, dtype=torch.long)

        picked = torch.cat([cycled(0, self.real_start, total - n_real),
                            cycled(self.real_start, total, n_real)])
        indices = picked[torch.randperm(total, generator=generator)].tolist()
        indices += indices[:self.total_size - len(indices)]
        return indices[self.rank:self.total_size:self.num_replicas]

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__()) if self.real_ratio is None else self._mixed_order()
        return iter(indices[self.start:])

    def __len__(self) -> int:
        return max(self.num_samples - self.start, 0)


def batches_per_epoch(sampler: ResumableSampler, batch_size: int) -> int:
    """Steps in a full epoch of this rank (the last batch may be short)."""
    return -(-sampler.num_samples // batch_size)


def make_loader(dataset: Dataset, sampler: ResumableSampler, batch_size: int, workers: int,
                seed: int, epoch: int) -> DataLoader:
    """The loader of one epoch (call after ``sampler.set_epoch``/``set_start``).

    A private generator seeds the worker processes, so creating the loader leaves the global
    torch RNG (which stochastic layers use) untouched.
    """
    generator = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers,
                      generator=generator, drop_last=False,
                      persistent_workers=False, pin_memory=torch.cuda.is_available())
