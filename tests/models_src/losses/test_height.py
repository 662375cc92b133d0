"""The camera-height scale term: hand-built road planes with known heights."""

from __future__ import annotations

import math

import pytest
import torch

from models_src.losses.height import camera_height_loss, region_log_heights, trimmed_mean

FY, CY = 100.0, 20.0
K = torch.tensor([[100.0, FY, 40.0, CY]])


def road(height: float, rows: int = 48, cols: int = 80) -> torch.Tensor:
    """(1, rows, cols) depth of a flat road ``height`` below a level camera (rows below cy;
    the rows above, never in the region, at 50 m)."""
    v = torch.arange(rows, dtype=torch.float32)[:, None].expand(rows, cols)
    depth = torch.where(v > CY, height * FY / (v - CY).clamp_min(1e-6), torch.full_like(v, 50.0))
    return depth[None]


def test_a_road_at_the_known_height_costs_nothing():
    loss = camera_height_loss(road(1.65), K, torch.tensor([1.65]))
    assert loss.item() == pytest.approx(0.0, abs=1e-5)


def test_a_depth_map_off_by_a_scale_costs_the_log_of_it():
    # Depth twice too far: every road point lies 3.3 m below the camera, |log 2| = 0.6931.
    loss = camera_height_loss(2.0 * road(1.65), K, torch.tensor([1.65]))
    assert loss.item() == pytest.approx(math.log(2.0), rel=1e-5)
    # Row 47 of a 48-row map: Y = (47 - 20) * Z / 100; Z = 1.5 * 100 / 27 = 5.556 m gives 1.5 m.
    assert road(1.5)[0, 47, 0].item() == pytest.approx(5.5556, rel=1e-4)
    loss = camera_height_loss(road(1.5), K, torch.tensor([1.65]))
    assert loss.item() == pytest.approx(abs(math.log(1.5 / 1.65)), rel=1e-4)


def test_the_region_is_the_bottom_rows_and_middle_columns():
    depth = road(1.65)
    log_y, valid = region_log_heights(depth, K)
    assert log_y.shape == (1, 6 * 40)  # 48 / 8 rows, 80 / 2 columns
    assert valid.all()
    # A car filling the image's top and its sides does not enter the region.
    depth[:, :40] = 3.0
    depth[:, :, :20] = 3.0
    depth[:, :, 60:] = 3.0
    assert camera_height_loss(depth, K, torch.tensor([1.65])).item() == pytest.approx(0, abs=1e-5)


def test_the_trimmed_mean_ignores_a_quarter_at_each_end():
    values = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]])
    valid = torch.ones_like(values, dtype=torch.bool)
    assert trimmed_mean(values, valid).item() == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    valid[0, 7] = False  # 7 valid: floor(1.75) = 1 off each end -> 2..6
    assert trimmed_mean(values, valid).item() == pytest.approx(4.0)
    assert trimmed_mean(values, torch.zeros_like(valid)).item() == 0.0


def test_an_object_in_part_of_the_region_moves_it_little():
    depth = road(1.65)
    depth[:, 42:, 20:30] = 2.0  # a near box over a quarter of the region's columns
    loss = camera_height_loss(depth, K, torch.tensor([1.65]))
    assert loss.item() < 0.05


def test_unknown_heights_do_not_count_and_gradients_reach_the_depth():
    depth = torch.cat([2.0 * road(1.65), road(1.65)]).requires_grad_()
    loss = camera_height_loss(depth, K.repeat(2, 1), torch.tensor([1.65, 0.0]))
    assert loss.item() == pytest.approx(math.log(2.0), rel=1e-5)
    loss.backward()
    assert depth.grad[0].abs().sum() > 0 and depth.grad[1].abs().sum() == 0
    # Lowering the too-far depth lowers the loss: the gradient is positive there.
    assert (depth.grad[0] >= 0).all()
    none = camera_height_loss(depth, K.repeat(2, 1), torch.zeros(2))
    assert none.item() == 0.0 and none.requires_grad
