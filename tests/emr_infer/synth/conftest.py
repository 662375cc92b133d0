"""Shared synthetic samples (rendered once per test session, small sizes)."""

import pytest

from emr_infer.synth.generate import scene_flow_world
from emr_infer.synth.sample import render_pair

#: Small image size of the fast tests (W, H).
SIZE = (416, 128)
#: (seed, index, look) of the scene-flow pairs the checks run on. The varied pairs have a
#: dashcam (1, 1: with pedestrians) and a nuScenes-like camera (2, 1: low sun) on other streets.
PAIRS = [(0, 0, "kitti"), (0, 1, "kitti"), (3, 2, "kitti"), (7, 5, "kitti"), (1, 1, "varied"), (2, 1, "varied")]


@pytest.fixture(scope="session")
def samples():
    """(seed, index, look) -> (world, SynthSample) at SIZE (the renders, before any camera look)."""
    out = {}
    for seed, index, look in PAIRS:
        world = scene_flow_world(seed, index, look)
        out[(seed, index, look)] = (world, render_pair(world, 0, SIZE))
    return out
