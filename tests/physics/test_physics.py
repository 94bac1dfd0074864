"""The shared physics gives the same numbers in numpy float64 and jnp float32.

The synthetic world runs `avplan_jax.physics` in numpy, closed loop in jitted
jnp; exact values of each term are pinned in test_collision.py (overlap),
test_closed_loop.py (the reactive agents' capped IDM) and here (IDM's terms).
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.physics import idm
from avplan_jax.physics import separating_axes


def _random_boxes(rng, n):
  pose = np.concatenate(
      [rng.uniform(-4, 4, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], -1
  )
  return pose, rng.uniform(0.5, 5.0, (n, 2))


def test_overlap_agrees_in_numpy_and_jax():
  rng = np.random.default_rng(0)
  pose_a, extent_a = _random_boxes(rng, 2000)
  pose_b, extent_b = _random_boxes(rng, 2000)
  depth_np = separating_axes.penetration_depth(
      pose_a, extent_a, pose_b, extent_b, xp=np
  )
  depth_jnp = jax.jit(
      functools.partial(separating_axes.penetration_depth, xp=jnp)
  )(*(x.astype(np.float32) for x in (pose_a, extent_a, pose_b, extent_b)))
  np.testing.assert_allclose(depth_jnp, depth_np, atol=1e-5)
  overlap = separating_axes.boxes_overlap(
      pose_a, extent_a, pose_b, extent_b, xp=np
  )
  assert 0.2 < overlap.mean() < 0.8  # both outcomes are exercised
  clear = np.abs(depth_np) > 1e-4  # away from touching, float32 agrees
  np.testing.assert_array_equal((depth_jnp > 0)[clear], overlap[clear])


def test_margin_asks_for_that_much_overlap_on_every_axis():
  box = np.array([4.0, 2.0])
  a, b = np.zeros(3), np.array([3.9, 0.0, 0.0])  # 0.1 m deep along x
  assert separating_axes.boxes_overlap(a, box, b, box, xp=np, margin=0.05)
  assert not separating_axes.boxes_overlap(a, box, b, box, xp=np, margin=0.15)


_IDM = dict(min_gap=2.0, headway=1.0, max_accel=2.0, comfortable_brake=3.0)


def test_idm_terms_exact():
  # 5 m/s behind a stopped obstacle: s* = 2 + 5 + 25 / (2 sqrt 6).
  desired = idm.desired_gap(5.0, 0.0, xp=np, **_IDM)
  assert desired == 7.0 + 25.0 / (2.0 * math.sqrt(6.0))
  # Faster than the leader by less than s* asks: s* = s0 + max(0, ...) >= s0.
  assert idm.desired_gap(1.0, 20.0, xp=np, **_IDM) == 2.0
  assert idm.desired_gap(5.0, 0.0, xp=np, gap_cap=4.0, **_IDM) == 4.0
  assert idm.desired_gap(5.0, 0.0, xp=np, gap_cap=-1.0, **_IDM) == 0.0
  braking = idm.interaction_term(
      np.array([desired, desired]),
      np.array([20.0, np.inf]),
      max_accel=2.0,
      min_distance=0.1,
      xp=np,
  )
  np.testing.assert_array_equal(braking, [-2.0 * (desired / 20.0) ** 2, 0.0])
  behind = idm.acceleration_without_free_road(
      np.array([desired, desired]),
      np.array([20.0, np.inf]),
      max_accel=2.0,
      min_distance=1e-3,
      xp=np,
  )
  np.testing.assert_allclose(behind, [2.0 + braking[0], 2.0], rtol=1e-12)
  # Free road: a at rest, 0 at the target, never below -b far above it.
  free = idm.free_road_term(
      np.array([0.0, 10.0, 40.0]),
      10.0,
      max_accel=2.0,
      comfortable_brake=3.0,
      xp=np,
  )
  np.testing.assert_array_equal(free, [2.0, 0.0, -3.0])


def test_idm_agrees_in_numpy_and_jax():
  rng = np.random.default_rng(1)
  speed, lead, gap = rng.uniform(0, 20, (3, 500))
  cap = rng.uniform(-1, 30, 500)

  def accel(speed, lead, gap, cap, xp):
    desired = idm.desired_gap(speed, lead, xp=xp, gap_cap=cap, **_IDM)
    return idm.acceleration_without_free_road(
        desired, gap, max_accel=2.0, min_distance=1e-3, xp=xp
    )

  in_jax = jax.jit(functools.partial(accel, xp=jnp))(
      *(x.astype(np.float32) for x in (speed, lead, gap, cap))
  )
  np.testing.assert_allclose(
      in_jax, accel(speed, lead, gap, cap, np), rtol=1e-4, atol=1e-3
  )
