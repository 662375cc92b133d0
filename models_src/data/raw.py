"""Training datasets: KITTI raw stereo pairs (t, t+1) and monocular folders of consecutive frames.

Both yield the dict of :mod:`models_src.data.sample` (crops, uncropped images, crop offset,
intrinsics, baseline, ``has_stereo``), so they can be concatenated in one loader.

- :class:`KittiRawDataset` reads ``<root>/<date>/<date>_drive_XXXX_sync/image_0{2,3}/data/*``
  through :class:`emr_infer.kitti.datasets.KittiRaw` with the frames of a split list
  (self-mono-sf ``kitti_train.txt`` / ``kitti_valid.txt``) and the per-date
  ``calib_cam_to_cam.txt`` (K from ``P_rect_02``, baseline from ``P_rect_02``/``P_rect_03``).
  The synthetic raw layout written by ``emr synth raw`` reads through the same code.
- :class:`MonocularFolderDataset` reads consecutive frames of one folder (natural order, as
  ``emr infer`` does), or frames a random gap apart (``max_gap``), with intrinsics given by the
  caller; it has no right view, so ``has_stereo`` is False and the stereo loss skips these
  samples.

With ``exact=True`` a :class:`KittiRawDataset` of an ``emr synth raw --exact`` tree also yields
the exact ground truth of each pair as training targets (:mod:`models_src.data.exact_gt`).
The file holds t -> t+1 of the left camera only, so the augmentation depends on the stage
(``set_stage``): in stage 0 (the default) a supervised sample is never time-swapped and a
flipped one is mirrored monocularly with its targets; in stages 1-2 every sample is augmented
exactly as without ground truth (the self-supervised losses see the paper's augmentation) and
keeps its targets only when the draw neither flipped nor time-swapped it (else ``has_gt`` is
False for it); a run with ``DataConfig.dense_targets`` keeps stage 0's rule in every stage
(:func:`models_src.train.data.targets_stage`). ``with_targets`` makes a
dataset without ground truth yield zero targets (``has_gt`` False), so that it can share a
loader with one that has them.

Augmentation is drawn from ``sample_rng(seed, epoch, index)``; call ``set_epoch`` at the start
of every epoch (as with ``DistributedSampler``) to get new draws.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from torch.utils.data import Dataset

from emr_infer.conventions import KITTI_BASELINE
from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.runtime.images import open_source
from emr_infer.kitti.datasets import KittiRaw, RawFrame, StereoPair, read_split_list
from models_src.data.augment import AugmentConfig, sample_params
from models_src.data.exact_gt import EXACT_FLAG, augment_targets, exact_path, read_targets
from models_src.data.sample import build_sample, pack_targets, read_rgb, sample_rng

#: The last word of the seed of a monocular sample's gap draw (beside the augmentation's
#: ``sample_rng(seed, epoch, index)``, which it leaves alone).
GAP_STREAM = 1


def all_frames(raw: KittiRaw) -> list[RawFrame]:
    """Every frame t of every ``<date>/<date>_drive_XXXX_sync`` whose left frame t+1 exists."""
    frames = []
    for drive in sorted(p.name for p in raw.root.glob("*/*_drive_*_sync") if p.parent.name == p.name[:10]):
        present = set(raw.frames(drive, 2))
        frames += [RawFrame(drive, t) for t in sorted(present) if t + 1 in present]
    return frames


class _AugmentedDataset(Dataset):
    """Shared epoch/seed handling."""

    def __init__(self, augment: AugmentConfig, seed: int, with_targets: bool = False):
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self.stage = 0
        self.with_targets = with_targets

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch``."""
        self.epoch = int(epoch)

    def set_stage(self, stage: int) -> None:
        """Select the augmentation rule of supervised samples for ``stage`` (module docstring)."""
        self.stage = int(stage)

    def _params(self, index: int):
        return sample_params(self.augment, sample_rng(self.seed, self.epoch, index))

    def _no_targets(self, sample: dict[str, object]) -> dict[str, object]:
        """``sample`` with zero targets when this dataset shares a loader with supervised ones."""
        if self.with_targets:
            sample.update(pack_targets(None, self.augment.crop_wh[::-1]))
        return sample


class KittiRawDataset(_AugmentedDataset):
    """KITTI raw (or synthetic raw) stereo pairs of a split list.

    Args:
        root: the raw root holding ``<date>/`` folders.
        frames: split-list path (any form of ``read_split_list``), a list of RawFrame (frame t),
            or None for every frame t of every drive whose frame t+1 exists (:func:`all_frames`).
        augment: sizes and augmentation (``AugmentConfig(train=False)`` for validation).
        seed: base seed of the augmentation draws.
        skip_missing: drop frames whose four images are not all present (a partial download)
            instead of failing; ``self.skipped`` counts them.
        exact: also yield each pair's exact ground truth (``<drive>/emr_exact``).
        with_targets: yield target keys (zeros unless ``exact``); default ``exact``.

    Raises:
        EmrError: the root, a drive, an image or a calibration file is missing, or (``exact``)
            a drive has no ``emr_exact`` folder or lacks a pair's file.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        frames: str | os.PathLike | Sequence[RawFrame] | None,
        augment: AugmentConfig = AugmentConfig(),
        seed: int = 0,
        skip_missing: bool = False,
        exact: bool = False,
        with_targets: bool | None = None,
    ):
        super().__init__(augment, seed, exact if with_targets is None else with_targets)
        self.exact = exact
        self.raw = KittiRaw(root)
        if frames is None:
            frame_list = all_frames(self.raw)
        elif isinstance(frames, (str, os.PathLike)):
            frame_list = read_split_list(frames)
        else:
            frame_list = list(frames)
        self.pairs: list[StereoPair] = []
        self.dates: list[str] = []
        self.skipped = 0
        for frame in frame_list:
            try:
                self.pairs.extend(self.raw.stereo_pairs([frame]))
            except EmrError:
                if not skip_missing:
                    raise
                self.skipped += 1
                continue
            self.dates.append(frame.date)
        if not self.pairs:
            raise EmrError(f"no KITTI raw stereo pairs found under {self.raw.root}")
        for date in sorted(set(self.dates)):
            self.raw.calib(date)  # fail early on a missing calibration
        if exact:
            self._check_exact()

    def _check_exact(self) -> None:
        """Fail at start-up, in one line, when a pair has no exact ground-truth file."""
        for pair in self.pairs:
            path = exact_path(pair.left_t)
            if not path.parent.is_dir():
                raise EmrError(f"no exact ground truth for supervised training: {path.parent} is "
                               f"missing (write it with `emr synth raw {EXACT_FLAG}`)")
            if not path.is_file():
                raise EmrError(f"exact ground-truth file {path} is missing (write the tree with "
                               f"`emr synth raw {EXACT_FLAG}`)")

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict[str, object]:
        pair, calib = self.pairs[index], self.raw.calib(self.dates[index])
        views = {
            "left1": read_rgb(pair.left_t),
            "left2": read_rgb(pair.left_t1),
            "right1": read_rgb(pair.right_t),
            "right2": read_rgb(pair.right_t1),
        }
        params = self._params(index)
        if not self.exact or (self.stage != 0 and (params.flip or params.time_swap)):
            return self._no_targets(build_sample(views, calib.intrinsics(2), calib.baseline, params,
                                                 self.augment, pair.key))
        params = dataclasses.replace(params, time_swap=False)
        if params.flip:
            views.update(right1=None, right2=None)
        targets = read_targets(exact_path(pair.left_t), views["left1"].shape[:2])
        sample = build_sample(views, calib.intrinsics(2), calib.baseline, params, self.augment, pair.key)
        crop = augment_targets(targets, self.augment.resize_wh, params.flip, params.crop_xy,
                               self.augment.crop_wh)
        sample.update(pack_targets(crop, self.augment.crop_wh[::-1]))
        return sample


class MonocularFolderDataset(_AugmentedDataset):
    """Frame pairs (k, k+g) of one folder of images, no right view: consecutive frames (g = 1),
    or with ``max_gap`` G > 1 a gap g drawn uniformly from 1..G for each sample and epoch (so
    that a slow or high-rate sequence also shows the network the larger motions of a fast
    drive), cut to the folder's last frame.

    Args:
        folder: a folder of frames (natural order, e.g. ``real_sequences/.../image_02``).
        intrinsics: of the frames at their stored size.
        augment, seed: as for :class:`KittiRawDataset`.
        baseline: the metric baseline of the depth unit (the stereo data's; KITTI's default).
        with_targets: yield zero target keys (``has_gt`` False) for a supervised run's loader.
        camera_height: the camera's height above the road in metres, 0 = unknown (for the
            camera-height term).
        max_gap: the largest frame gap g of a pair (1: consecutive frames only).

    Raises:
        EmrError: the folder is missing or holds fewer than two frames.
        ValueError: ``max_gap`` below 1.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        intrinsics: Intrinsics,
        augment: AugmentConfig = AugmentConfig(),
        seed: int = 0,
        baseline: float = KITTI_BASELINE,
        with_targets: bool = False,
        camera_height: float = 0.0,
        max_gap: int = 1,
    ):
        super().__init__(augment, seed, with_targets)
        if max_gap < 1:
            raise ValueError(f"max_gap must be at least 1, got {max_gap}")
        folder = Path(folder)
        if not folder.is_dir():
            raise EmrError(f"frame folder not found: {folder}")
        source = open_source([folder])
        self.frames = [(Path(p.spec.first), Path(p.spec.second), p.spec.pair_id) for p in source.pairs()]
        self.intrinsics = intrinsics
        self.baseline = baseline
        self.camera_height = float(camera_height)
        self.max_gap = int(max_gap)

    def __len__(self) -> int:
        return len(self.frames)

    def gap(self, index: int) -> int:
        """The frame gap of sample ``index`` this epoch (1 when ``max_gap`` is 1): drawn from
        its own generator, so the augmentation draws are those of consecutive pairs."""
        if self.max_gap == 1:
            return 1
        rng = np.random.default_rng([self.seed, self.epoch, index, GAP_STREAM])
        return min(int(rng.integers(1, self.max_gap + 1)), len(self.frames) - index)

    def __getitem__(self, index: int) -> dict[str, object]:
        first, second, key = self.frames[index]
        gap = self.gap(index)
        if gap > 1:
            second, key = self.frames[index + gap - 1][1], f"{key}+{gap}"
        views = {"left1": read_rgb(first), "left2": read_rgb(second), "right1": None, "right2": None}
        return self._no_targets(build_sample(views, self.intrinsics, self.baseline, self._params(index),
                                             self.augment, key, self.camera_height))
