"""Independent numpy checks of kinematic trajectories (arcs, bounds), for tests."""

import numpy as np

DT = 0.1


def recovered_arcs(poses):
  """Independent numpy inverse of the model: (..., T, 3) poses after each step.

  The origin (heading 0) is prepended as the start pose. Returns per step the arc
  length s, turn, chord direction minus mid heading (0 for an arc), in float64.
  """
  poses = np.asarray(poses, np.float64)
  start = np.zeros(poses.shape[:-2] + (1, 3))
  path = np.concatenate([start, poses], axis=-2)
  step = np.diff(path, axis=-2)
  turn = np.angle(np.exp(1j * step[..., 2]))
  chord = np.hypot(step[..., 0], step[..., 1])
  length = chord / np.sinc(turn / (2 * np.pi))
  mid_heading = path[..., :-1, 2] + turn / 2
  off_tangent = np.angle(
      np.exp(1j * (np.arctan2(step[..., 1], step[..., 0]) - mid_heading))
  )
  # Below 5 cm the chord direction is not resolvable from float32 positions.
  return length, turn, np.where(chord > 0.05, off_tangent, 0.0)


def start_within_bounds(
    start_speed, start_curvature, start_acceleration, limits
):
  """The start state as the model uses it: curvature clipped to +-min(K, L / v^2),
  acceleration to [lo(v), A] (lo: the braking a jerk-limited release can stop
  from, see `ackermann`), in numpy float64."""
  speed = np.maximum(np.asarray(start_speed, np.float64), 0.0)
  bound = np.minimum(
      limits.max_curvature,
      limits.max_lateral_acceleration / np.maximum(speed**2, 1e-12),
  )
  jerk_step = limits.max_jerk * DT
  lowest = np.maximum(
      -limits.max_acceleration,
      np.minimum(jerk_step / 2 - np.sqrt(2 * limits.max_jerk * speed), 0.0),
  )
  return (
      np.clip(start_curvature, -bound, bound),
      np.clip(start_acceleration, lowest, limits.max_acceleration),
  )


def assert_feasible(
    poses,
    start_speed,
    start_curvature,
    limits,
    valid=None,
    start_acceleration=None,
):
  """Checks every bound on every (valid) step, from the output poses alone.

  Args:
    poses: (..., T, 3) poses after each step, from the origin with heading 0.
    start_speed, start_curvature: (...) the state before the first step.
    limits: the `KinematicLimits`.
    valid: optional (..., T) bool prefix mask; steps past it are not checked.
    start_acceleration: optional (...) acceleration before the first step; if
      given, the jerk of the first step is checked too (else from the second).

  Tolerances are float32 resolution of positions of <= 20 m (~2e-6 m) seen
  through the recovery: 1e-3 rad on the arc tangency, 1e-5 on turn vs K s, 2e-4
  1/m on curvature steps (only where both steps travel >= 5 cm, below which the
  curvature of a step is not resolvable from float32 positions), 5e-3 m/s^2 on
  acceleration (a difference of two lengths divided by dt^2), 1e-2 m/s^2 on
  lateral acceleration (s turn / dt^2) and 0.1 m/s^3 on jerk (a difference of
  two accelerations divided by dt).
  """
  length, turn, off_tangent = recovered_arcs(poses)
  if valid is None:
    valid = np.ones(length.shape, bool)
  start_curvature, start_accel = start_within_bounds(
      np.broadcast_to(start_speed, length.shape[:-1]),
      np.broadcast_to(start_curvature, length.shape[:-1]),
      np.broadcast_to(
          0.0 if start_acceleration is None else start_acceleration,
          length.shape[:-1],
      ),
      limits,
  )
  # Each step is an arc, the first one leaving the origin along heading 0.
  np.testing.assert_array_less(np.where(valid, np.abs(off_tangent), 0), 1e-3)
  np.testing.assert_array_less(
      np.where(valid, np.abs(turn) - limits.max_curvature * length, 0), 1e-5
  )
  lateral = np.abs(turn) * length / DT**2  # v^2 kappa = (s / dt)^2 (turn / s)
  np.testing.assert_array_less(
      np.where(valid, lateral, 0), limits.max_lateral_acceleration + 1e-2
  )
  speed = np.concatenate(
      [np.broadcast_to(start_speed, length.shape[:-1])[..., None], length / DT],
      -1,
  )
  accel = np.diff(speed, axis=-1) / DT
  np.testing.assert_array_less(
      np.where(valid, np.abs(accel), 0), limits.max_acceleration + 5e-3
  )
  with_start = np.concatenate([start_accel[..., None], accel], -1)
  jerk = np.abs(np.diff(with_start, axis=-1)) / DT
  if start_acceleration is None:
    jerk[..., 0] = 0.0
  np.testing.assert_array_less(np.where(valid, jerk, 0), limits.max_jerk + 0.1)
  moving = length >= 0.05
  curvature = np.where(moving, turn / np.where(moving, length, 1), 0)
  curvature = np.concatenate([start_curvature[..., None], curvature], -1)
  both_moving = (
      valid
      & moving
      & np.concatenate(
          [np.ones(moving.shape[:-1] + (1,), bool), moving[..., :-1]], -1
      )
  )
  change = np.abs(np.diff(curvature, axis=-1))
  np.testing.assert_array_less(
      np.where(both_moving, change - limits.max_curvature_rate * length, -1),
      2e-4,
  )
