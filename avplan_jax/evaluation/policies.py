"""Planner policies: batched samples -> predicted future ego poses.

Every evaluation (open loop, closed loop, influence) is written against one
signature,

  policy(samples: Sample with leading batch (B,)) -> (B, T, 3),

the predicted poses (x, y, yaw) at t+1..t+T in each sample's ego frame. A policy
must be a pure jnp function so the evaluations can jit, scan and vmap it. The
learned planner is one (`make_model_policy`); the reference policies here pin the
metrics down in tests and give sanity baselines.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from avplan_jax import geometry

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import rasterize


def expert_replay_policy(samples: structs.Sample):
  """The logged expert future seen from the sample's ego frame. (B, T, 3).

  In open loop this is the target itself (ADE 0). In closed loop the ego frame is
  the simulated pose, so this steers back onto the logged path. Steps past the
  scene's end are zero (the sample's padding).
  """
  return jnp.concatenate(
      [samples.ego_future_xy, samples.ego_future_yaw[..., None]], axis=-1
  )


def stand_still_policy(samples: structs.Sample):
  """Predicts the current pose for every future step: (B, T, 3) zeros."""
  future = samples.ego_future_yaw.shape[-1]
  return jnp.zeros(samples.ego_future_yaw.shape[:-1] + (future, 3), jnp.float32)


def constant_velocity_policy(
    speed_mps: float, frame_rate_hz: float = structs.FRAME_RATE_HZ
):
  """A policy driving straight ahead at `speed_mps`: pose t+k at (k*v/f, 0, 0)."""

  def policy(samples: structs.Sample):
    future = samples.ego_future_yaw.shape[-1]
    x = speed_mps / frame_rate_hz * jnp.arange(1, future + 1, dtype=jnp.float32)
    poses = jnp.stack([x, jnp.zeros_like(x), jnp.zeros_like(x)], -1)
    return jnp.broadcast_to(
        poses, samples.ego_future_yaw.shape[:-1] + (future, 3)
    )

  return policy


# Below this chord [m] a path's direction is not told; the heading is kept.
_MIN_HEADING_CHORD_M = 1e-2
HEADINGS = ("model", "path")


def path_headings(xy):
  """Headings of a path leaving the origin (heading 0): (..., T, 2) -> (..., T).

  At point t the direction of the chord from point t-1 to t+1 (the origin
  before the first; the last point uses the chord from t-1 to t), which is the
  tangent at t for a circle through equally spaced points. The car's axis, not
  its motion, is wanted: a chord pointing more than 90 deg away from the previous
  heading (a path that backs up) is turned by pi, and a chord under 1 cm (a
  standing car) keeps the previous heading.
  """
  path = jnp.concatenate([jnp.zeros_like(xy[..., :1, :]), xy], axis=-2)
  ahead = jnp.concatenate([path[..., 2:, :], path[..., -1:, :]], axis=-2)
  chord = ahead - path[..., :-1, :]  # (..., T, 2)
  direction = jnp.arctan2(chord[..., 1], chord[..., 0])
  resolvable = jnp.linalg.norm(chord, axis=-1) >= _MIN_HEADING_CHORD_M

  def step(previous, inputs):
    angle, known = inputs
    flipped = jnp.abs(geometry.wrap_angle(angle - previous)) > jnp.pi / 2
    heading = geometry.wrap_angle(jnp.where(flipped, angle + jnp.pi, angle))
    heading = jnp.where(known, heading, previous)
    return heading, heading

  _, headings = jax.lax.scan(
      step,
      jnp.zeros(direction.shape[:-1], direction.dtype),
      (jnp.moveaxis(direction, -1, 0), jnp.moveaxis(resolvable, -1, 0)),
  )
  return jnp.moveaxis(headings, 0, -1)


def make_model_policy(apply_fn, variables, raster_params, headings="model"):
  """The learned planner as a policy: rasterize every sample, run the model.

  Args:
    apply_fn: the model's `apply`, called as
      `apply_fn(variables, rasters (B, H, W, C), train=False) -> (B, T, 3)`.
    variables: {"params", "batch_stats"} of the model (evaluation mode: the
      BatchNorm running statistics are used, never updated).
    raster_params: static `rasterize.RasterParams` the model was trained with.
    headings: "model", the model's own yaw output, or "path", `path_headings`
      of its predicted positions (for a model trained without the yaw term,
      `config.train.yaw_weight = 0`, whose yaw output is untrained).

  Returns:
    policy(samples (B, ...)) -> (B, T, 3) float32. The weights are closed
    over, so a jitted caller compiles them in as constants. (As inputs of the
    program instead, one compilation would serve every checkpoint, but XLA
    folds constants, so the predictions change in their last bits, and the
    closed loop carries that on: 20 of 36 study scenes stopped at another step,
    issue 32; docs/performance.md.)
  """
  if headings not in HEADINGS:
    raise ValueError(
        f"make_model_policy: headings={headings!r} is not one of " f"{HEADINGS}"
    )

  def policy(samples: structs.Sample):
    rasters = rasterize.rasterize_batch(samples, raster_params)
    poses = apply_fn(variables, rasters, train=False).astype(jnp.float32)
    if headings == "path":
      poses = poses.at[..., 2].set(path_headings(poses[..., :2]))
    return poses

  return policy


def as_pytree(policy):
  """`policy` as a pytree a jitted function can take as an argument: a
  `jax.tree_util.Partial` as it is (its bound arguments the leaves), any
  other callable wrapped without leaves (a static function, compiled per
  policy object)."""
  if isinstance(policy, jax.tree_util.Partial):
    return policy
  return jax.tree_util.Partial(policy)


@jax.jit
def apply_policy(policy, samples):
  """`policy(samples)` compiled, the policy an argument (`as_pytree`): one
  compilation per policy and batch shape, shared by every caller (the open
  loop and its pictures' figure, 8-14 s of compiling at the study preset)."""
  return policy(samples)


def headings_for(config) -> str:
  """The `make_model_policy` headings of a model trained with `config`."""
  return "model" if config.train.yaw_weight > 0 else "path"
