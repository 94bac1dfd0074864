"""Which of the simulated road users overlap: a neighbour search and SAT.

Used to check that simulated road users never overlap (tests, statistics). The
overlap test itself is `physics/separating_axes.py` (shared with closed loop's
collisions), here in numpy float64.
"""

from __future__ import annotations

import numpy as np
from scipy import spatial

from avplan_jax.physics import separating_axes


def overlapping_pairs(
    xy: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    margin: float = 0.0,
) -> np.ndarray:
  """(k, 2) index pairs i < j of overlapping boxes among n boxes (n,) arrays."""
  if len(xy) < 2:
    return np.zeros((0, 2), np.int64)
  reach = float(np.hypot(length, width).max())
  pairs = spatial.cKDTree(xy).query_pairs(reach, output_type="ndarray")
  if len(pairs) == 0:
    return np.zeros((0, 2), np.int64)
  pose = np.concatenate([xy, yaw[:, None]], -1)
  extent = np.stack([length, width], -1)
  a, b = pairs[:, 0], pairs[:, 1]
  hit = separating_axes.boxes_overlap(
      pose[a], extent[a], pose[b], extent[b], xp=np, margin=margin
  )
  return pairs[hit]
