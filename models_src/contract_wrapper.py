"""The exported graph's forward: contract inputs in, contract outputs out, N iterations unrolled.

:class:`ContractWrapper` is what ``torch.onnx.export`` traces. Its forward takes the four
inputs of :data:`emr_infer.contract.INPUTS` (batch 1, a fixed size) and returns the tensors of
:data:`emr_infer.contract.OUTPUT_NAMES` in that order. ``iters`` is a Python int, so tracing
unrolls exactly that many refinement iterations (no ``Loop`` node, no early exit).

One output is derived here rather than taken from the model: the contract's ``disparity2`` is
``fx B / Z(T X)`` registered to frame 1 (KITTI's ``disp_1``), while
:class:`models_src.model.EMROutput.disparity2` is frame 2's own disparity map.
"""

from __future__ import annotations

import torch
from torch import nn

from emr_infer.contract import OUTPUT_NAMES, OUTPUTS
from emr_infer.geometry.motion import MIN_DEPTH


def registered_disparity(depth1: torch.Tensor, depth_change: torch.Tensor, fx: torch.Tensor,
                         baseline: torch.Tensor, *, min_depth: float = MIN_DEPTH) -> torch.Tensor:
    """Frame-2 disparity of the point seen at each frame-1 pixel, ``fx B / (D1 + dD)``.

    Same rule as :func:`emr_infer.geometry.motion.motion_from_se3_field`: 0 (invalid) where
    the registered depth is not above ``min_depth``.

    Args:
        depth1: (B, H, W) metres.
        depth_change: (B, H, W) metres, ``Z(T X) - D1``.
        fx: (B,) pixels at H x W.
        baseline: (B,) metres.
        min_depth: metres.

    Returns:
        (B, H, W) pixels at H x W.
    """
    registered = depth1 + depth_change
    valid = registered > min_depth
    safe = torch.where(valid, registered, 1.0)
    disparity = (fx * baseline)[:, None, None] / safe
    return torch.where(valid, disparity, 0.0)


def contract_shape(name: str, size_wh: tuple[int, int]) -> tuple[int, ...]:
    """Shape (1, ...) of contract output ``name`` at model input size (W, H)."""
    width, height = size_wh
    spec = next(o for o in OUTPUTS if o.name == name)
    dims = {"H": height, "W": width}
    return (1, *(dims[d] if d in dims else int(d) for d in spec.shape.split(",")))


class ContractWrapper(nn.Module):
    """An :class:`~models_src.model.EMRModel` seen through the export contract.

    Args:
        model: the network (put in eval mode by the caller).
        iters: refinement iterations N baked into the graph.
    """

    def __init__(self, model: nn.Module, iters: int) -> None:
        super().__init__()
        if int(iters) < 1:
            raise ValueError(f"iters must be at least 1, got {iters}")
        self.model = model
        self.iters = int(iters)

    def forward(self, image1: torch.Tensor, image2: torch.Tensor, intrinsics: torch.Tensor,
                baseline: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Contract outputs of a pair.

        Args:
            image1, image2: (1, 3, H, W) RGB in [0, 1].
            intrinsics: (1, 4) fx, fy, cx, cy pixels at H x W.
            baseline: (1,) metres.

        Returns:
            The tensors of :data:`emr_infer.contract.OUTPUT_NAMES`, in that order.
        """
        out = self.model(image1, image2, intrinsics, baseline, self.iters)
        values = {name: getattr(out, name) for name in OUTPUT_NAMES}
        values["disparity2"] = registered_disparity(out.depth1, out.depth_change, intrinsics[:, 0],
                                                    baseline)
        return tuple(values[name] for name in OUTPUT_NAMES)
