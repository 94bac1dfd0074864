"""Tests of the bounded kinematic model and the rejoin fit.

The module under test: `pipeline.perturb.ackermann`.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.pipeline.perturb import ackermann
from tests.trajectory_checks import assert_feasible

LIMITS = ackermann.KinematicLimits(
    max_curvature=0.3,
    max_curvature_rate=0.3,
    max_acceleration=3.0,
    max_lateral_acceleration=4.0,
    max_jerk=5.0,
)
DT = 0.1
T = 12
FIT = jax.jit(ackermann.fit_rejoining)
FITS = {name: jax.jit(fit) for name, fit in ackermann.SOLVERS.items()}


def test_zero_controls_drive_the_start_circle():
  speed, curvature = 8.0, 0.05  # 3.2 m/s^2 of lateral acceleration
  poses, v, k = ackermann.rollout(jnp.zeros((T, 2)), speed, curvature, LIMITS)
  s = speed * DT * np.arange(1, T + 1)
  expected = np.stack(
      [
          np.sin(curvature * s) / curvature,
          (1 - np.cos(curvature * s)) / curvature,
          curvature * s,
      ],
      -1,
  )
  np.testing.assert_allclose(poses, expected, atol=2e-5)
  np.testing.assert_allclose(v, speed)
  np.testing.assert_allclose(k, curvature)


def _jerk_limited_speeds(start_speed, start_accel, direction):
  """Numpy reference: speeds (T,) when the jerk control is saturated at
  `direction` (+-1): a moves by J dt per step within [lo(v), A]."""
  jerk_step = LIMITS.max_jerk * DT
  speed, accel, speeds = start_speed, start_accel, []
  for _ in range(T):
    lowest = max(
        -LIMITS.max_acceleration,
        min(jerk_step / 2 - np.sqrt(2 * LIMITS.max_jerk * speed), 0.0),
    )
    accel = float(
        np.clip(accel + direction * jerk_step, lowest, LIMITS.max_acceleration)
    )
    speed = speed + accel * DT
    speeds.append(speed)
  return np.array(speeds)


def test_saturated_controls_hit_the_bounds_exactly():
  # Full throttle and full left from standstill: the acceleration ramps up by
  # J dt per step to A, and the curvature grows by R s_i per step until it
  # reaches min(K, L / v^2).
  controls = jnp.full((T, 2), 50.0)
  _, v, k = ackermann.rollout(controls, 0.0, 0.0, LIMITS)
  accel = np.minimum(5.0 * DT * np.arange(1, T + 1), 3.0)
  np.testing.assert_allclose(v, np.cumsum(accel) * DT, rtol=1e-5)
  expected_k = np.zeros(T)
  for i, speed in enumerate(np.asarray(v, np.float64)):
    previous = expected_k[i - 1] if i else 0.0
    expected_k[i] = min(previous + 0.3 * speed * DT, 0.3, 4.0 / speed**2)
  np.testing.assert_allclose(k, expected_k, rtol=1e-5)
  # Full brake at 1 m/s: the braking ramps in at J and is released again so
  # that the car comes to rest smoothly; it never reverses.
  _, v, _ = ackermann.rollout(jnp.full((T, 2), -50.0), 1.0, 0.0, LIMITS)
  np.testing.assert_allclose(v, _jerk_limited_speeds(1.0, 0.0, -1.0), atol=1e-5)
  assert np.asarray(v).min() >= 0 and np.asarray(v)[-1] < 0.05


def test_lateral_acceleration_bound_is_reached_at_speed():
  # Full left at 15 m/s on a straight: the curvature rises at R per metre until
  # v^2 k = L (K = 0.3 would allow 67 m/s^2); the speed stays constant.
  _, v, k = ackermann.rollout(
      jnp.tile(jnp.float32([50.0, 0.0]), (T, 1)), 15.0, 0.0, LIMITS
  )
  np.testing.assert_allclose(v, 15.0)
  np.testing.assert_allclose(np.asarray(k)[-1], 4.0 / 15.0**2, rtol=1e-5)
  np.testing.assert_array_less(
      np.asarray(v) ** 2 * np.abs(np.asarray(k)), 4.0 + 1e-4
  )
  # A start state beyond the bound is brought within it.
  _, _, k = ackermann.rollout(jnp.zeros((T, 2)), 15.0, 0.2, LIMITS)
  np.testing.assert_allclose(k, 4.0 / 15.0**2, rtol=1e-5)


def test_jerk_bound_from_the_start_acceleration():
  # Braking at 2 m/s^2 at 10 m/s, full throttle: the acceleration rises by
  # J dt = 0.5 m/s^2 per step, reaching A = 3 after 10 steps.
  _, v, _ = ackermann.rollout(jnp.full((T, 2), 50.0), 10.0, 0.0, LIMITS, -2.0)
  np.testing.assert_allclose(
      v, _jerk_limited_speeds(10.0, -2.0, 1.0), rtol=1e-5
  )
  accel = np.diff(np.concatenate([[10.0], np.asarray(v)])) / DT
  np.testing.assert_allclose(
      accel, np.minimum(-2.0 + 0.5 * np.arange(1, T + 1), 3.0), atol=1e-3
  )


def test_any_controls_are_feasible():
  rng = np.random.default_rng(0)
  controls = rng.normal(0, 5, (64, T, 2)).astype(np.float32)
  speed = rng.uniform(0, 15, 64).astype(np.float32)
  curvature = rng.uniform(-0.3, 0.3, 64).astype(np.float32)
  accel = rng.uniform(-4, 4, 64).astype(
      np.float32
  )  # beyond A: clipped at start
  poses, v, k = jax.jit(ackermann.rollout)(
      controls, speed, curvature, LIMITS, accel
  )
  assert_feasible(poses, speed, curvature, LIMITS, start_acceleration=accel)
  # The inverse of the model gives back its internal lengths and curvatures.
  start = jnp.zeros((64, 1, 3))
  path = jnp.concatenate([start, poses], axis=1)
  length, recovered_k = jax.jit(ackermann.step_arcs)(
      path[..., :2], path[..., 2]
  )
  np.testing.assert_allclose(length, np.asarray(v) * DT, atol=1e-5)
  moving = np.asarray(length) > 0.05
  np.testing.assert_allclose(
      np.where(moving, recovered_k, 0), np.where(moving, k, 0), atol=2e-4
  )


def _reachable_targets(batch=32, seed=1):
  """Targets the model itself drives from the returned start states.

  Ordinary driving: clothoids of constant sharpness |dk/ds| <= 5e-4 1/m^2 at
  constant acceleration |a| <= 2 m/s^2, off every bound (where tanh saturates or
  a clip is active, the gradient vanishes and a fit can stall: the fit is local,
  its feasibility is not). Returns (target poses (B, T, 3), speed (B,),
  curvature (B,), acceleration (B,)).
  """
  rng = np.random.default_rng(seed)
  sharpness = rng.uniform(-5e-4, 5e-4, (batch, 1))
  controls = np.stack(
      [
          np.arctanh(sharpness / LIMITS.max_curvature_rate),
          np.zeros_like(sharpness),
      ],
      -1,
  )  # no jerk: constant a
  controls = np.broadcast_to(controls, (batch, T, 2))
  speed = rng.uniform(4, 14, batch).astype(np.float32)
  accel = rng.uniform(-2, 2, batch).astype(np.float32)
  fastest = speed + 2.0 * T * DT
  curvature = (rng.uniform(-0.4, 0.4, batch) * 4.0 / fastest**2).astype(
      np.float32
  )
  target, target_v, target_k = ackermann.rollout(
      jnp.float32(controls), speed, curvature, LIMITS, accel
  )
  # The premise: off the bounds (K, lateral acceleration, braking).
  assert np.abs(target_k).max() < 0.2
  assert (np.asarray(target_v) ** 2 * np.abs(np.asarray(target_k))).max() < 3.0
  assert np.asarray(target_v).min() > 1.0
  return np.asarray(target), speed, curvature, accel


@pytest.mark.parametrize("solver", sorted(FITS))
def test_fit_recovers_a_reachable_target(solver):
  # Reachable exactly, so the fit must end within 0.25 m (half a 0.5 m raster
  # pixel) and 0.05 rad (the heading error that drifts 0.25 m over 5 m) of it.
  target, speed, curvature, accel = _reachable_targets()
  poses, _ = FITS[solver](
      target[..., :2],
      target[..., 2],
      np.ones((32, T), bool),
      speed,
      curvature,
      LIMITS,
      accel,
  )
  end_error = np.linalg.norm(
      np.asarray(poses[:, -1, :2]) - target[:, -1, :2], axis=-1
  )
  np.testing.assert_array_less(end_error, 0.25)
  yaw_error = np.angle(
      np.exp(1j * (np.asarray(poses[:, -1, 2]) - target[:, -1, 2]))
  )
  np.testing.assert_array_less(np.abs(yaw_error), 0.05)
  assert_feasible(poses, speed, curvature, LIMITS, start_acceleration=accel)


@pytest.mark.parametrize("solver", sorted(FITS))
def test_fit_ignores_masked_steps_and_garbage_targets(solver):
  target, speed, curvature, accel = _reachable_targets()
  # Rows end after 1..T steps; beyond that the target is garbage, and the first
  # four rows are NaN / inf throughout.
  last = np.arange(32) % T
  valid = np.arange(T)[None] <= last[:, None]
  garbage = np.where(valid[..., None], target, 1e3)
  garbage[0], garbage[1] = np.nan, np.inf
  garbage[2, :, 0], garbage[3, :, 2] = np.nan, -np.inf
  poses, _ = FITS[solver](
      garbage[..., :2], garbage[..., 2], valid, speed, curvature, LIMITS, accel
  )
  poses = np.asarray(poses)
  rows = np.arange(4, 32)
  end_error = np.linalg.norm(
      poses[rows, last[rows], :2] - target[rows, last[rows], :2], axis=-1
  )
  np.testing.assert_array_less(end_error, 0.25)
  # Non-finite targets never get in: the initial guess (constant acceleration
  # and curvature) is kept.
  carry_on, _, _ = ackermann.rollout(
      np.zeros((4, T, 2), np.float32),
      speed[:4],
      curvature[:4],
      LIMITS,
      accel[:4],
  )
  np.testing.assert_allclose(poses[:4], carry_on, atol=1e-5)
  # Rows do not interact: a permuted batch gives the permuted answer.
  order = np.random.default_rng(0).permutation(32)
  permuted, _ = FITS[solver](
      garbage[order, :, :2],
      garbage[order, :, 2],
      valid[order],
      speed[order],
      curvature[order],
      LIMITS,
      accel[order],
  )
  np.testing.assert_allclose(permuted, poses[order], atol=1e-4)


def test_hand_written_jacobian_is_the_autodiff_one():
  # Random controls (tanh from 0.1 to near saturation), speeds from standstill
  # to 15 m/s, start states beyond the bounds: every clip branch is taken.
  rng = np.random.default_rng(4)
  controls = rng.normal(0, 2, (64, T, 2)).astype(np.float32)
  speed = rng.uniform(0, 15, 64).astype(np.float32)
  curvature = rng.uniform(-0.3, 0.3, 64).astype(np.float32)
  accel = rng.uniform(-4, 4, 64).astype(np.float32)
  by_hand = jax.jit(
      jax.vmap(ackermann.rollout_and_jacobian, (0, 0, 0, None, 0))
  )
  poses, jacobian = by_hand(controls, speed, curvature, LIMITS, accel)

  def rolled(u, v, k, a):
    return ackermann.rollout(u, v, k, LIMITS, a)[0]

  expected = jax.jit(jax.vmap(jax.jacfwd(rolled)))(
      controls, speed, curvature, accel
  )
  np.testing.assert_allclose(
      poses, jax.jit(rolled)(controls, speed, curvature, accel), atol=1e-5
  )
  # Entries reach ~8 m per unit control; float32 rounding of sums of 12 terms.
  np.testing.assert_allclose(jacobian, expected, atol=1e-4, rtol=1e-4)
  assert np.abs(np.asarray(expected)).max() > 1.0  # not a trivial comparison


def test_solvers_agree_to_centimetres():
  # Same cost and damping schedule; only float rounding differs, which the fit
  # (chaotic at float level) turns into differences of up to a few cm.
  target, speed, curvature, accel = _reachable_targets(batch=64, seed=7)
  rng = np.random.default_rng(7)
  # Offsets as a perturbation makes them: shifted and turned targets.
  shift = rng.normal(0, [0.7, 0.3], (64, 1, 2)).astype(np.float32)
  turn = rng.normal(0, 0.1, (64, 1)).astype(np.float32)
  args = (
      target[..., :2] + shift,
      target[..., 2] + turn,
      np.ones((64, T), bool),
      speed,
      curvature,
      LIMITS,
      accel,
  )
  autodiff, _ = FITS["lm_autodiff"](*args)
  fast, _ = FITS["lm_fast"](*args)
  distance = np.linalg.norm(
      np.asarray(fast)[..., :2] - np.asarray(autodiff)[..., :2], axis=-1
  )
  np.testing.assert_array_less(distance, 0.03)
  yaw = np.angle(np.exp(1j * (np.asarray(fast)[..., 2] - autodiff[..., 2])))
  np.testing.assert_array_less(np.abs(yaw), 0.01)


@pytest.mark.parametrize("solver", sorted(FITS))
def test_more_iterations_never_raise_the_cost(solver):
  # Only steps that lower the cost are kept, so a longer fit ends at least as
  # low; the default count is what `iterations` defaults to.
  target, speed, curvature, accel = _reachable_targets(batch=16, seed=3)
  args = (
      target[..., :2] + np.float32([1.0, 0.5]),
      target[..., 2] + np.float32(0.2),
      np.ones((16, T), bool),
      speed,
      curvature,
      LIMITS,
      accel,
  )
  weights = ackermann.fit_weights(np.ones(T, bool))

  def costs(controls):
    def one(u, xy, yaw, v, k, a):
      r = ackermann._residuals(u.ravel(), xy, yaw, weights, v, k, a, LIMITS)
      return r @ r

    return np.asarray(
        jax.vmap(one)(controls, args[0], args[1], speed, curvature, accel)
    )

  counts = (4, 12, ackermann.ITERATIONS)
  if solver == "lm_reduced":
    counts = (1, 3, ackermann.REDUCED_ITERATIONS)
  default_count = counts[-1]
  fits = {n: FITS[solver](*args, iterations=n) for n in counts}
  low, mid, high = (costs(fits[n][1]) for n in counts)
  assert (mid <= low).all() and (high <= mid).all() and (high < low).any()
  default = FITS[solver](*args)
  np.testing.assert_array_equal(default[0], fits[default_count][0])
