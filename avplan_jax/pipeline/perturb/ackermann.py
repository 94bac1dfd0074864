"""Kinematic (Ackermann / bicycle) trajectories with hard bounds, and a rejoin fit.

`rollout` integrates controls, per 0.1 s step, into exact arcs that obey hard
curvature, curvature-rate, acceleration, jerk and lateral-acceleration bounds
for any controls (the model and why each bound holds: its docstring).
`fit_rejoining` picks the controls that rejoin a target trajectory by the end
of the horizon (Levenberg-Marquardt, vmappable, no scipy); `SOLVERS` names it
and its two variants, which minimise the same weighted least-squares cost with
the same damping schedule:

* `fit_rejoining_by_hand` ("lm_fast") makes one rollout per iteration, its
  Jacobian by hand (`rollout_and_jacobian`), where the autodiff fit makes two;
  the fit is chaotic at float level, so the two agree to centimetres.
* with `degree` ("lm_reduced"), the controls are smooth profiles over the
  horizon (`control_basis`: 3 parameters per control, not 12) and 6
  iterations suffice (32 for the full fits): the tests' recoverable offsets
  rejoin within 1 cm; the bounds hold for any controls, so every target stays
  feasible.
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


def _marquardt_candidate(params, normal, gradient, damping):
  """One damped Gauss-Newton step of both fits: (n,) parameters, (n, n)
  J^T J, (n,) J^T r, () damping -> (n,) candidate parameters."""
  # Marquardt scaling (damping proportional to the diagonal) plus a floor.
  damped = normal + damping * (
      jnp.diag(jnp.diag(normal)) + 1e-6 * jnp.eye(normal.shape[0])
  )
  factor = jax.scipy.linalg.cho_factor(damped)
  return params - jax.scipy.linalg.cho_solve(factor, gradient)


def _next_damping(better, damping):
  """Less damping after a step that lowered the cost, more after one that
  did not (the step is then rejected)."""
  return jnp.where(better, damping / 3.0, damping * 4.0)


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
    # Positive definite: the control rows alone give J^T J >= CONTROL_WEIGHT^2 I.
    candidate = _marquardt_candidate(u, normal, gradient, damping)
    candidate_cost = cost(candidate)
    better = candidate_cost < current  # false for NaN, so NaN never gets in
    return (
        jnp.where(better, candidate, u),
        _next_damping(better, damping),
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


def _sinc_slope(half_turn):
  """d/dh of sin(h) / h at h = `half_turn` (...); a series near 0."""
  small = jnp.abs(half_turn) < 1e-2
  h = jnp.where(small, 1.0, half_turn)
  exact = (h * jnp.cos(h) - jnp.sin(h)) / (h * h)
  series = half_turn * (-1.0 / 3.0 + jnp.square(half_turn) / 30.0)
  return jnp.where(small, series, exact)


def _braking_slope(speed, limits: KinematicLimits):
  """d lo(v) / dv at `speed` (...): -J / sqrt(2 J v) where the envelope binds."""
  jerk_step = limits.max_jerk * STEP_S
  root = jnp.sqrt(2.0 * limits.max_jerk * jnp.maximum(speed, 0.0))
  envelope = 0.5 * jerk_step - root
  binds = (envelope < 0.0) & (envelope > -limits.max_acceleration)
  return jnp.where(binds, -limits.max_jerk / jnp.where(binds, root, 1.0), 0.0)


def _curvature_bound_slope(speed, limits: KinematicLimits):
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
    limits: KinematicLimits,
    start_acceleration,
    basis=None,
):
  """`rollout`'s poses and their Jacobian, for one trajectory.

  The clipped acceleration, speed and curvature recursions (sequential: each
  clip's bound depends on the state) run as one T-step scan that carries their
  tangents with respect to all P parameters of each control at once; yaw and
  positions are then cumulative sums over time. Acceleration and speed depend
  on u_a only, so their u_k tangents (zero) are not carried.

  Args:
    controls: (T, 2) unconstrained (u_k, u_a) per step.
    start_speed, start_curvature, start_acceleration: () state before step 0.
    limits: the bounds.
    basis: (T, P) or None (the identity, P = T): the controls are
      `basis @ q` for parameters q (P, 2), and the Jacobian is taken with
      respect to q.

  Returns:
    poses: (T, 3) (x, y, yaw) after each step, as `rollout` (yaw not
      wrapped; equal to float rounding: sums are taken in another order).
    jacobian: (T, 3, P, 2) d poses[i, c] / d q[j, m].
  """
  horizon = controls.shape[0]
  if basis is None:
    basis = jnp.eye(horizon, dtype=controls.dtype)  # row i: e_i
  parameters = basis.shape[1]
  dt = STEP_S
  jerk_step = limits.max_jerk * dt
  rate = limits.max_curvature_rate
  speed, curvature, accel = start_state(
      start_speed, start_curvature, start_acceleration, limits
  )
  tanh = jnp.tanh(controls)  # (T, 2)
  slope = 1.0 - jnp.square(tanh)  # d tanh / du
  zeros = jnp.zeros((parameters,), controls.dtype)

  def step(state, inputs):
    # Tangents (P,) over u_a (d_accel, d_speed, dk_a) and over u_k (dk_k).
    accel, speed, curvature, d_accel, d_speed, dk_a, dk_k = state
    (tanh_k, tanh_a), (slope_k, slope_a), unit = inputs
    low = braking_limit(speed, limits)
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
    bound = curvature_limit(new_speed, limits)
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
      step, start, (tanh, slope, basis)
  )
  # Tangents (T, P, 2): step i with respect to q[j, m], m = (u_k, u_a).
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
  """Weighted pose residuals (3T,) and their Jacobian (3T, 2P).

  Rows as `_residuals` (positions, then headings); the control rows
  are added in the normal equations.
  """
  horizon = target_yaw.shape[-1]
  columns = jacobian.shape[-2] * jacobian.shape[-1]
  root_weight = jnp.sqrt(weights)
  scale = jnp.concatenate(
      [
          jnp.repeat(root_weight, 2),
          HEADING_LENGTH_M * root_weight,
      ]
  )  # (3T,)
  position = (poses[:, :2] - target_xy).ravel()
  heading = geometry.wrap_angle(poses[:, 2] - target_yaw)
  value = scale * jnp.concatenate([position, heading])
  rows = jnp.concatenate(
      [
          jacobian[:, :2].reshape(2 * horizon, columns),
          jacobian[:, 2].reshape(horizon, columns),
      ]
  )
  return value, scale[:, None] * rows


def _fit_one_by_hand(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    start_acceleration,
    limits,
    iterations,
    basis,
):
  """`fit_rejoining_by_hand` for one trajectory: (T, 2), (T,), (T,), (), (),
  () -> poses (T, 3), controls (T, 2); `basis` (T, P) or None (P = T)."""
  horizon = target_yaw.shape[-1]
  weights = fit_weights(target_valid)
  control_weight = CONTROL_WEIGHT
  if basis is None:  # q is u itself: the cost's control term is |q|^2
    size = 2 * horizon
    controls_of = lambda q: q.reshape(horizon, 2)
    gram = jnp.eye(size)
  else:  # |u|^2 = q^T (B^T B (x) I_2) q, q flattened as (P, 2)
    size = 2 * basis.shape[1]
    controls_of = lambda q: basis @ q.reshape(-1, 2)
    gram = jnp.kron(basis.T @ basis, jnp.eye(2))

  def evaluate(q):
    """Flat parameters (2P,) -> cost (), residuals (3T,), Jacobian (3T, 2P),
    poses."""
    u = controls_of(q)
    poses, jacobian = rollout_and_jacobian(
        u,
        start_speed,
        start_curvature,
        limits,
        start_acceleration,
        basis,
    )
    value, rows = _pose_residuals(
        poses, jacobian, target_xy, target_yaw, weights
    )
    flat = u.ravel()
    cost = value @ value + jnp.square(control_weight) * (flat @ flat)
    return cost, value, rows, poses

  def iteration(_, state):
    q, damping, (cost, value, rows, poses) = state
    normal = rows.T @ rows + jnp.square(control_weight) * gram
    gradient = rows.T @ value + jnp.square(control_weight) * (gram @ q)
    candidate = _marquardt_candidate(q, normal, gradient, damping)
    tried = evaluate(candidate)
    better = tried[0] < cost  # false for NaN, so NaN never gets in
    keep = lambda new, old: jnp.where(better, new, old)
    return (
        keep(candidate, q),
        _next_damping(better, damping),
        jax.tree.map(keep, tried, (cost, value, rows, poses)),
    )

  q0 = jnp.zeros((size,), jnp.float32)
  start = (q0, jnp.float32(INITIAL_DAMPING), evaluate(q0))
  q, _, (_, _, _, poses) = jax.lax.fori_loop(0, iterations, iteration, start)
  return poses, controls_of(q)


def control_basis(horizon: int, degree: int):
  """(T, degree) Legendre polynomials P_0..P_{degree-1} at the step midpoints.

  The reduced fit's controls are combinations of these columns: smooth
  curvature-rate and jerk profiles (constant, linear, quadratic, ...) over
  the horizon, well conditioned (nearly orthogonal columns).
  """
  tau = (jnp.arange(horizon, dtype=jnp.float32) + 0.5) * (2.0 / horizon) - 1.0
  columns = [jnp.ones_like(tau), tau]
  for n in range(1, degree - 1):  # Bonnet's recursion
    columns.append(
        ((2 * n + 1) * tau * columns[n] - n * columns[n - 1]) / (n + 1)
    )
  return jnp.stack(columns[:degree], axis=-1)


def fit_rejoining_by_hand(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    limits: KinematicLimits,
    start_acceleration=0.0,
    iterations: int = ITERATIONS,
    degree: int | None = None,
):
  """`fit_rejoining` with the hand-written Jacobian (same cost and damping).

  Args:
    target_xy: (..., T, 2) target positions after each step, frame of the start.
    target_yaw: (..., T) target headings [rad].
    target_valid: (..., T) bool; invalid steps are ignored.
    start_speed, start_curvature, start_acceleration: (...) the start state.
    limits: hard bounds, static or traced.
    iterations: static count of iterations.
    degree: static; None fits each step's controls (2T parameters), an int
      fits the controls in the span of `control_basis(T, degree)` (2 degree
      parameters: the same cost minimised over a subspace).

  Returns:
    poses: (..., T, 3) feasible (x, y, yaw), yaw wrapped to [-pi, pi).
    controls: (..., T, 2) the fitted unconstrained controls (for `rollout`).
  """
  horizon = target_yaw.shape[-1]
  basis = None if degree is None else control_basis(horizon, degree)
  poses, controls = map_over_batch(
      functools.partial(_fit_one_by_hand, iterations=iterations, basis=basis),
      target_xy,
      target_yaw,
      target_valid,
      start_speed,
      start_curvature,
      start_acceleration,
      limits,
  )
  return wrapped_poses(poses), controls


# The reduced fit's settings: three Legendre polynomials per control and six
# iterations (bench_fit_convergence.py and the tests show how close it gets).
REDUCED_DEGREE = 3
REDUCED_ITERATIONS = 6


def fit_rejoining_reduced(
    target_xy,
    target_yaw,
    target_valid,
    start_speed,
    start_curvature,
    limits: KinematicLimits,
    start_acceleration=0.0,
    iterations: int = REDUCED_ITERATIONS,
):
  """`fit_rejoining_by_hand` in the span of `control_basis(T,
  REDUCED_DEGREE)`, `REDUCED_ITERATIONS` by default ("lm_reduced"); the
  arguments and results of `fit_rejoining`."""
  return fit_rejoining_by_hand(
      target_xy,
      target_yaw,
      target_valid,
      start_speed,
      start_curvature,
      limits,
      start_acceleration,
      iterations,
      degree=REDUCED_DEGREE,
  )


# The rejoin fits by `config.perturb.solver` name, one signature (`fit_rejoining`'s):
# * "lm_autodiff": Levenberg-Marquardt on every step's controls, autodiff
#   Jacobian (the first edition's rows);
# * "lm_fast": the same fit with the hand-written Jacobian (one rollout per
#   iteration; agrees to centimetres, float rounding);
# * "lm_reduced": the same cost minimised over the controls' span of
#   `control_basis` (6 parameters instead of 24, 6 iterations instead of 32).
SOLVERS = {
    "lm_autodiff": fit_rejoining,
    "lm_fast": fit_rejoining_by_hand,
    "lm_reduced": fit_rejoining_reduced,
}
