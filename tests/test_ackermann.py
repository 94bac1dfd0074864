"""Tests of the bounded kinematic model and the rejoin fit (`pipeline.ackermann`)."""

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.pipeline import ackermann
from tests.trajectory_checks import assert_feasible

LIMITS = ackermann.KinematicLimits(max_curvature=0.3, max_curvature_rate=0.3,
                                   max_acceleration=3.0)
DT = 0.1
T = 12
FIT = jax.jit(ackermann.fit_rejoining)


def test_zero_controls_drive_the_start_circle():
  speed, curvature = 8.0, 0.1
  poses, v, k = ackermann.rollout(jnp.zeros((T, 2)), speed, curvature, LIMITS)
  s = speed * DT * np.arange(1, T + 1)
  expected = np.stack([np.sin(curvature * s) / curvature,
                       (1 - np.cos(curvature * s)) / curvature, curvature * s], -1)
  np.testing.assert_allclose(poses, expected, atol=2e-5)
  np.testing.assert_allclose(v, speed)
  np.testing.assert_allclose(k, curvature)


def test_saturated_controls_hit_the_bounds_exactly():
  # Full throttle and full left from standstill: v_i = A dt (i+1), and the
  # curvature grows by R s_i per step until it reaches K.
  controls = jnp.full((T, 2), 50.0)
  _, v, k = ackermann.rollout(controls, 0.0, 0.0, LIMITS)
  np.testing.assert_allclose(v, 3.0 * DT * np.arange(1, T + 1), rtol=1e-5)
  expected_k = np.minimum(np.cumsum(0.3 * np.asarray(v) * DT), 0.3)
  np.testing.assert_allclose(k, expected_k, rtol=1e-5)
  # Full brake stops at 0 and never reverses.
  _, v, _ = ackermann.rollout(jnp.full((T, 2), -50.0), 1.0, 0.0, LIMITS)
  np.testing.assert_allclose(v, np.maximum(1.0 - 0.3 * np.arange(1, T + 1), 0),
                             atol=1e-6)


def test_any_controls_are_feasible():
  rng = np.random.default_rng(0)
  controls = rng.normal(0, 5, (64, T, 2)).astype(np.float32)
  speed = rng.uniform(0, 15, 64).astype(np.float32)
  curvature = rng.uniform(-0.3, 0.3, 64).astype(np.float32)
  poses, v, k = jax.jit(ackermann.rollout)(controls, speed, curvature, LIMITS)
  assert_feasible(poses, speed, curvature, LIMITS)
  # The inverse of the model gives back its internal lengths and curvatures.
  start = jnp.zeros((64, 1, 3))
  path = jnp.concatenate([start, poses], axis=1)
  length, recovered_k = jax.jit(ackermann.step_arcs)(path[..., :2], path[..., 2])
  np.testing.assert_allclose(length, np.asarray(v) * DT, atol=1e-5)
  moving = np.asarray(length) > 0.05
  np.testing.assert_allclose(np.where(moving, recovered_k, 0),
                             np.where(moving, k, 0), atol=2e-4)


def _reachable_targets(batch=32, seed=1):
  """Targets the model itself drives from the returned start states.

  Ordinary driving: clothoids of constant sharpness |dk/ds| <= 0.01 1/m^2 at
  constant acceleration |a| <= 2 m/s^2, off the curvature bound (where tanh
  saturates, the gradient vanishes and a fit can stall: the fit is local, its
  feasibility is not). Returns (target poses (B, T, 3), speed (B,), curvature (B,)).
  """
  rng = np.random.default_rng(seed)
  sharpness = rng.uniform(-0.01, 0.01, (batch, 1))
  accel = rng.uniform(-2, 2, (batch, 1))
  controls = np.stack([np.arctanh(sharpness / LIMITS.max_curvature_rate),
                       np.arctanh(accel / LIMITS.max_acceleration)], -1)
  controls = np.broadcast_to(controls, (batch, T, 2))
  speed = rng.uniform(4, 14, batch).astype(np.float32)
  curvature = rng.uniform(-0.05, 0.05, batch).astype(np.float32)
  target, _, target_k = ackermann.rollout(jnp.float32(controls), speed, curvature,
                                          LIMITS)
  assert np.abs(target_k).max() < 0.2  # the premise: off the bound
  return np.asarray(target), speed, curvature


def test_fit_recovers_a_reachable_target():
  # Reachable exactly, so the fit must end within 0.25 m (half a 0.5 m raster
  # pixel) and 0.05 rad (the heading error that drifts 0.25 m over 5 m) of it.
  target, speed, curvature = _reachable_targets()
  poses, _ = FIT(target[..., :2], target[..., 2], np.ones((32, T), bool), speed,
                 curvature, LIMITS)
  end_error = np.linalg.norm(np.asarray(poses[:, -1, :2]) - target[:, -1, :2], axis=-1)
  np.testing.assert_array_less(end_error, 0.25)
  yaw_error = np.angle(np.exp(1j * (np.asarray(poses[:, -1, 2]) - target[:, -1, 2])))
  np.testing.assert_array_less(np.abs(yaw_error), 0.05)
  assert_feasible(poses, speed, curvature, LIMITS)


def test_fit_ignores_masked_steps_and_garbage_targets():
  target, speed, curvature = _reachable_targets()
  # Rows end after 1..T steps; beyond that the target is garbage, and the first
  # four rows are NaN / inf throughout.
  last = np.arange(32) % T
  valid = np.arange(T)[None] <= last[:, None]
  garbage = np.where(valid[..., None], target, 1e3)
  garbage[0], garbage[1] = np.nan, np.inf
  garbage[2, :, 0], garbage[3, :, 2] = np.nan, -np.inf
  poses, _ = FIT(garbage[..., :2], garbage[..., 2], valid, speed, curvature, LIMITS)
  poses = np.asarray(poses)
  rows = np.arange(4, 32)
  end_error = np.linalg.norm(poses[rows, last[rows], :2]
                             - target[rows, last[rows], :2], axis=-1)
  np.testing.assert_array_less(end_error, 0.25)
  # Non-finite targets never get in: the initial guess (constant speed and
  # curvature) is kept.
  carry_on, _, _ = ackermann.rollout(np.zeros((4, T, 2), np.float32), speed[:4],
                                     curvature[:4], LIMITS)
  np.testing.assert_allclose(poses[:4], carry_on, atol=1e-5)
  # Rows do not interact: a permuted batch gives the permuted answer.
  order = np.random.default_rng(0).permutation(32)
  permuted, _ = FIT(garbage[order, :, :2], garbage[order, :, 2], valid[order],
                    speed[order], curvature[order], LIMITS)
  np.testing.assert_allclose(permuted, poses[order], atol=1e-4)
