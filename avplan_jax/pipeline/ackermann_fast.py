"""The rejoin fit of `ackermann` with a hand-written Jacobian (solver "lm_fast").

Same model (`ackermann.rollout`), same weighted least-squares cost and the
same Levenberg-Marquardt damping schedule as `ackermann.fit_rejoining`
("lm_autodiff"), but each iteration makes one pass: the rollout and its
Jacobian come together from `rollout_and_jacobian` (the bounds' clips and the
arc geometry differentiated by hand, the pose sums over time as cumulative
sums), and the Jacobian of an accepted candidate is the next iteration's. The
autodiff solver makes two rollouts per iteration (a `jacfwd` one and one for
the candidate's cost), each a 12-step scan of small kernels.

Not bitwise equal to "lm_autodiff": the fit is chaotic at float level (a
different rounding of the same arithmetic moves poses by millimetres), so the
two solvers agree to centimetres, not bits (see the tests). The study's rows
were made with "lm_autodiff", the default.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.pipeline import ackermann

# Same count as the autodiff solver: both iterate to convergence on the
# tests' targets, so they agree to centimetres (fewer iterations trade that).
ITERATIONS = ackermann.ITERATIONS


def _sinc_slope(half_turn):
  """d/dh of sin(h) / h at h = `half_turn` (...); a series near 0."""
  small = jnp.abs(half_turn) < 1e-2
  h = jnp.where(small, 1.0, half_turn)
  exact = (h * jnp.cos(h) - jnp.sin(h)) / (h * h)
  series = half_turn * (-1.0 / 3.0 + jnp.square(half_turn) / 30.0)
  return jnp.where(small, series, exact)


def _braking_slope(speed, limits: ackermann.KinematicLimits):
  """d lo(v) / dv at `speed` (...): -J / sqrt(2 J v) where the envelope binds."""
  jerk_step = limits.max_jerk * ackermann.STEP_S
  root = jnp.sqrt(2.0 * limits.max_jerk * jnp.maximum(speed, 0.0))
  envelope = 0.5 * jerk_step - root
  binds = (envelope < 0.0) & (envelope > -limits.max_acceleration)
  return jnp.where(binds, -limits.max_jerk / jnp.where(binds, root, 1.0), 0.0)


def _curvature_bound_slope(speed, limits: ackermann.KinematicLimits):
  """d min(K, L / v^2) / dv at `speed` (...): -2 L / v^3 where L / v^2 binds."""
  squared = jnp.maximum(jnp.square(speed), 1e-12)
  binds = (limits.max_lateral_acceleration / squared < limits.max_curvature) & (
      jnp.square(speed) > 1e-12
  )
  cubed = jnp.where(binds, squared * speed, 1.0)
  return jnp.where(binds, -2.0 * limits.max_lateral_acceleration / cubed, 0.0)


def _clip_tangent(value, low, high, d_value, d_low, d_high):
  """Tangent of `jnp.clip(value, low, high)` = min(max(value, low), high).

  Shapes: value, low, high (); tangents (N,) or broadcastable. Ties (measure
  zero) take the bound's side.
  """
  raised = jnp.maximum(value, low)
  d_raised = jnp.where(value > low, d_value, d_low)
  return jnp.where(raised < high, d_raised, d_high)


def rollout_and_jacobian(
    controls,
    start_speed,
    start_curvature,
    limits: ackermann.KinematicLimits,
    start_acceleration,
):
  """`ackermann.rollout`'s poses and their Jacobian, for one trajectory.

  The clipped acceleration, speed and curvature recursions (sequential: each
  clip's bound depends on the state) run as one T-step scan that carries their
  tangents with respect to all controls at once; yaw and positions are then
  cumulative sums over time. Acceleration and speed depend on u_a only, so
  their u_k tangents (zero) are not carried.

  Args:
    controls: (T, 2) unconstrained (u_k, u_a) per step.
    start_speed, start_curvature, start_acceleration: () state before step 0.
    limits: the bounds.

  Returns:
    poses: (T, 3) (x, y, yaw) after each step, as `ackermann.rollout` (yaw not
      wrapped; equal to float rounding: sums are taken in another order).
    jacobian: (T, 3, T, 2) d poses[i, c] / d controls[j, m].
  """
  horizon = controls.shape[0]
  dt = ackermann.STEP_S
  jerk_step = limits.max_jerk * dt
  rate = limits.max_curvature_rate
  speed, curvature, accel = ackermann.start_state(
      start_speed, start_curvature, start_acceleration, limits
  )
  tanh = jnp.tanh(controls)  # (T, 2)
  slope = 1.0 - jnp.square(tanh)  # d tanh / du
  one_hot = jnp.eye(horizon, dtype=controls.dtype)  # row i: e_i
  zeros = jnp.zeros((horizon,), controls.dtype)

  def step(state, inputs):
    # Tangents (T,) over u_a (d_accel, d_speed, dk_a) and over u_k (dk_k).
    accel, speed, curvature, d_accel, d_speed, dk_a, dk_k = state
    (tanh_k, tanh_a), (slope_k, slope_a), unit = inputs
    low = ackermann.braking_limit(speed, limits)
    push = accel + jerk_step * tanh_a
    new_accel = jnp.clip(push, low, limits.max_acceleration)
    d_accel = _clip_tangent(
        push,
        low,
        limits.max_acceleration,
        d_accel + jerk_step * slope_a * unit,
        _braking_slope(speed, limits) * d_speed,
        0.0,
    )
    raw_speed = speed + new_accel * dt
    new_speed = jnp.maximum(raw_speed, 0.0)
    d_speed = jnp.where(raw_speed > 0.0, d_speed + dt * d_accel, 0.0)
    length = new_speed * dt
    bound = ackermann.curvature_limit(new_speed, limits)
    d_bound = _curvature_bound_slope(new_speed, limits) * d_speed
    pushed = curvature + rate * length * tanh_k
    new_curvature = jnp.clip(pushed, -bound, bound)
    dk_a = _clip_tangent(
        pushed,
        -bound,
        bound,
        dk_a + rate * tanh_k * dt * d_speed,
        -d_bound,
        d_bound,
    )
    dk_k = _clip_tangent(
        pushed, -bound, bound, dk_k + rate * length * slope_k * unit, 0.0, 0.0
    )
    state = (new_accel, new_speed, new_curvature, d_accel, d_speed, dk_a, dk_k)
    return state, (new_speed, new_curvature, d_speed, dk_a, dk_k)

  start = (accel, speed, curvature, zeros, zeros, zeros, zeros)
  _, (speed, curvature, d_speed, dk_a, dk_k) = jax.lax.scan(
      step, start, (tanh, slope, one_hot)
  )
  # Tangents (T, T, 2): step i with respect to control (j, m), m = (u_k, u_a).
  length = speed * dt  # (T,)
  d_length = jnp.stack([jnp.zeros_like(d_speed), dt * d_speed], axis=-1)
  d_curvature = jnp.stack([dk_k, dk_a], axis=-1)
  turn = curvature * length
  d_turn = (
      curvature[:, None, None] * d_length + length[:, None, None] * d_curvature
  )
  yaw = jnp.cumsum(turn)
  d_yaw = jnp.cumsum(d_turn, axis=0)
  heading = yaw - 0.5 * turn  # an arc's chord points along its mid heading
  d_heading = d_yaw - 0.5 * d_turn
  half = 0.5 * turn
  ratio = jnp.sinc(half / jnp.pi)  # sin(h) / h
  chord = length * ratio
  d_chord = (
      ratio[:, None, None] * d_length
      + (0.5 * length * _sinc_slope(half))[:, None, None] * d_turn
  )
  cos, sin = jnp.cos(heading), jnp.sin(heading)
  x = jnp.cumsum(chord * cos)
  y = jnp.cumsum(chord * sin)
  d_x = jnp.cumsum(
      cos[:, None, None] * d_chord - (chord * sin)[:, None, None] * d_heading,
      axis=0,
  )
  d_y = jnp.cumsum(
      sin[:, None, None] * d_chord + (chord * cos)[:, None, None] * d_heading,
      axis=0,
  )
  poses = jnp.stack([x, y, yaw], axis=-1)
  jacobian = jnp.stack([d_x, d_y, d_yaw], axis=1)
  return poses, jacobian


def _pose_residuals(poses, jacobian, target_xy, target_yaw, weights):
  """Weighted pose residuals (3T,) and their Jacobian (3T, 2T).

  Rows as `ackermann._residuals` (positions, then headings); the control rows
  are added in the normal equations.
  """
  horizon = target_yaw.shape[-1]
  root_weight = jnp.sqrt(weights)
  scale = jnp.concatenate(
      [
          jnp.repeat(root_weight, 2),
          ackermann.HEADING_LENGTH_M * root_weight,
      ]
  )  # (3T,)
  position = (poses[:, :2] - target_xy).ravel()
  heading = geometry.wrap_angle(poses[:, 2] - target_yaw)
  value = scale * jnp.concatenate([position, heading])
  rows = jnp.concatenate(
      [
          jacobian[:, :2].reshape(2 * horizon, 2 * horizon),
          jacobian[:, 2].reshape(horizon, 2 * horizon),
      ]
  )
  return value, scale[:, None] * rows


def _fit_one(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    start_acceleration,
    limits,
    iterations=ITERATIONS,
):
  """`fit_rejoining` for one trajectory: (T, 2), (T,), (T,), (), (), () ->
  poses (T, 3), controls (T, 2)."""
  horizon = target_yaw.shape[-1]
  weights = ackermann.fit_weights(target_valid)
  control_weight = ackermann.CONTROL_WEIGHT

  def evaluate(u):
    """Flat controls (2T,) -> cost (), residuals (3T,), Jacobian (3T, 2T), poses."""
    poses, jacobian = rollout_and_jacobian(
        u.reshape(horizon, 2),
        start_speed,
        start_curvature,
        limits,
        start_acceleration,
    )
    value, rows = _pose_residuals(
        poses, jacobian, target_xy, target_yaw, weights
    )
    cost = value @ value + jnp.square(control_weight) * (u @ u)
    return cost, value, rows, poses

  def iteration(_, state):
    u, damping, (cost, value, rows, poses) = state
    normal = rows.T @ rows + jnp.square(control_weight) * jnp.eye(2 * horizon)
    gradient = rows.T @ value + jnp.square(control_weight) * u
    # Marquardt scaling (damping proportional to the diagonal) plus a floor.
    damped = normal + damping * (
        jnp.diag(jnp.diag(normal)) + 1e-6 * jnp.eye(2 * horizon)
    )
    factor = jax.scipy.linalg.cho_factor(damped)
    candidate = u - jax.scipy.linalg.cho_solve(factor, gradient)
    tried = evaluate(candidate)
    better = tried[0] < cost  # false for NaN, so NaN never gets in
    keep = lambda new, old: jnp.where(better, new, old)
    return (
        keep(candidate, u),
        jnp.where(better, damping / 3.0, damping * 4.0),
        jax.tree.map(keep, tried, (cost, value, rows, poses)),
    )

  u0 = jnp.zeros((2 * horizon,), jnp.float32)
  start = (u0, jnp.float32(ackermann.INITIAL_DAMPING), evaluate(u0))
  u, _, (_, _, _, poses) = jax.lax.fori_loop(0, iterations, iteration, start)
  return poses, u.reshape(horizon, 2)


def fit_rejoining(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    limits: ackermann.KinematicLimits,
    start_acceleration=0.0,
    iterations: int = ITERATIONS,
):
  """`ackermann.fit_rejoining` with the hand-written Jacobian (same signature).

  Args:
    target_xy: (..., T, 2) target positions after each step, frame of the start.
    target_yaw: (..., T) target headings [rad].
    target_valid: (..., T) bool; invalid steps are ignored.
    start_speed, start_curvature, start_acceleration: (...) the start state.
    limits: hard bounds, static or traced.
    iterations: static count of iterations.

  Returns:
    poses: (..., T, 3) feasible (x, y, yaw), yaw wrapped to [-pi, pi).
    controls: (..., T, 2) the fitted unconstrained controls (for `rollout`).
  """
  poses, controls = ackermann.map_over_batch(
      functools.partial(_fit_one, iterations=iterations),
      target_xy,
      target_yaw,
      target_valid,
      start_speed,
      start_curvature,
      start_acceleration,
      limits,
  )
  return ackermann.wrapped_poses(poses), controls
