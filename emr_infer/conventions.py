"""The conventions of emr, written once (see README "Conventions").

- Frames: a transform ``T_1to2`` maps camera-1 coordinates of a point to camera-2 coordinates,
  ``X2 = T @ X1``. For a static point ``T = T_ego``. The pose of camera 2 in camera-1
  coordinates is ``inv(T_ego)``, so a trajectory chains as
  ``pose[k+1] = pose[k] @ inv(T_ego(k -> k+1))`` (KITTI pose files hold camera-to-world 3x4).
- Twists are ordered ``[tau, phi]`` (translation part first, as RAFT-3D/lietorch); the
  translation part of ``log(T)`` is ``V(phi)^-1 t``, not ``t``.
- Updates are left-multiplied: ``T <- exp(dx) @ T``.
- Pixel centres sit on integer coordinates (u = 0..W-1, v = 0..H-1).
- Resizing uses half-pixel sampling (``cv2.resize``, ``align_corners=False``): intrinsics
  scale as ``f' = s f`` and ``c' = (c + 0.5) s - 0.5``.
- Flow and disparity are in pixels of the image they refer to; depth and scene flow are metric.
"""

#: KITTI's nominal stereo baseline in metres, used by every published self-supervised method.
KITTI_BASELINE = 0.54
#: Height of KITTI's cameras above the road in metres (the rig's published setup).
KITTI_CAMERA_HEIGHT = 1.65
#: Depth clamp used by the KITTI scene-flow and Eigen evaluations, metres.
MIN_EVAL_DEPTH = 1e-3
MAX_EVAL_DEPTH = 80.0
