"""Ackermann trajectory perturbation of training samples (ChauffeurNet / l5kit style).

With probability p per sample, the current ego pose is shifted by an offset
(longitudinal, lateral, yaw) drawn from zero-mean normals with the configured
standard deviations (l5kit planning defaults 1.5 m, 0.5 m, pi/6), each clipped to
+-`clip_std` standard deviations (2 by default: keeps the bulk of the normal and
drops the rare extreme draws). Lateral and yaw offsets are zeroed when the expert
barely moves (speed below `min_speed`): a standing car cannot be sideways or turned
relative to its own path.

p = 0 returns the sample bitwise unchanged: the result is
`where(apply, perturbed, original)` leaf by leaf with `apply` all-false.

The sample is re-expressed at the perturbed pose as closed loop would see it
(`reframe`); why the ego history is carried along rigidly, and how the target
rejoins the expert future (`ackermann.fit_rejoining`): `_perturb_one`.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs
from avplan_jax.pipeline.perturb import ackermann

# The rejoin fits by `config.perturb.solver` name (`ackermann.SOLVERS`).
# Static: a string cannot be traced.
SOLVERS = ackermann.SOLVERS
# The base config's solver; a config written before `perturb.solver` existed
# ran "lm_autodiff" (the first edition's rows).
DEFAULT_SOLVER = "lm_reduced"
SOLVER_BEFORE_THE_FIELD = "lm_autodiff"
# Fits that cost more than the sort and gathers of skipping unperturbed chunks
# (`perturb_batch`); "lm_reduced" is cheaper than them (bench_degrade_perturb).
WORTH_SKIPPING = frozenset({"lm_autodiff", "lm_fast"})


def checked_solver(name: str) -> str:
  """`name` if it names one of `SOLVERS`, else ValueError listing them."""
  if name not in SOLVERS:
    raise ValueError(
        f"config.perturb.solver must be one of {sorted(SOLVERS)}, got {name!r}"
    )
  return name


class PerturbParams(NamedTuple):
  """Perturbation knobs (a pytree of floats: traced by `perturb_sample`'s jit).

  Attributes:
    probability: p, chance that a sample is perturbed.
    longitudinal_std_m, lateral_std_m, yaw_std_rad: offset standard deviations.
    clip_std: offsets are clipped to +-clip_std standard deviations.
    max_curvature: K [1/m]; max_curvature_rate: R [1/m per m];
    max_acceleration: A [m/s^2]; max_lateral_acceleration: L [m/s^2] on
    |v^2 kappa|; max_jerk: J [m/s^3]: hard bounds of the rejoining trajectory.
    min_speed: [m/s] below this expert speed, no lateral / yaw offset.
  """

  probability: float = 0.5
  longitudinal_std_m: float = 1.5
  lateral_std_m: float = 0.5
  yaw_std_rad: float = math.pi / 6
  clip_std: float = 2.0
  max_curvature: float = 0.3
  max_curvature_rate: float = 0.3
  max_acceleration: float = 3.0
  max_lateral_acceleration: float = 4.0
  max_jerk: float = 5.0
  min_speed: float = 0.5

  @classmethod
  def from_config(cls, perturb_config) -> "PerturbParams":
    """Builds params from `config.perturb`; ValueError names a bad field."""
    params = cls(**{name: float(perturb_config[name]) for name in cls._fields})
    return params.validated(prefix="config.perturb.")

  def validated(self, prefix: str = "PerturbParams.") -> "PerturbParams":
    """Returns self, or raises ValueError naming the first out-of-range field."""
    for name, value in self._asdict().items():
      if name == "probability":
        ok, expected = 0 <= value <= 1, "in [0, 1]"
      elif name.startswith("max_"):
        ok, expected = 0 < value < math.inf, "finite and > 0"
      else:
        ok, expected = 0 <= value < math.inf, "finite and >= 0"
      if not ok:  # NaN fails every comparison, so it lands here too
        raise ValueError(f"{prefix}{name} must be {expected}, got {value!r}")
    return self

  @property
  def limits(self) -> ackermann.KinematicLimits:
    return ackermann.KinematicLimits(
        max_curvature=self.max_curvature,
        max_curvature_rate=self.max_curvature_rate,
        max_acceleration=self.max_acceleration,
        max_lateral_acceleration=self.max_lateral_acceleration,
        max_jerk=self.max_jerk,
    )


def expert_start_motion(sample: structs.Sample):
  """The expert's speed, curvature and acceleration at the current frame.

  Speed and curvature are taken from the arc of the first future step
  (t -> t+1); where that step is invalid (scene end), from the last history step
  (t-1 -> t); else 0. The acceleration is the change of speed between these two
  arcs over one step where both are valid, else 0.

  Args:
    sample: `Sample` with any leading batch dimensions.

  Returns:
    speed: (...) [m/s]; curvature: (...) [1/m]; acceleration: (...) [m/s^2].
  """

  def first_arc(xy_from, yaw_from, xy_to, yaw_to):
    length, curvature = ackermann.step_arcs(
        jnp.stack([xy_from, xy_to], axis=-2), jnp.stack([yaw_from, yaw_to], -1)
    )
    return length[..., 0] / ackermann.STEP_S, curvature[..., 0]

  ahead_speed, ahead_curvature = first_arc(
      sample.ego_history_xy[..., 0, :],
      sample.ego_history_yaw[..., 0],
      sample.ego_future_xy[..., 0, :],
      sample.ego_future_yaw[..., 0],
  )
  behind_speed, behind_curvature = first_arc(
      sample.ego_history_xy[..., 1, :],
      sample.ego_history_yaw[..., 1],
      sample.ego_history_xy[..., 0, :],
      sample.ego_history_yaw[..., 0],
  )
  has_ahead = sample.ego_future_valid[..., 0] & sample.ego_history_valid[..., 0]
  has_behind = (
      sample.ego_history_valid[..., 1] & sample.ego_history_valid[..., 0]
  )
  speed = jnp.where(
      has_ahead, ahead_speed, jnp.where(has_behind, behind_speed, 0.0)
  )
  curvature = jnp.where(
      has_ahead, ahead_curvature, jnp.where(has_behind, behind_curvature, 0.0)
  )
  acceleration = jnp.where(
      has_ahead & has_behind,
      (ahead_speed - behind_speed) / ackermann.STEP_S,
      0.0,
  )
  return speed, curvature, acceleration


def draw_offset(key, params: PerturbParams, expert_speed):
  """(3,) offset pose (longitudinal, lateral, yaw) in the current ego frame.

  Args:
    key: PRNG key.
    params: standard deviations, clip and `min_speed`.
    expert_speed: () expert speed [m/s]; below `min_speed` lateral and yaw are 0.
  """
  std = jnp.stack(
      [
          jnp.asarray(params.longitudinal_std_m, jnp.float32),
          jnp.asarray(params.lateral_std_m, jnp.float32),
          jnp.asarray(params.yaw_std_rad, jnp.float32),
      ]
  )
  unit = jnp.clip(
      jax.random.normal(key, (3,)), -params.clip_std, params.clip_std
  )
  moving = expert_speed >= params.min_speed
  return unit * std * jnp.stack([1.0, moving, moving]).astype(jnp.float32)


def _reframe_points(points, valid, offset):
  """(..., K, 2) points valid (..., K) -> the frame of `offset` (3,); padding kept.

  `geometry.to_frame` as one affine map x @ M + b (M, b from the offset once):
  one multiply-add pass over the points, where the rotation of the shifted
  points took two (equal to float rounding).
  """
  c, s = jnp.cos(offset[2]), jnp.sin(offset[2])
  rows = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])  # x', y' of x, y
  shift = -(offset[0] * rows[0] + offset[1] * rows[1])
  moved = points[..., :1] * rows[0] + points[..., 1:] * rows[1] + shift
  return jnp.where(valid[..., None], moved, points)


def _reframe_yaw(yaw, valid, offset):
  return jnp.where(valid, geometry.wrap_angle(yaw - offset[2]), yaw)


def reframe(sample: structs.Sample, offset) -> structs.Sample:
  """An unbatched sample seen from the ego moved to `offset`.

  The perturbed sample is what the planner would see standing at the perturbed
  pose, as in closed loop (`evaluation.closed_loop`: `build_sample` at the
  simulated pose of a scene whose ego path is the path driven): agents, map
  polylines and the expert future are re-expressed in the new frame, velocities
  rotated, `ego_pose` composed with the offset, and the current ego is at the
  origin with heading 0 (its box at the raster centre). The N agents and M lane
  chunks kept are still the ones nearest the logged pose.

  Args:
    sample: unbatched `Sample`.
    offset: (3,) pose (x, y, yaw) of the new ego frame in the current ego frame.

  Returns:
    The sample in the new frame: expert future, agents (history, future,
    velocity) and map moved; `ego_pose` composed; the ego history unchanged (it
    moves with the ego: current ego at the origin, see `_perturb_one`);
    padding left as it was.
  """
  exists = sample.agent_exists
  sample_map = sample.map
  return sample.replace(
      ego_pose=geometry.compose(sample.ego_pose, offset),
      ego_future_xy=_reframe_points(
          sample.ego_future_xy, sample.ego_future_valid, offset
      ),
      ego_future_yaw=_reframe_yaw(
          sample.ego_future_yaw, sample.ego_future_valid, offset
      ),
      agent_xy=_reframe_points(sample.agent_xy, sample.agent_valid, offset),
      agent_yaw=_reframe_yaw(sample.agent_yaw, sample.agent_valid, offset),
      agent_velocity=jnp.where(
          exists[:, None],
          geometry.rotate(sample.agent_velocity, -offset[2]),
          sample.agent_velocity,
      ),
      agent_future_xy=_reframe_points(
          sample.agent_future_xy, sample.agent_future_valid, offset
      ),
      agent_future_yaw=_reframe_yaw(
          sample.agent_future_yaw, sample.agent_future_valid, offset
      ),
      map=sample_map.replace(
          lane_left=_reframe_points(
              sample_map.lane_left, sample_map.lane_valid, offset
          ),
          lane_right=_reframe_points(
              sample_map.lane_right, sample_map.lane_valid, offset
          ),
          crosswalk=_reframe_points(
              sample_map.crosswalk, sample_map.crosswalk_valid, offset
          ),
      ),
  )


def applies(key, params: PerturbParams):
  """() bool: whether `_perturb_one` with this key perturbs its sample."""
  apply_key, _ = jax.random.split(key)
  # uniform in [0, 1) < p: never true for p = 0, always true for p = 1.
  return jax.random.uniform(apply_key) < params.probability


def rejoin_problem(sample: structs.Sample, params: PerturbParams, key):
  """What the rejoin fit of `_perturb_one` starts from, for an unbatched sample.

  Returns:
    (moved, speed, curvature, acceleration): the sample reframed at the offset
    `key` draws (`reframe`), and the expert's start motion () each
    (`expert_start_motion`).
  """
  _, offset_key = jax.random.split(key)  # the first decides (`applies`)
  speed, curvature, acceleration = expert_start_motion(sample)
  offset = draw_offset(offset_key, params, speed)
  return reframe(sample, offset), speed, curvature, acceleration


def _perturb_one(
    sample: structs.Sample, params: PerturbParams, key, solver: str
):
  """`perturb_sample` for an unbatched sample.

  The ego history moves with the perturbation: it is left as it is in the ego
  frame, i.e. the logged past rigidly carried along with the current pose, as if
  the ego had driven the expert's last H frames offset by the perturbation. Why
  this history rather than one that blends from the logged past into the new
  pose (what the fit of l5kit's current `AckermanPerturbation` does, anchored at
  the oldest history frame):

  * it leads into the pose plausibly: its last step has exactly the speed,
    curvature and acceleration the target starts with (`expert_start_motion`),
    so history and target join without a kink; a blend would show a sideways
    drift and a turn that the target does not continue;
  * it carries no cue: a blended history starts on the logged path and points at
    it, the very answer the target rejoins (the cue this module must not give);
    the carried history tells nothing about where the logged path lies;
  * it is a closed-loop history: a planner that drifted off the log with the
    expert's motion has driven exactly such a path.

  The target `ego_future_xy/yaw` is replaced by `ackermann.fit_rejoining`: a
  trajectory that starts at the perturbed pose (the new origin, heading 0) with
  the expert's current speed, acceleration and curvature, obeys hard curvature,
  curvature-rate, acceleration, jerk and lateral-acceleration bounds at every
  step, and rejoins the expert future by the end of the horizon when the bounds
  allow it. Not every offset within the clip can be undone in 1.2 s (e.g. 3 m
  longitudinal needs more than A tau^2 / 4 = 1.08 m of catch-up; turning 60 deg
  back at 10 m/s needs 0.87 rad/s of yaw rate where L / v allows 0.4); those
  targets head back as hard as the bounds allow. `ego_future_valid` is
  unchanged; invalid steps stay zero.
  """
  moved, speed, curvature, acceleration = rejoin_problem(sample, params, key)
  poses, _ = SOLVERS[solver](
      moved.ego_future_xy,
      moved.ego_future_yaw,
      moved.ego_future_valid,
      speed,
      curvature,
      params.limits,
      acceleration,
  )
  valid = sample.ego_future_valid
  moved = moved.replace(
      ego_future_xy=jnp.where(valid[:, None], poses[:, :2], 0.0),
      ego_future_yaw=jnp.where(valid, poses[:, 2], 0.0),
  )
  apply = applies(key, params)
  return jax.tree.map(
      lambda new, old: jnp.where(apply, new, old), moved, sample
  )


@functools.partial(jax.jit, static_argnames="solver")
def perturb_sample(
    sample: structs.Sample,
    params: PerturbParams,
    key,
    solver: str = DEFAULT_SOLVER,
) -> structs.Sample:
  """Perturbs the ego of a training sample (or of each sample of a batch).

  Args:
    sample: `Sample`, unbatched or with leading batch dimensions (each sample
      then gets its own sub-key of `key`).
    params: perturbation knobs (traced: one compilation for every setting).
    key: PRNG key.
    solver: name of the rejoin fit in `SOLVERS` (static).

  Returns:
    The sample, with probability p seen from a perturbed ego pose and with a
    kinematically feasible rejoining future as its target; else unchanged.
  """
  solver = checked_solver(solver)
  batch = sample.scene_index.shape
  if not batch:
    return _perturb_one(sample, params, key, solver)
  keys = jax.random.split(key, math.prod(batch))
  flat = jax.tree.map(
      lambda x: x.reshape((-1,) + x.shape[len(batch) :]), sample
  )
  out = perturb_batch(flat, params, keys, solver)
  return jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), out)


# Each chunk of the fit a multiple of this many samples: XLA's CPU code runs
# a vectorised loop body over the batch plus a scalar remainder, whose math
# rounds differently (chunks of 5 and 3 of a batch of 10 moved poses by one
# float step), and 16 float32 lanes are the widest (AVX-512).
_CHUNK_MULTIPLE = 16


def _chunk_sizes(batch: int) -> tuple[int, ...]:
  """Chunks of a batch whose fits may be skipped: a half and two quarters,
  each a multiple of `_CHUNK_MULTIPLE`, or () if the batch has no such split."""
  if batch % (4 * _CHUNK_MULTIPLE):
    return ()
  return (batch // 2, batch // 4, batch // 4)


def perturb_batch(
    samples: structs.Sample,
    params: PerturbParams,
    keys,
    solver: str = DEFAULT_SOLVER,
    skip_unperturbed: bool = False,
) -> structs.Sample:
  """`perturb_sample` of each sample of a batch (B, ...), each with its key.

  Args:
    samples: `Sample` batch (B, ...).
    params: perturbation knobs.
    keys: (B,) PRNG keys, one per sample.
    solver: name of the rejoin fit in `SOLVERS` (static).
    skip_unperturbed: static; fit only the chunks of the batch that hold a
      perturbed sample. The samples to perturb go first (in order) and the
      batch is cut into a half and two quarters; a chunk none of whose samples
      is perturbed is returned as it is (`lax.cond`) instead of being fitted
      and thrown away. The same samples to the bit (the chunks are whole
      multiples of the vector width, see `_CHUNK_MULTIPLE`; tests check it);
      batches of other sizes than multiples of 64 are fitted whole. For one
      device, where a `lax.cond` runs one branch: the sort gathers across the
      batch, and under `vmap` both branches run.

  Returns:
    The samples, each as `perturb_sample` returns it with its key.
  """
  fit = jax.vmap(
      functools.partial(_perturb_one, solver=checked_solver(solver)),
      in_axes=(0, None, 0),
  )
  sizes = _chunk_sizes(keys.shape[0]) if skip_unperturbed else ()
  if not sizes:
    return fit(samples, params, keys)
  chosen = jax.vmap(applies, in_axes=(0, None))(keys, params)
  order = jnp.argsort(~chosen, stable=True)
  perturbed = jnp.sum(chosen)
  ordered, ordered_keys = jax.tree.map(lambda x: x[order], (samples, keys))
  chunks, start = [], 0
  for size in sizes:
    cut = slice(start, start + size)
    part = jax.tree.map(lambda x, cut=cut: x[cut], ordered)
    part_keys = ordered_keys[cut]
    chunks.append(
        jax.lax.cond(
            perturbed > start,
            lambda part, part_keys: fit(part, params, part_keys),
            lambda part, part_keys: part,
            part,
            part_keys,
        )
    )
    start += size
  joined = jax.tree.map(lambda *parts: jnp.concatenate(parts), *chunks)
  back = jnp.argsort(order)  # where each sample went
  return jax.tree.map(lambda x: x[back], joined)
