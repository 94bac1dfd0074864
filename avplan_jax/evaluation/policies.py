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

import jax.numpy as jnp

from avplan_jax.data import structs
from avplan_jax.pipeline import rasterize


def expert_replay_policy(samples: structs.Sample):
  """The logged expert future seen from the sample's ego frame. (B, T, 3).

  In open loop this is the target itself (ADE 0). In closed loop the ego frame is
  the simulated pose, so this steers back onto the logged path. Steps past the
  scene's end are zero (the sample's padding).
  """
  return jnp.concatenate(
      [samples.ego_future_xy, samples.ego_future_yaw[..., None]], axis=-1)


def stand_still_policy(samples: structs.Sample):
  """Predicts the current pose for every future step: (B, T, 3) zeros."""
  future = samples.ego_future_yaw.shape[-1]
  return jnp.zeros(samples.ego_future_yaw.shape[:-1] + (future, 3), jnp.float32)


def constant_velocity_policy(speed_mps: float, frame_rate_hz: float =
                             structs.FRAME_RATE_HZ):
  """A policy driving straight ahead at `speed_mps`: pose t+k at (k*v/f, 0, 0)."""

  def policy(samples: structs.Sample):
    future = samples.ego_future_yaw.shape[-1]
    x = speed_mps / frame_rate_hz * jnp.arange(1, future + 1, dtype=jnp.float32)
    poses = jnp.stack([x, jnp.zeros_like(x), jnp.zeros_like(x)], -1)
    return jnp.broadcast_to(poses, samples.ego_future_yaw.shape[:-1] + (future, 3))

  return policy


def make_model_policy(apply_fn, variables, raster_params):
  """The learned planner as a policy: rasterize every sample, run the model.

  Args:
    apply_fn: the model's `apply`, called as
      `apply_fn(variables, rasters (B, H, W, C), train=False) -> (B, T, 3)`.
    variables: {"params", "batch_stats"} of the model (evaluation mode: the
      BatchNorm running statistics are used, never updated).
    raster_params: static `rasterize.RasterParams` the model was trained with.

  Returns:
    policy(samples (B, ...)) -> (B, T, 3) float32.
  """

  def policy(samples: structs.Sample):
    rasters = rasterize.rasterize_batch(samples, raster_params)
    return apply_fn(variables, rasters, train=False).astype(jnp.float32)

  return policy
