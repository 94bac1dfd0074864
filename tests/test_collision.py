"""Exact-value tests of rotated-box overlap and collision classification."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import structs
from avplan_jax.evaluation import collision

SQUARE = np.array([2.0, 2.0], np.float32)
EGO = np.array([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], np.float32)
CAR = np.array([4.5, 1.9], np.float32)

# Jitted once per shape: eager op-by-op dispatch would dominate the test time.
penetration_depth = jax.jit(collision.penetration_depth)
boxes_overlap = jax.jit(collision.boxes_overlap)
contact_point = jax.jit(collision.contact_point)
ego_agent_collisions = jax.jit(collision.ego_agent_collisions)


def pose(x, y, yaw=0.0):
  return np.array([x, y, yaw], np.float32)


def test_corners_counter_clockwise_from_front_left():
  corners = collision.box_corners(pose(1.0, 2.0, math.pi / 2), np.array([4.0, 2.0]))
  # Facing +y: the front is at y = 4, the left side at x = 0.
  np.testing.assert_allclose(corners, [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-6)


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
  ca = np.asarray(collision.box_corners(pose_a, extent_a))
  cb = np.asarray(collision.box_corners(pose_b, extent_b))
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


@pytest.mark.parametrize("ego_x, ego_y, agent_yaw, kind, contact", [
    # Parked across the ego's path 3 m ahead: overlap x in [2.05, 2.435].
    (3.0, 0.0, 0.0, collision.CollisionType.FRONT, (2.2425, 0.0)),
    (-3.0, 0.0, 0.0, collision.CollisionType.REAR, (-2.2425, 0.0)),
    # Alongside, parallel, 1.8 m to the left: overlap y in [0.85, 0.925].
    (0.0, 1.8, math.pi / 2, collision.CollisionType.SIDE, (0.0, 0.8875)),
])
def test_collision_type_from_contact_in_ego_frame(ego_x, ego_y, agent_yaw, kind,
                                                 contact):
  x, y = _ego_frame_to_scene(ego_x, ego_y)
  result = ego_agent_collisions(
      EGO_POSE, EGO, pose(x, y, agent_yaw)[None], CAR[None], np.array([True]))
  assert result.overlap[0]
  assert result.kind[0] == kind
  np.testing.assert_allclose(result.contact_xy[0], contact, atol=1e-4)


def test_classify_contact_thirds():
  length = 6.0
  kinds = collision.classify_contact(jnp.array([1.01, 0.99, -0.99, -1.01]), length)
  np.testing.assert_array_equal(kinds, [1, 2, 2, 3])


def test_first_contact_picks_deepest_valid_agent():
  agents = np.stack([pose(0.0, 0.0), pose(1.5, 0.0), pose(1.0, 0.0), pose(50, 0)])
  extents = np.tile(SQUARE, (4, 1))
  valid = np.array([False, True, True, True])  # slot 0 (deepest) is padding
  result = ego_agent_collisions(pose(0, 0), SQUARE, agents, extents, valid)
  np.testing.assert_array_equal(result.overlap, [False, True, True, False])
  np.testing.assert_array_equal(np.asarray(result.kind)[[0, 3]], [0, 0])
  collided, agent, kind = collision.first_contact(result)
  assert collided and agent == 2 and kind == collision.CollisionType.FRONT
  none = collision.first_contact(ego_agent_collisions(
      pose(0, 0), SQUARE, agents[3:], extents[3:], valid[3:]))
  assert not none[0] and none[1] == 0 and none[2] == collision.CollisionType.NONE


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_jit_and_batch_dims(lead):
  rng = np.random.default_rng(0)
  ego = np.broadcast_to(pose(0, 0, 0.2), lead + (3,))
  agents = rng.uniform(-4, 4, lead + (5, 3)).astype(np.float32)
  extents = np.broadcast_to(CAR, lead + (5, 2))
  valid = np.ones(lead + (5,), bool)
  jitted = jax.jit(collision.ego_agent_collisions)(
      ego, np.broadcast_to(EGO, lead + (2,)), agents, extents, valid)
  assert jitted.overlap.shape == lead + (5,)
  assert jitted.contact_xy.shape == lead + (5, 2)
  # Batched results equal one-pair calls.
  flat_agents = agents.reshape(-1, 3)
  flat_overlap = np.asarray(jitted.overlap).reshape(-1)
  for i, agent in enumerate(flat_agents):
    single = boxes_overlap(
        jnp.zeros(3) + jnp.array([0, 0, 0.2]), EGO, agent, CAR)
    assert bool(single) == flat_overlap[i]
  collided, _, _ = jax.jit(collision.first_contact)(jitted)
  assert collided.shape == lead
