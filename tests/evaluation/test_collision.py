"""Exact-value tests of rotated-box overlap (physics.separating_axes, as
closed loop runs it: jitted jnp) and collision classification."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax import geometry
from avplan_jax.data import structs
from avplan_jax.evaluation import collision
from avplan_jax.physics import separating_axes

SQUARE = np.array([2.0, 2.0], np.float32)
EGO = np.array([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], np.float32)
CAR = np.array([4.5, 1.9], np.float32)

# Jitted once per shape: eager op-by-op dispatch would dominate the test time.
penetration_depth = jax.jit(
    functools.partial(separating_axes.penetration_depth, xp=jnp)
)
boxes_overlap = jax.jit(
    functools.partial(separating_axes.boxes_overlap, xp=jnp)
)
contact_point = jax.jit(collision.contact_point)
ego_agent_collisions = jax.jit(collision.ego_agent_collisions)


def pose(x, y, yaw=0.0):
  return np.array([x, y, yaw], np.float32)


def test_corners_counter_clockwise_from_front_left():
  corners = geometry.box_corners(
      pose(1.0, 2.0, math.pi / 2), np.array([4.0, 2.0])
  )
  # Facing +y: the front is at y = 4, the left side at x = 0.
  np.testing.assert_allclose(
      corners, [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-6
  )


def test_touching_edges_and_corners_do_not_collide():
  box = np.array([4.0, 2.0], np.float32)
  # Edge to edge: centres 4 m apart along x, half lengths 2 + 2.
  assert penetration_depth(pose(0, 0), box, pose(4, 0), box) == 0.0
  assert not boxes_overlap(pose(0, 0), box, pose(4, 0), box)
  # Corner to corner.
  assert not boxes_overlap(pose(0, 0), box, pose(4, 2), box)
  # 10 cm further in, they overlap by 10 cm.
  depth = penetration_depth(pose(0, 0), box, pose(3.9, 0), box)
  np.testing.assert_allclose(depth, 0.1, atol=1e-6)
  assert boxes_overlap(pose(0, 0), box, pose(3.9, 0), box)


def _aabb_overlap(pose_a, extent_a, pose_b, extent_b):
  ca = np.asarray(geometry.box_corners(pose_a, extent_a))
  cb = np.asarray(geometry.box_corners(pose_b, extent_b))
  return bool(np.all(ca.min(0) < cb.max(0)) and np.all(cb.min(0) < ca.max(0)))


def test_rotated_box_near_corner_separated_although_aabbs_overlap():
  # A 2x2 square turned 45 deg at (2.3, 2.3) faces the unit square's corner
  # with an edge: the gap along the diagonal axis is 2.3*sqrt2 - (sqrt2 + 1).
  far_diamond = pose(2.3, 2.3, math.pi / 4)
  assert _aabb_overlap(pose(0, 0), SQUARE, far_diamond, SQUARE)
  depth = penetration_depth(pose(0, 0), SQUARE, far_diamond, SQUARE)
  np.testing.assert_allclose(depth, 1.0 - 1.3 * math.sqrt(2.0), atol=1e-5)
  assert not boxes_overlap(pose(0, 0), SQUARE, far_diamond, SQUARE)


def test_rotated_corner_poking_in_overlaps():
  # The diamond's corner at x = 1.5 - sqrt2 is inside the square; the x axis is
  # the least-overlapping one: 1 + sqrt2 - 1.5.
  diamond = pose(1.5, 0.0, math.pi / 4)
  depth = penetration_depth(pose(0, 0), SQUARE, diamond, SQUARE)
  np.testing.assert_allclose(depth, 1.0 + math.sqrt(2.0) - 1.5, atol=1e-5)
  assert boxes_overlap(diamond, SQUARE, pose(0, 0), SQUARE)


def test_nested_box_collides_and_contact_is_its_centre():
  inner, inner_extent = pose(0.5, 0.2, 0.3), np.array([1.0, 0.5], np.float32)
  box = np.array([4.0, 2.0], np.float32)
  assert boxes_overlap(pose(0, 0), box, inner, inner_extent)
  assert boxes_overlap(inner, inner_extent, pose(0, 0), box)
  contact = contact_point(pose(0, 0), box, inner, inner_extent)
  np.testing.assert_allclose(contact, [0.5, 0.2], atol=1e-5)


def test_far_boxes_depth_is_minus_the_widest_gap():
  # Gaps: 100 - 2 along x, 50 - 2 along y; the x axis separates them most.
  depth = penetration_depth(pose(0, 0), SQUARE, pose(100, 50), SQUARE)
  np.testing.assert_allclose(depth, -98.0)


def _ego_frame_to_scene(x, y):
  # Ego at (10, 5) facing +y: ego-frame (x, y) is scene (10 - y, 5 + x).
  return 10.0 - y, 5.0 + x


EGO_POSE = pose(10.0, 5.0, math.pi / 2)


@pytest.mark.parametrize(
    "ego_x, ego_y, agent_yaw, kind, contact",
    [
        # Parked across the ego's path 3 m ahead: overlap x in [2.05, 2.435].
        (3.0, 0.0, 0.0, collision.CollisionType.FRONT, (2.2425, 0.0)),
        (-3.0, 0.0, 0.0, collision.CollisionType.REAR, (-2.2425, 0.0)),
        # Alongside, parallel, 1.8 m to the left: overlap y in [0.85, 0.925].
        (0.0, 1.8, math.pi / 2, collision.CollisionType.SIDE, (0.0, 0.8875)),
    ],
)
def test_collision_type_from_contact_in_ego_frame(
    ego_x, ego_y, agent_yaw, kind, contact
):
  x, y = _ego_frame_to_scene(ego_x, ego_y)
  result = ego_agent_collisions(
      EGO_POSE, EGO, pose(x, y, agent_yaw)[None], CAR[None], np.array([True])
  )
  assert result.overlap[0]
  assert result.kind[0] == kind
  np.testing.assert_allclose(result.contact_xy[0], contact, atol=1e-4)


def test_classify_contact_thirds_former_rule():
  length = 6.0
  kinds = collision.classify_contact(
      jnp.array([1.01, 0.99, -0.99, -1.01]), length
  )
  np.testing.assert_array_equal(kinds, [1, 2, 2, 3])


def _kind(ego_x, ego_y, agent_yaw_in_ego_frame, extent=CAR):
  x, y = _ego_frame_to_scene(ego_x, ego_y)
  result = ego_agent_collisions(
      EGO_POSE,
      EGO,
      pose(x, y, math.pi / 2 + agent_yaw_in_ego_frame)[None],
      np.asarray(extent, np.float32)[None],
      np.array([True]),
  )
  assert result.overlap[0]
  return collision.CollisionType(int(result.kind[0]))


def test_sideswipe_along_left_edge_near_front_is_side():
  # Parallel car 1.7 m left, 1.6 m ahead: it covers x in [-0.65, 2.435] of the
  # left edge (3.085 m) and y in [0.75, 0.925] of the front edge (0.175 m). The
  # contact point's x is ~0.89 > L/6, so the former thirds rule said FRONT.
  assert _kind(1.6, 1.7, 0.0) == collision.CollisionType.SIDE
  assert _kind(1.6, -1.7, 0.0) == collision.CollisionType.SIDE
  assert _kind(-1.6, 1.7, 0.0) == collision.CollisionType.SIDE


def test_box_across_front_edge_is_front_and_behind_is_rear():
  # Crossing car 2.5 m ahead, off centre: the whole front edge (1.85 m) is in
  # it, each side edge only for x in [1.55, 2.435] (0.885 m).
  assert _kind(2.5, 0.6, math.pi / 2) == collision.CollisionType.FRONT
  # A follower overlapping the rear edge by 0.3 m, slightly offset.
  assert _kind(-4.38, 0.4, 0.0) == collision.CollisionType.REAR
  # A wide box covering the front half: its left/right edge overlap (3.185 m)
  # beats the front edge (1.85 m), so l5kit calls it SIDE.
  assert _kind(1.0, 0.0, math.pi / 2, extent=(10.0, 3.5)) == (
      collision.CollisionType.SIDE
  )


def test_box_inside_ego_meets_no_edge_and_is_front_as_in_l5kit():
  assert (
      _kind(0.3, 0.1, 0.2, extent=(1.0, 0.5)) == collision.CollisionType.FRONT
  )


def test_segment_box_overlap_length_exact():
  box_pose, box = pose(1.0, 0.0, 0.0), np.array([2.0, 4.0], np.float32)
  length = jax.jit(collision.segment_box_overlap_length)
  # Vertical segment through the box: y in [-2, 2].
  np.testing.assert_allclose(
      length(np.array([1.5, -5.0]), np.array([1.5, 5.0]), box_pose, box),
      4.0,
      atol=1e-5,
  )
  # Diagonal from the centre out through the corner (2, 2): sqrt(2).
  np.testing.assert_allclose(
      length(np.array([1.0, 0.0]), np.array([4.0, 3.0]), box_pose, box),
      math.sqrt(2.0),
      atol=1e-5,
  )
  # Parallel to an edge, outside; and a segment ending before the box.
  assert (
      length(np.array([-1.0, 2.5]), np.array([3.0, 2.5]), box_pose, box) == 0.0
  )
  assert (
      length(np.array([-3.0, 0.0]), np.array([-0.5, 0.0]), box_pose, box) == 0.0
  )


def _sampled_edge_lengths(agent_pose, agent_extent, samples=2001):
  """Independent reference: fraction of points on each ego edge inside the box."""
  hl, hw = EGO / 2
  edges = [
      ((hl, hw), (hl, -hw)),
      ((-hl, hw), (-hl, -hw)),
      ((hl, hw), (-hl, hw)),
      ((hl, -hw), (-hl, -hw)),
  ]
  t = np.linspace(0.0, 1.0, samples)[:, None]
  c, s = math.cos(agent_pose[2]), math.sin(agent_pose[2])
  lengths = []
  for a, b in edges:
    a, b = np.array(a), np.array(b)
    points = a + t * (b - a) - agent_pose[:2]
    local = np.stack(
        [
            c * points[:, 0] + s * points[:, 1],
            -s * points[:, 0] + c * points[:, 1],
        ],
        -1,
    )
    inside = np.all(np.abs(local) <= agent_extent / 2, -1)
    lengths.append(inside.mean() * np.linalg.norm(b - a))
  return np.array(lengths)


def test_edge_rule_matches_sampled_reference_on_random_collisions():
  rng = np.random.default_rng(3)
  agents = np.concatenate(
      [
          rng.uniform(-5, 5, (200, 1)),
          rng.uniform(-3, 3, (200, 1)),
          rng.uniform(-math.pi, math.pi, (200, 1)),
      ],
      -1,
  )
  agents = agents.astype(np.float32)
  extents = np.tile(CAR, (200, 1))
  result = ego_agent_collisions(
      pose(0, 0), EGO, agents, extents, np.ones(200, bool)
  )
  edges = np.asarray(
      jax.jit(collision.ego_edge_overlaps)(
          np.broadcast_to(EGO, (200, 2)), agents, extents
      )
  )
  checked = 0
  for i in np.flatnonzero(np.asarray(result.overlap)):
    reference = _sampled_edge_lengths(agents[i], CAR)
    np.testing.assert_allclose(edges[i], reference, atol=0.01)
    ordered = np.sort(reference)
    if ordered[-1] - ordered[-2] > 0.02:  # a clear winner: the type is certain
      expected = [1, 3, 2, 2][int(np.argmax(reference))]
      assert int(result.kind[i]) == expected, i
      checked += 1
  assert checked > 50


def test_first_contact_picks_deepest_valid_agent():
  agents = np.stack(
      [pose(0.0, 0.0), pose(1.5, 0.0), pose(1.0, 0.0), pose(50, 0)]
  )
  extents = np.tile(SQUARE, (4, 1))
  valid = np.array([False, True, True, True])  # slot 0 (deepest) is padding
  result = ego_agent_collisions(pose(0, 0), SQUARE, agents, extents, valid)
  np.testing.assert_array_equal(result.overlap, [False, True, True, False])
  np.testing.assert_array_equal(np.asarray(result.kind)[[0, 3]], [0, 0])
  collided, agent, kind = collision.first_contact(result)
  assert collided and agent == 2 and kind == collision.CollisionType.FRONT
  none = collision.first_contact(
      ego_agent_collisions(
          pose(0, 0), SQUARE, agents[3:], extents[3:], valid[3:]
      )
  )
  assert (
      not none[0] and none[1] == 0 and none[2] == collision.CollisionType.NONE
  )


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_jit_and_batch_dims(lead):
  rng = np.random.default_rng(0)
  ego = np.broadcast_to(pose(0, 0, 0.2), lead + (3,))
  agents = rng.uniform(-4, 4, lead + (5, 3)).astype(np.float32)
  extents = np.broadcast_to(CAR, lead + (5, 2))
  valid = np.ones(lead + (5,), bool)
  jitted = jax.jit(collision.ego_agent_collisions)(
      ego, np.broadcast_to(EGO, lead + (2,)), agents, extents, valid
  )
  assert jitted.overlap.shape == lead + (5,)
  assert jitted.contact_xy.shape == lead + (5, 2)
  # Batched results equal one-pair calls.
  flat_agents = agents.reshape(-1, 3)
  flat_overlap = np.asarray(jitted.overlap).reshape(-1)
  for i, agent in enumerate(flat_agents):
    single = boxes_overlap(
        jnp.zeros(3) + jnp.array([0, 0, 0.2]), EGO, agent, CAR
    )
    assert bool(single) == flat_overlap[i]
  collided, _, _ = jax.jit(collision.first_contact)(jitted)
  assert collided.shape == lead
