"""Ego-agent collisions: where rotated boxes overlap, and how they met.

Boxes are oriented rectangles given by a pose (x, y, yaw) of their centre and an
extent (length along the heading, width across it).

Definitions (the tests pin each of them down) are in the docstrings of
`physics.separating_axes.boxes_overlap` (touching boxes do not collide) and
`penetration_depth`, and here of `contact_point` and `classify_edges` (the
collision type, l5kit's rule).
"""

from __future__ import annotations

import enum

import flax.struct
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.physics import separating_axes

# Slack [m] for "corner lies inside the other box" and "edges cross": it keeps
# shared corners of coincident or nested boxes among the contact candidates. It
# only moves the contact point, never the overlap decision.
_CONTACT_TOLERANCE_M = 1e-4
_PARALLEL_EPS = 1e-9


class CollisionType(enum.IntEnum):
  """Where on the ego a collision happened."""

  NONE = 0
  FRONT = 1
  SIDE = 2
  REAR = 3


@flax.struct.dataclass
class Collisions:
  """Pairwise ego-agent collision results.

  Attributes:
    overlap: (..., A) bool, the ego box and agent box share positive area.
    depth: (..., A) penetration depth [m] (<= 0 where there is no overlap).
    contact_xy: (..., A, 2) contact point in the ego frame [m] (zeros where
      there is no overlap).
    kind: (..., A) int32 `CollisionType` by l5kit's edge rule (NONE where
      there is no overlap).
  """

  overlap: jnp.ndarray
  depth: jnp.ndarray
  contact_xy: jnp.ndarray
  kind: jnp.ndarray


def _inside_box(points, pose, extent):
  """(..., K) bool: points (..., K, 2) lie in the box (pose (..., 3)), with slack."""
  local = geometry.to_frame(points, pose[..., None, :])
  half = 0.5 * extent[..., None, :] + _CONTACT_TOLERANCE_M
  return jnp.all(jnp.abs(local) <= half, -1)


def _cross(u, v):
  return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _edge_crossings(corners_a, corners_b):
  """Crossing points of the 4 edges of each of two quadrilaterals.

  Args:
    corners_a: (..., 4, 2) polygon corners in order.
    corners_b: (..., 4, 2).

  Returns:
    points: (..., 16, 2) crossing of edge i of a with edge j of b at 4*i + j.
    valid: (..., 16) bool, the two segments cross (parallel pairs excluded).
  """
  start_a = corners_a[..., :, None, :]
  dir_a = (jnp.roll(corners_a, -1, axis=-2) - corners_a)[..., :, None, :]
  start_b = corners_b[..., None, :, :]
  dir_b = (jnp.roll(corners_b, -1, axis=-2) - corners_b)[..., None, :, :]
  denom = _cross(dir_a, dir_b)  # (..., 4, 4)
  parallel = jnp.abs(denom) < _PARALLEL_EPS
  safe = jnp.where(parallel, 1.0, denom)
  offset = start_b - start_a
  t = _cross(offset, dir_b) / safe
  u = _cross(offset, dir_a) / safe
  # Slack as a fraction of each edge so touching edges at a corner still count.
  slack_a = _CONTACT_TOLERANCE_M / jnp.maximum(
      jnp.linalg.norm(dir_a, axis=-1), 1e-6
  )
  slack_b = _CONTACT_TOLERANCE_M / jnp.maximum(
      jnp.linalg.norm(dir_b, axis=-1), 1e-6
  )
  valid = (
      ~parallel
      & (t >= -slack_a)
      & (t <= 1 + slack_a)
      & (u >= -slack_b)
      & (u <= 1 + slack_b)
  )
  points = start_a + t[..., None] * dir_a
  lead = points.shape[:-3]
  return points.reshape(lead + (16, 2)), valid.reshape(lead + (16,))


def contact_point(pose_a, extent_a, pose_b, extent_b):
  """Mean vertex of the intersection of two overlapping boxes.

  The mean of the vertices of the intersection polygon. For two convex polygons
  those vertices are the corners of either box that lie inside the other plus
  the crossings of their edges, so the point is computed with fixed shapes
  (4 + 4 + 16 candidates) and always lies inside the intersection.

  Args:
    pose_a: (..., 3), extent_a: (..., 2): first box.
    pose_b: (..., 3), extent_b: (..., 2): second box (broadcastable).

  Returns:
    (..., 2) the point in the frame the poses are given in; zeros where the
    boxes have no common point.
  """
  pose_a, pose_b = jnp.broadcast_arrays(pose_a, pose_b)
  extent_a, extent_b = jnp.broadcast_arrays(extent_a, extent_b)
  corners_a = geometry.box_corners(pose_a, extent_a)
  corners_b = geometry.box_corners(pose_b, extent_b)
  crossing, crossing_valid = _edge_crossings(corners_a, corners_b)
  candidates = jnp.concatenate(
      [corners_a, corners_b, crossing], -2
  )  # (..., 24, 2)
  valid = jnp.concatenate(
      [
          _inside_box(corners_a, pose_b, extent_b),
          _inside_box(corners_b, pose_a, extent_a),
          crossing_valid,
      ],
      -1,
  )
  weight = valid.astype(candidates.dtype)
  count = weight.sum(-1, keepdims=True)
  total = jnp.sum(candidates * weight[..., None], -2)
  return jnp.where(count > 0, total / jnp.maximum(count, 1.0), 0.0)


def classify_contact(contact_x, ego_length):
  """Former rule, kept for comparison: `CollisionType` of a contact at ego-frame
  x, by thirds of the ego length (FRONT if x > L/6, REAR if x < -L/6, else SIDE).
  Shapes (...). No metric uses it.
  """
  third = ego_length / 6.0
  return jnp.where(
      contact_x > third,
      CollisionType.FRONT,
      jnp.where(contact_x < -third, CollisionType.REAR, CollisionType.SIDE),
  ).astype(jnp.int32)


def segment_box_overlap_length(start, end, pose, extent):
  """Length of the part of segments that lies inside oriented boxes.

  Liang-Barsky clipping of the segment against the box's two slabs, in the box
  frame.

  Args:
    start: (..., 2) segment start, end: (..., 2) segment end.
    pose: (..., 3) box pose, extent: (..., 2) box (length, width); all in one
      frame and broadcastable.

  Returns:
    (...) length [m] of the segment inside the closed box (0 if it misses it).
  """
  start, end = geometry.to_frame(start, pose), geometry.to_frame(end, pose)
  direction = end - start
  half = 0.5 * extent
  parallel = jnp.abs(direction) < _PARALLEL_EPS
  safe = jnp.where(parallel, 1.0, direction)
  t_a, t_b = (-half - start) / safe, (half - start) / safe
  # A segment parallel to a slab is inside it everywhere or nowhere.
  inside = jnp.abs(start) <= half
  t_in = jnp.where(
      parallel, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t_a, t_b)
  )
  t_out = jnp.where(
      parallel, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t_a, t_b)
  )
  t_lo = jnp.maximum(0.0, t_in.max(-1))
  t_hi = jnp.minimum(1.0, t_out.min(-1))
  return jnp.maximum(t_hi - t_lo, 0.0) * jnp.linalg.norm(direction, axis=-1)


def ego_edge_overlaps(ego_extent, local_pose, extent):
  """Intersection lengths of the ego's edges with boxes given in the ego frame.

  Args:
    ego_extent: (..., 2) ego (length, width).
    local_pose: (..., 3) other boxes' poses in the ego frame.
    extent: (..., 2) their (length, width).

  Returns:
    (..., 4) lengths [m] along the front, rear, left and right edges (l5kit's
    order).
  """
  half_length, half_width = 0.5 * ego_extent[..., 0], 0.5 * ego_extent[..., 1]
  front_left = jnp.stack([half_length, half_width], -1)
  front_right = jnp.stack([half_length, -half_width], -1)
  rear_left = jnp.stack([-half_length, half_width], -1)
  rear_right = jnp.stack([-half_length, -half_width], -1)
  starts = jnp.stack([front_left, rear_left, front_left, front_right], -2)
  ends = jnp.stack([front_right, rear_right, rear_left, rear_right], -2)
  return segment_box_overlap_length(
      starts, ends, local_pose[..., None, :], extent[..., None, :]
  )


def classify_edges(edge_overlaps):
  """l5kit's `CollisionType` from (..., 4) front/rear/left/right edge lengths.

  Collision type, l5kit's rule (`l5kit.planning.utils.detect_collision`, the
  metric the study used): the edge of the ego box that has the longest
  intersection with the other box names the type: front edge -> FRONT, rear
  edge -> REAR, left or right edge -> SIDE. Ties go to the first of front,
  rear, left, right (numpy's argmax over l5kit's order), so a box lying wholly
  inside the ego, which meets no edge, is FRONT as in l5kit. A rear-ender
  driven by the ego is FRONT; being rear-ended is REAR; a sideswipe is SIDE
  even near a corner, as long as the box runs further along the side than
  across the end.
  """
  edge = jnp.argmax(edge_overlaps, axis=-1)
  by_edge = jnp.array(
      [
          CollisionType.FRONT,
          CollisionType.REAR,
          CollisionType.SIDE,
          CollisionType.SIDE,
      ],
      jnp.int32,
  )
  return by_edge[edge]


def ego_agent_collisions(
    ego_pose, ego_extent, agent_pose, agent_extent, agent_valid
) -> Collisions:
  """Collisions of the ego box with every valid agent box at one frame.

  Args:
    ego_pose: (..., 3) ego pose in the scene frame.
    ego_extent: (..., 2) ego (length, width).
    agent_pose: (..., A, 3) agent poses in the scene frame.
    agent_extent: (..., A, 2) agent (length, width).
    agent_valid: (..., A) bool; invalid slots never collide.

  Returns:
    `Collisions` with (..., A) fields, contact points in the ego frame.
  """
  ego_pose = jnp.asarray(ego_pose, jnp.float32)
  agent_pose = jnp.asarray(agent_pose, jnp.float32)
  ego_extent = jnp.asarray(ego_extent, jnp.float32)
  # Work in the ego frame: the contact point and its class are read there.
  local_agent = geometry.relative_pose(agent_pose, ego_pose[..., None, :])
  local_ego = jnp.zeros_like(ego_pose)[..., None, :]
  ego_box = ego_extent[..., None, :]
  depth = separating_axes.penetration_depth(
      local_ego, ego_box, local_agent, agent_extent, xp=jnp
  )
  overlap = (depth > 0.0) & agent_valid
  contact = contact_point(local_ego, ego_box, local_agent, agent_extent)
  contact = jnp.where(overlap[..., None], contact, 0.0)
  edges = ego_edge_overlaps(ego_box, local_agent, agent_extent)
  kind = jnp.where(overlap, classify_edges(edges), CollisionType.NONE).astype(
      jnp.int32
  )
  return Collisions(overlap=overlap, depth=depth, contact_xy=contact, kind=kind)


def first_contact(collisions: Collisions):
  """The deepest of the simultaneous collisions at a frame.

  Args:
    collisions: `Collisions` with (..., A) fields.

  Returns:
    collided: (...) bool, any agent overlaps the ego.
    agent: (...) int32 slot of the deepest overlap (0 where none).
    kind: (...) int32 `CollisionType` of that overlap (NONE where none).
  """
  depth = jnp.where(collisions.overlap, collisions.depth, -jnp.inf)
  agent = jnp.argmax(depth, axis=-1).astype(jnp.int32)
  collided = collisions.overlap.any(-1)
  kind = jnp.take_along_axis(collisions.kind, agent[..., None], -1)[..., 0]
  return (
      collided,
      jnp.where(collided, agent, 0),
      jnp.where(collided, kind, CollisionType.NONE).astype(jnp.int32),
  )
