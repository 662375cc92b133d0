"""Synthetic stereo driving scenes with exact ground truth, written in the KITTI layouts.

A world (:mod:`.world`: rigid bodies of planes, boxes, cylinders and spheres, a stereo rig on a
trajectory) is drawn at random for a seed (:mod:`.generate`, :mod:`.street`, :mod:`.traffic`,
:mod:`.trajectory`), ray cast exactly (:mod:`.raycast`), shaded with textures under a fixed
light (:mod:`.textures`, :mod:`.shading`, :mod:`.render`), and a pair of frames gives images
and exact ground truth (:mod:`.sample`), written as KITTI trees (:mod:`.layouts`,
:mod:`.exact`). ``emr synth`` is the command line over :mod:`.layouts`. The opt-in varied look
(:mod:`.variety`) draws a camera, street style and sun per drive and passes the images through a
real camera's response (:mod:`.camera_look`); the default kitti look is KITTI's rig.

``emr synth from-real`` (:mod:`.real_tree`) makes labelled pairs from real frames instead: a
frame's depth (:mod:`.real_depth`), a drawn camera motion and movers (:mod:`.real_draws`), and
frame t+1 forward-splatted with a z-buffer (:mod:`.splat`, :mod:`.real_pair`).

Typical in-process use::

    from emr_infer.synth import render_pair, scene_flow_world
    sample = render_pair(scene_flow_world(seed=0, index=3), frame=0, size_wh=(640, 192))
"""

from emr_infer.synth.generate import drive_world, scene_flow_world
from emr_infer.synth.layouts import write_odometry_tree, write_raw_tree, write_scene_flow_tree
from emr_infer.synth.sample import SynthSample, render_pair

__all__ = [
    "SynthSample",
    "drive_world",
    "render_pair",
    "scene_flow_world",
    "write_odometry_tree",
    "write_raw_tree",
    "write_scene_flow_tree",
]
