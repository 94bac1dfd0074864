"""The ego's box against every nearby object's box in a synthetic scene log."""

import numpy as np

from avplan_jax.physics import separating_axes


def ego_overlaps_nearby(log, scene: int, ego_extent, radius_m: float = 20.0):
  """Overlaps of the ego with the objects within `radius_m` of it.

  Args:
    log: a simulator log (ego_xy/yaw (S, F, ...), object_xy/yaw/present
      (S, F, N, ...), object_extent (S, N, >= 2)).
    scene: the scene index s.
    ego_extent: (2,) ego (length, width) [m].
    radius_m: centre distance below which a pair is checked.

  Returns:
    (hits, frame, obj): (K,) bool overlap, and the frame and object index of
    each of the K checked pairs.
  """
  ego_pose = np.concatenate(
      [log.ego_xy[scene], log.ego_yaw[scene][:, None]], -1
  )
  near = log.object_present[scene] & (
      np.linalg.norm(log.object_xy[scene] - log.ego_xy[scene][:, None], axis=-1)
      < radius_m
  )
  frame, obj = np.nonzero(near)
  other_pose = np.concatenate(
      [
          log.object_xy[scene, frame, obj],
          log.object_yaw[scene, frame, obj][:, None],
      ],
      -1,
  )
  hits = separating_axes.boxes_overlap(
      ego_pose[frame],
      np.asarray(ego_extent),
      other_pose,
      log.object_extent[scene, obj, :2],
      xp=np,
  )
  return hits, frame, obj
