"""Kinematic (Ackermann / bicycle) trajectories with hard bounds, and a rejoin fit.

`rollout` integrates controls, per 0.1 s step, into exact arcs that obey hard
curvature, curvature-rate, acceleration, jerk and lateral-acceleration bounds
for any controls (the model and why each bound holds: its docstring).
`fit_rejoining` picks the controls that rejoin a target trajectory by the end
of the horizon (Levenberg-Marquardt, vmappable, no scipy).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from avplan_jax import geometry
from avplan_jax.data import structs

STEP_S = 1.0 / structs.FRAME_RATE_HZ

# Solver settings. Chosen once for 12-step horizons at 0-15 m/s; not part of the
# config because they do not change what is modelled, only how well it is fitted.
ITERATIONS = 32
_END_WEIGHT = (
    20.0  # the last valid step weighs as much as 20 fully weighted ones
)
# A heading error counts as the lateral offset it causes this far ahead.
HEADING_LENGTH_M = 2.0
# Pulls unused controls to zero (constant speed and curvature); keeps the normal
# equations well posed where a target step is masked out.
CONTROL_WEIGHT = 0.05
INITIAL_DAMPING = 1e-2


class KinematicLimits(NamedTuple):
  """Hard bounds of the model (all finite and > 0).

  Attributes:
    max_curvature: K [1/m].
    max_curvature_rate: R [1/m per m travelled].
    max_acceleration: A [m/s^2] (braking and accelerating).
    max_lateral_acceleration: L [m/s^2], bound on |v^2 k|.
    max_jerk: J [m/s^3], bound on |da/dt|.
  """

  max_curvature: float
  max_curvature_rate: float
  max_acceleration: float
  max_lateral_acceleration: float
  max_jerk: float


def braking_limit(speed, limits: KinematicLimits):
  """(...) lo(v): the most negative acceleration allowed at `speed` (...) [m/s^2].

  Braking at a <= 0 and then releasing at the jerk bound J (a + J dt, a + 2 J dt,
  ... until 0) sheds at most (|a| + J dt / 2)^2 / (2 J) of speed; lo is the |a| at
  which that equals `speed`, so a car within it can always stop smoothly.
  """
  jerk_step = limits.max_jerk * STEP_S
  envelope = 0.5 * jerk_step - jnp.sqrt(
      2.0 * limits.max_jerk * jnp.maximum(speed, 0.0)
  )
  return jnp.maximum(-limits.max_acceleration, jnp.minimum(envelope, 0.0))


def curvature_limit(speed, limits: KinematicLimits):
  """(...) min(K, L / v^2): the largest |curvature| allowed at `speed` (...)."""
  squared = jnp.maximum(jnp.square(speed), 1e-12)
  return jnp.minimum(
      limits.max_curvature, limits.max_lateral_acceleration / squared
  )


def _arc_chord(length, curvature):
  """Chord length of an arc; exact as curvature -> 0. Shapes broadcast."""
  half_turn = 0.5 * length * curvature
  return length * jnp.sinc(half_turn / jnp.pi)  # jnp.sinc(x) = sin(pi x)/(pi x)


def start_state(
    start_speed, start_curvature, start_acceleration, limits: KinematicLimits
):
  """(v, k, a) before the first step, brought within the bounds. Shapes (...)."""
  speed = jnp.maximum(start_speed, 0.0)
  bound = curvature_limit(speed, limits)
  accel = jnp.clip(
      start_acceleration, braking_limit(speed, limits), limits.max_acceleration
  )
  return speed, jnp.clip(start_curvature, -bound, bound), accel


def rollout(
    controls,
    start_speed,
    start_curvature,
    limits: KinematicLimits,
    start_acceleration=0.0,
):
  """Integrates the model from the origin (heading 0) for T steps.

  The model, per 0.1 s step i = 0..T-1 from a start pose at the origin with
  heading 0, start speed v_{-1}, start acceleration a_{-1} and start curvature
  k_{-1}:

    a_i = clip(a_{i-1} + J dt tanh(u_a[i]), lo(v_{i-1}), A)   acceleration
    v_i = v_{i-1} + a_i dt                      speed over step i (never < 0)
    s_i = v_i dt                                arc length of step i
    k_i = clip(k_{i-1} + R s_i tanh(u_k[i]), +-min(K, L / v_i^2))   curvature
    the pose moves along the circular arc of length s_i and curvature k_i.

  with lo(v) = max(-A, min(J dt / 2 - sqrt(2 J v), 0)), the hardest braking from
  which the car can still come to rest with the acceleration released at the
  jerk bound (so it never has to stop abruptly, and v_i never goes below 0: the
  fit needs no floor that would break the jerk bound).

  So each step is an exact arc (piecewise-constant curvature), and by
  construction, for ANY unconstrained controls u:

  * |a_i| <= A and |a_i - a_{i-1}| <= J dt (jerk): lo(v_{i-1}) <= a_{i-1} + J dt
    always holds after a step that respected lo (lo is the exact discrete
    braking envelope of a constant-jerk release, so the clip never leaves the
    jerk band);
  * |k_i| <= K and |v_i^2 k_i| <= L (lateral acceleration);
  * |k_i - k_{i-1}| <= R s_i (the discrete form of |dk/ds| <= R): the clip
    towards +-min(K, L / v_i^2) only shrinks the change as long as |k_{i-1}| is
    within the new lateral bound or within R s_i of it. The bound tightens by
    about 2 L a / v^3 per metre as the car speeds up, less than R wherever it is
    active for the defaults (L = 4, A = 3, R = 0.3: above sqrt(L / K) = 3.7 m/s,
    where it is tighter than K); with much smaller L / R the lateral bound wins
    over R.

  Start states outside the bounds are brought inside first (a_{-1} to
  [lo(v_{-1}), A], k_{-1} to +-min(K, L / v_{-1}^2)). Lateral jerk is not
  bounded beyond what R and L imply.

  Args:
    controls: (..., T, 2) unconstrained (u_k, u_a) per step.
    start_speed: (...) v_{-1} [m/s] (>= 0).
    start_curvature: (...) k_{-1} [1/m]; clipped to +-min(K, L / v_{-1}^2).
    limits: the bounds.
    start_acceleration: (...) a_{-1} [m/s^2]; clipped to [lo(v_{-1}), A].

  Returns:
    poses: (..., T, 3) (x, y, yaw) after each step; yaw accumulated, not wrapped.
    speed: (..., T) v_i.
    curvature: (..., T) k_i.
  """
  controls = jnp.moveaxis(controls, -2, 0)  # (T, ..., 2): scan over time
  zeros = jnp.zeros(controls.shape[1:-1], controls.dtype)
  speed, curvature, accel = start_state(
      jnp.asarray(start_speed, controls.dtype) + zeros,
      jnp.asarray(start_curvature, controls.dtype) + zeros,
      jnp.asarray(start_acceleration, controls.dtype) + zeros,
      limits,
  )
  start = (zeros, zeros, zeros, speed, curvature, accel)
  jerk_step = limits.max_jerk * STEP_S

  def step(state, control):
    x, y, yaw, speed, curvature, accel = state
    accel = jnp.clip(
        accel + jerk_step * jnp.tanh(control[..., 1]),
        braking_limit(speed, limits),
        limits.max_acceleration,
    )
    # >= 0 by the braking limit; the floor only absorbs float rounding.
    speed = jnp.maximum(speed + accel * STEP_S, 0.0)
    length = speed * STEP_S
    bound = curvature_limit(speed, limits)
    curvature = jnp.clip(
        curvature
        + limits.max_curvature_rate * length * jnp.tanh(control[..., 0]),
        -bound,
        bound,
    )
    turn = curvature * length
    chord = _arc_chord(length, curvature)
    heading = yaw + 0.5 * turn  # an arc's chord points along its mid heading
    x = x + chord * jnp.cos(heading)
    y = y + chord * jnp.sin(heading)
    yaw = yaw + turn
    state = (x, y, yaw, speed, curvature, accel)
    return state, jnp.stack([x, y, yaw, speed, curvature], axis=-1)

  _, path = jax.lax.scan(step, start, controls)
  path = jnp.moveaxis(path, 0, -2)  # (..., T, 5)
  return path[..., :3], path[..., 3], path[..., 4]


def step_arcs(xy, yaw):
  """Arc length and curvature of each step of a pose sequence (model inverse).

  Args:
    xy: (..., K+1, 2) positions [m].
    yaw: (..., K+1) headings [rad].

  Returns:
    length: (..., K) arc length of each step [m].
    curvature: (..., K) curvature of each step [1/m] (0 for steps under 1 mm).
  """
  turn = geometry.wrap_angle(jnp.diff(yaw, axis=-1))
  chord = jnp.linalg.norm(jnp.diff(xy, axis=-2), axis=-1)
  length = chord / jnp.sinc(0.5 * turn / jnp.pi)
  moving = length > 1e-3
  curvature = jnp.where(moving, turn / jnp.where(moving, length, 1.0), 0.0)
  return length, curvature


def fit_weights(target_valid):
  """(T,) weights: (t/T)^2 on valid steps plus `_END_WEIGHT` on the last valid."""
  horizon = target_valid.shape[-1]
  t = jnp.arange(1, horizon + 1, dtype=jnp.float32)
  last_valid = jnp.sum(target_valid) - 1
  weights = (t / horizon) ** 2 + _END_WEIGHT * (
      jnp.arange(horizon) == last_valid
  )
  return jnp.where(target_valid, weights, 0.0)


def _residuals(
    flat_controls,
    target_xy,
    target_yaw,
    weights,
    start_speed,
    start_curvature,
    start_acceleration,
    limits,
):
  """(5T,) weighted position, heading and control residuals of flat controls (2T,)."""
  controls = flat_controls.reshape(-1, 2)
  poses, _, _ = rollout(
      controls, start_speed, start_curvature, limits, start_acceleration
  )
  root_weight = jnp.sqrt(weights)
  position = (poses[:, :2] - target_xy) * root_weight[:, None]
  heading = (
      HEADING_LENGTH_M
      * root_weight
      * geometry.wrap_angle(poses[:, 2] - target_yaw)
  )
  return jnp.concatenate(
      [position.ravel(), heading, CONTROL_WEIGHT * flat_controls]
  )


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
  """`fit_rejoining` for one trajectory: (T, 2), (T,), (T,), (), (), () -> (T, 2) u."""
  horizon = target_yaw.shape[-1]
  residuals = functools.partial(
      _residuals,
      target_xy=target_xy,
      target_yaw=target_yaw,
      weights=fit_weights(target_valid),
      start_speed=start_speed,
      start_curvature=start_curvature,
      start_acceleration=start_acceleration,
      limits=limits,
  )

  def cost(u):
    r = residuals(u)
    return r @ r

  def with_value(u):
    r = residuals(u)
    return r, r

  def iteration(_, state):
    u, damping, current = state
    # (5T, 2T) Jacobian and the residuals themselves from one forward pass.
    jacobian, value = jax.jacfwd(with_value, has_aux=True)(u)
    normal = jacobian.T @ jacobian
    gradient = jacobian.T @ value
    # Marquardt scaling (damping proportional to the diagonal) plus a floor.
    damped = normal + damping * (
        jnp.diag(jnp.diag(normal)) + 1e-6 * jnp.eye(2 * horizon)
    )
    # Positive definite: the control rows alone give J^T J >= CONTROL_WEIGHT^2 I.
    factor = jax.scipy.linalg.cho_factor(damped)
    candidate = u - jax.scipy.linalg.cho_solve(factor, gradient)
    candidate_cost = cost(candidate)
    better = candidate_cost < current  # false for NaN, so NaN never gets in
    return (
        jnp.where(better, candidate, u),
        jnp.where(better, damping / 3.0, damping * 4.0),
        jnp.where(better, candidate_cost, current),
    )

  u0 = jnp.zeros((2 * horizon,), jnp.float32)
  u, _, _ = jax.lax.fori_loop(
      0, iterations, iteration, (u0, jnp.float32(INITIAL_DAMPING), cost(u0))
  )
  return u.reshape(horizon, 2)


def fit_rejoining(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    limits: KinematicLimits,
    start_acceleration=0.0,
    iterations: int = ITERATIONS,
):
  """Feasible trajectory from the origin (heading 0) that rejoins a target.

  The controls come from a fixed number of Levenberg-Marquardt
  iterations (unrolled with `lax.fori_loop`, vmappable, no scipy) on the squared
  distance to a target trajectory, with weights rising with time and a large
  weight on the last valid step, so the fit gives up the first steps to rejoin
  the target by the end of the horizon. A step is kept only if it lowers the
  cost, so the result's cost is never worse than the initial guess' (constant
  acceleration and curvature). Where the bounds allow rejoining, the fit ends
  within centimetres of the target (see the tests); where they do not (too large
  an offset for the horizon) it returns the feasible trajectory its cost
  prefers, heading back as hard as the bounds allow. The fit is local: near a
  bound tanh saturates or the clip is active and the gradient vanishes, so a fit
  can stall there (still feasible).

  Args:
    target_xy: (..., T, 2) target positions after each step, frame of the start.
    target_yaw: (..., T) target headings [rad].
    target_valid: (..., T) bool; invalid steps are ignored (the last valid one is
      the rejoin point).
    start_speed: (...) v_{-1} [m/s].
    start_curvature: (...) k_{-1} [1/m].
    limits: hard bounds, static or traced.
    start_acceleration: (...) a_{-1} [m/s^2].
    iterations: static count of iterations (the default made the study's
      rows; benchmarks/bench_fit_convergence.py shows what others give).

  Returns:
    poses: (..., T, 3) feasible (x, y, yaw), yaw wrapped to [-pi, pi).
    controls: (..., T, 2) the fitted unconstrained controls (for `rollout`).
  """
  controls = map_over_batch(
      functools.partial(_fit_one, iterations=iterations),
      target_xy,
      target_yaw,
      target_valid,
      start_speed,
      start_curvature,
      start_acceleration,
      limits,
  )
  poses, _, _ = rollout(
      controls, start_speed, start_curvature, limits, start_acceleration
  )
  return wrapped_poses(poses), controls


def map_over_batch(
    fit_one,
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    start_acceleration,
    limits,
):
  """`fit_one` (one trajectory, `_fit_one`'s arguments) vmapped over the
  leading dims (...) of `target_yaw` (..., T), start states broadcast to them.
  """
  fit = fit_one
  for _ in range(target_yaw.ndim - 1):
    fit = jax.vmap(fit, in_axes=(0, 0, 0, 0, 0, 0, None))
  batch = target_yaw.shape[:-1]

  def per_row(value):
    return jnp.broadcast_to(value, batch).astype(jnp.float32)

  return fit(
      target_xy,
      target_yaw,
      target_valid,
      per_row(start_speed),
      per_row(start_curvature),
      per_row(start_acceleration),
      limits,
  )


def wrapped_poses(poses):
  """(..., T, 3) poses with yaw wrapped to [-pi, pi)."""
  yaw = geometry.wrap_angle(poses[..., 2])
  return jnp.concatenate([poses[..., :2], yaw[..., None]], axis=-1)
