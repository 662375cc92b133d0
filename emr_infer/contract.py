"""The contract between an exported ONNX model and the runtime (names, shapes, units, metadata).

Written once here; ``export/`` writes models that satisfy it and
:class:`emr_infer.runtime.predictor.Predictor` refuses models that do not. All tensors are float32 with batch size 1 at the
model's fixed input size (H, W).

Inputs:
- ``image1``, ``image2``: (1, 3, H, W) RGB in [0, 1] (normalisation happens inside the graph).
- ``intrinsics``: (1, 4) fx, fy, cx, cy in pixels of the (H, W) model input.
- ``baseline``: (1,) metres, the stereo baseline that fixes the metric scale (KITTI 0.54).

Outputs (at the model input size; the runtime resizes back to the frames' size):
see :data:`OUTPUTS`.
"""

from __future__ import annotations

from dataclasses import dataclass

CONTRACT_VERSION = 1

INPUTS: tuple[str, ...] = ("image1", "image2", "intrinsics", "baseline")


@dataclass(frozen=True)
class OutputSpec:
    """One graph output: its name, shape after the batch axis, and unit."""

    name: str
    shape: str
    unit: str
    description: str


OUTPUTS: tuple[OutputSpec, ...] = (
    OutputSpec("depth1", "H,W", "m", "depth of frame 1"),
    OutputSpec("depth2", "H,W", "m", "depth of frame 2 (its own pixels)"),
    OutputSpec("disparity1", "H,W", "px", "fx*B/depth1 at the model input size"),
    OutputSpec("disparity2", "H,W", "px", "fx*B/depth of T*X, registered to frame 1 (KITTI disp_1)"),
    OutputSpec("se3_field", "H,W,4,4", "m", "per-pixel transform camera-1 -> camera-2 coordinates"),
    OutputSpec("ego_motion", "4,4", "m", "camera motion T_ego: static X2 = T_ego X1"),
    OutputSpec("rigidity", "H,W", "1", "probability that a pixel is static"),
    OutputSpec("flow", "H,W,2", "px", "optical flow (u, v) of frame-1 pixels"),
    OutputSpec("depth_change", "H,W", "m", "dD: frame-2 depth of the point seen at a frame-1 pixel minus D1"),
    OutputSpec("scene_flow", "H,W,3", "m", "T*X - X in camera-1 coordinates"),
)

OUTPUT_NAMES: tuple[str, ...] = tuple(o.name for o in OUTPUTS)

#: Keys of the ONNX ``metadata_props`` every exported model carries (values are strings;
#: the ``*_json`` ones hold JSON).
METADATA_KEYS: tuple[str, ...] = (
    "emr.contract_version",  # int, must equal CONTRACT_VERSION
    "emr.iters",  # int, unrolled recurrent iterations N
    "emr.input_width",  # int W
    "emr.input_height",  # int H
    "emr.outputs_json",  # list of {name, shape, unit}
    "emr.config_json",  # the model config the checkpoint was built from
    "emr.training_json",  # data, steps, loss settings of the checkpoint (or "untrained")
    "emr.precision",  # "fp32", "fp16" or "int8"
)
