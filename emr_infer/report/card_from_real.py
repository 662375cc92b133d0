"""The card's held-out from-real set: flow by motion band and ego-motion on an ``emr synth from-real`` tree.

Set ``from_real`` (``emr card --from-real TREE``): every pair of the tree (frame t real, t+1
rendered, labels exact for the pair). Flows are scored at KITTI width: prediction and truth are
multiplied by ``1242 / W`` before the KITTI outlier test (error > 3 px and > 5 % of the true
length), so a tree at 640x192 is scored as it would be at 1242x375. Pooled over the pairs:

- ``Fl-all`` and ``EPE`` on the ``valid`` pixels (in front of camera t+1, occluded ones
  included, as KITTI's ``flow_occ``), ``Fl-noc`` on ``noc_flow`` (seen at t+1);
- by the true length at KITTI width, ``Fl-<band>`` and ``len_ratio-<band>`` (the summed length of
  the predicted flow over the summed true length, valid pixels) for the bands of
  :data:`FLOW_BANDS`;
- the model's ego-motion against the tree's ``T_ego`` (:func:`~emr_infer.report.card_scores.ego_summary`).

The tree's depth is the bundled model's own when it was made with ``--depth model``, so the set
scores no depth.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from emr_infer.errors import EmrError
from emr_infer.geometry.camera import Intrinsics
from emr_infer.metrics.sceneflow import outliers
from emr_infer.report.card_scores import dis_flow, ego_summary
from emr_infer.runtime.predictor import Predictor
from emr_infer.synth.exact import read_exact

#: KITTI's image width, the scale flows are scored at.
KITTI_WIDTH = 1242
#: Bands of true flow length at KITTI width, px: name -> [low, high).
FLOW_BANDS = {"lt10": (0.0, 10.0), "10-40": (10.0, 40.0), "40-100": (40.0, 100.0), "gt100": (100.0, np.inf)}
PREDICTORS = ("model", "zero_flow", "dis_flow")


def tree_pairs(tree: str | os.PathLike) -> list[Path]:
    """The drive folders of a from-real tree that hold a pair (sorted).

    Raises:
        EmrError: the tree has none.
    """
    root = Path(tree)
    drives = sorted(p.parent.parent for p in root.glob("*/*_drive_*_sync/emr_exact/0000000000.npz"))
    if not drives:
        raise EmrError(f"--from-real {root}: no pairs (expected <date>/<drive>/emr_exact/0000000000.npz, "
                       f"as `emr synth from-real` writes)")
    return drives


class FlowTally:
    """Pooled flow counts of one predictor (see the module docstring for what is counted)."""

    def __init__(self) -> None:
        self.counts: dict[str, float] = {}

    def _add(self, key: str, value: float) -> None:
        self.counts[key] = self.counts.get(key, 0.0) + float(value)

    def add(self, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, noc: np.ndarray, scale: float) -> None:
        """One pair: ``pred``, ``gt`` (H, W, 2) px of the tree, masks (H, W), ``scale`` to KITTI width."""
        err = np.linalg.norm(pred - gt, axis=-1) * scale
        length = np.linalg.norm(gt, axis=-1) * scale
        bad = outliers(err, length)
        self._add("n_all", valid.sum())
        self._add("bad_all", (bad & valid).sum())
        self._add("err_all", err[valid].sum())
        self._add("n_noc", noc.sum())
        self._add("bad_noc", (bad & noc).sum())
        predicted = np.linalg.norm(pred, axis=-1) * scale
        for name, (low, high) in FLOW_BANDS.items():
            band = valid & (length >= low) & (length < high)
            self._add(f"n_{name}", band.sum())
            self._add(f"bad_{name}", (bad & band).sum())
            self._add(f"true_{name}", length[band].sum())
            self._add(f"pred_{name}", predicted[band].sum())

    def result(self, prefix: str) -> dict[str, float]:
        """``<prefix>.Fl-all``, ``Fl-noc``, ``EPE``, ``Fl-<band>``, ``len_ratio-<band>`` (bands
        without pixels are left out)."""
        c = self.counts
        out = {f"{prefix}.Fl-all": 100.0 * c["bad_all"] / c["n_all"], f"{prefix}.EPE": c["err_all"] / c["n_all"]}
        if c["n_noc"] > 0:
            out[f"{prefix}.Fl-noc"] = 100.0 * c["bad_noc"] / c["n_noc"]
        for name in FLOW_BANDS:
            if c[f"n_{name}"] > 0:
                out[f"{prefix}.Fl-{name}"] = 100.0 * c[f"bad_{name}"] / c[f"n_{name}"]
                out[f"{prefix}.len_ratio-{name}"] = c[f"pred_{name}"] / max(c[f"true_{name}"], 1e-12)
        return out


def evaluate_from_real(predictor: Predictor, tree: str | os.PathLike) -> dict[str, float]:
    """Score the model, zero flow and DIS flow on every pair of ``tree`` (``from_real.*`` keys)."""
    drives = tree_pairs(tree)
    tallies = {name: FlowTally() for name in PREDICTORS}
    ego_pred, ego_true = [], []
    for drive in drives:
        arrays = read_exact(drive / "emr_exact" / "0000000000.npz")
        first, second = (drive / "image_02" / "data" / f"000000000{k}.png" for k in (0, 1))
        K = Intrinsics(*arrays["intrinsics"])
        gt = arrays["flow"].astype(np.float64)
        prediction = predictor.predict(first, second, K, float(arrays["baseline"].reshape(-1)[0]))
        scale = KITTI_WIDTH / gt.shape[1]
        flows = {"model": prediction.flow, "zero_flow": np.zeros_like(gt), "dis_flow": dis_flow(first, second)}
        for name, flow in flows.items():
            tallies[name].add(np.asarray(flow, np.float64), gt, arrays["valid"], arrays["noc_flow"], scale)
        ego_pred.append(prediction.ego_motion)
        ego_true.append(arrays["T_ego"])
    out = {"from_real.pairs": float(len(drives))}
    for name, tally in tallies.items():
        out.update(tally.result(f"from_real.{name}"))
    truth = np.stack(ego_true)
    out.update(ego_summary("from_real.model", np.stack(ego_pred), truth))
    out.update(ego_summary("from_real.zero_flow", np.broadcast_to(np.eye(4), truth.shape), truth))
    return out
