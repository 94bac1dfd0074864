"""Planar rigid transforms between the scene frame and an ego frame.

A pose is (x, y, yaw): position [m] and heading [rad, counter-clockwise from +x].
All functions are pure jnp, accept any leading batch dimensions and broadcast the
pose against the points (points (..., 2) with pose (..., 3) of matching or
broadcastable leading dimensions).
"""

from __future__ import annotations

import jax.numpy as jnp


def wrap_angle(angle):
  """Wraps angles to [-pi, pi). Shape preserved."""
  return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def to_frame(points, pose):
  """Expresses scene-frame points in the frame of `pose`.

  Args:
    points: (..., 2) points in the scene frame [m].
    pose: (..., 3) frame pose (x, y, yaw) in the scene frame, broadcastable to the
      points' leading dimensions.

  Returns:
    (..., 2) points in the frame of `pose`.
  """
  delta = points - pose[..., :2]
  c, s = jnp.cos(pose[..., 2:3]), jnp.sin(pose[..., 2:3])
  return jnp.concatenate(
      [
          c * delta[..., :1] + s * delta[..., 1:],
          -s * delta[..., :1] + c * delta[..., 1:],
      ],
      axis=-1,
  )


def from_frame(points, pose):
  """Inverse of `to_frame`: (..., 2) points in the frame of `pose` -> scene."""
  c, s = jnp.cos(pose[..., 2:3]), jnp.sin(pose[..., 2:3])
  x, y = points[..., :1], points[..., 1:]
  return (
      jnp.concatenate([c * x - s * y, s * x + c * y], axis=-1) + pose[..., :2]
  )


def rotate(vectors, yaw):
  """Rotates (..., 2) vectors by (...,) yaw [rad]; broadcasting as in `to_frame`."""
  c, s = jnp.cos(yaw)[..., None], jnp.sin(yaw)[..., None]
  x, y = vectors[..., :1], vectors[..., 1:]
  return jnp.concatenate([c * x - s * y, s * x + c * y], axis=-1)


def compose(pose_a, pose_b):
  """Pose b given in frame a -> pose b in the frame a is expressed in. (..., 3)."""
  xy = from_frame(pose_b[..., :2], pose_a)
  yaw = wrap_angle(pose_a[..., 2] + pose_b[..., 2])
  return jnp.concatenate([xy, yaw[..., None]], axis=-1)


def relative_pose(pose, frame):
  """Pose (..., 3) in the scene frame -> the same pose in the frame of `frame`."""
  xy = to_frame(pose[..., :2], frame)
  yaw = wrap_angle(pose[..., 2] - frame[..., 2])
  return jnp.concatenate([xy, yaw[..., None]], axis=-1)


def box_corners(pose, extent):
  """Corners of oriented boxes, counter-clockwise from front-left.

  Args:
    pose: (..., 3) box centre and heading (x, y, yaw).
    extent: (..., 2) (length, width) [m].

  Returns:
    (..., 4, 2) corners: front-left, rear-left, rear-right, front-right.
  """
  signs = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
  local = 0.5 * extent[..., None, :] * signs  # (..., 4, 2)
  return from_frame(local, pose[..., None, :])
