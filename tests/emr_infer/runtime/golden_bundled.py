"""Golden outputs of the bundled default model on the shipped KITTI pair 000000.

``compute()`` runs the bundled model (``Predictor()``, no ``--model``) on
``samples/kitti/scene_flow_2015/training/image_2/000000_10.png`` and ``000000_11.png`` with the
2011_09_26 camera-2 calibration and returns the raw outputs at the model size plus a few
full-resolution summaries. ``test_bundled_model.py`` compares them with the stored
``golden_bundled_000000.npz``, which also records the model file's SHA-256: a new bundled model
needs a deliberate new golden file, written by

    python -m tests.emr_infer.runtime.golden_bundled
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from emr_infer.kitti.calib import raw_calib_for_width
from emr_infer.runtime.predictor import DEFAULT_MODEL, Predictor

SAMPLES = Path(__file__).resolve().parents[3] / "samples" / "kitti" / "scene_flow_2015" / "training" / "image_2"
PAIR = (SAMPLES / "000000_10.png", SAMPLES / "000000_11.png")
GOLDEN = Path(__file__).with_name("golden_bundled_000000.npz")
ROOT = Path(__file__).resolve().parents[3]
#: The torch weights the bundled model was exported from (see MODEL.md): the compact_v2 run's
#: packed checkpoint at the end of run r20 (step 3300), which later periods replace in the tree,
#: so read from the commit that holds it.
WEIGHTS_COMMIT, WEIGHTS_PATH = "30b4ecaee293", "docs/training/compact_v2/last.pt"

#: Model-size outputs kept in the golden file.
KEPT = ("depth1", "disparity2", "flow", "rigidity", "depth_change", "ego_motion")


def restore_weights(folder: Path) -> Path | None:
    """The bundled model's torch weights written into ``folder`` from git history, or None
    when this checkout has no git history holding them."""
    try:
        data = subprocess.run(["git", "show", f"{WEIGHTS_COMMIT}:{WEIGHTS_PATH}"], cwd=ROOT,
                              capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    path = folder / "final.pt"
    path.write_bytes(data)
    return path


class _RecordingPredictor(Predictor):
    """A Predictor that keeps the model-size outputs of its last graph run."""

    def run(self, *args, **kwargs):
        self.last_raw = super().run(*args, **kwargs)
        return self.last_raw


def compute() -> dict[str, np.ndarray]:
    """The bundled model's outputs on the sample pair (single-threaded, CPU): one predict(),
    its model-size graph outputs and summaries of its full-resolution outputs."""
    predictor = _RecordingPredictor(threads=1, providers=["cpu"])
    prediction = predictor.predict(*PAIR, intrinsics=raw_calib_for_width(1242).intrinsics(2), baseline=0.54)
    values = {name: predictor.last_raw[name] for name in KEPT}
    values["full_median_depth"] = np.float64(np.median(prediction.depth1))
    values["full_mean_flow"] = prediction.flow.reshape(-1, 2).mean(axis=0).astype(np.float64)
    values["full_ego_motion"] = prediction.ego_motion.astype(np.float64)
    values["model_sha256"] = np.array(predictor.info.sha256)
    training = predictor.info.training
    values["training_steps"] = np.int64(training.get("steps", 0) if isinstance(training, dict) else 0)
    return values


def main() -> None:
    values = compute()
    np.savez_compressed(GOLDEN, **values)
    print(f"wrote {GOLDEN} for {DEFAULT_MODEL.name} ({values['model_sha256']})")


if __name__ == "__main__":
    main()
