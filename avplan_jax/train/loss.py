"""The imitation loss of the study and the displacement metrics that share it.

Per sample, l = sum_t ||p_t - p*_t||_2 + yaw_weight * sum_t |wrap(yaw_t - yaw*_t)|
over the valid future steps t; the batch loss is the mean of l over the batch.
The study's loss (eq. 1) is the position term alone: `config.train.yaw_weight`
is 0 by default, and a model trained so has no trained heading output (the
closed-loop policy then takes headings from the predicted path, see
`evaluation.policies`). ADE is the mean displacement over valid steps.

FDE, one definition for training and evaluation (`evaluation.open_loop` reads
it with `at_last_valid_step` too): the displacement at each sample's last valid
future step (step T, or the scene's last frame near its end), averaged over the
samples with at least one valid step.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs


@flax.struct.dataclass
class TrajectoryTarget:
  """The expert's future, the planner's regression target.

  Attributes:
    xy: (..., T, 2) future ego centres in the ego frame [m].
    yaw: (..., T) future ego headings in the ego frame [rad].
    valid: (..., T) bool, false past the scene's end.
  """

  xy: jnp.ndarray
  yaw: jnp.ndarray
  valid: jnp.ndarray

  @classmethod
  def from_sample(cls, sample: structs.Sample) -> "TrajectoryTarget":
    return cls(
        xy=sample.ego_future_xy,
        yaw=sample.ego_future_yaw,
        valid=sample.ego_future_valid,
    )


def safe_norm(vectors):
  """(..., D) -> (...) Euclidean norm whose gradient at 0 is 0 (not NaN).

  The plain norm's gradient is x / |x|, NaN at x = 0, which happens for padded
  steps where prediction and (zeroed) target may coincide; the NaN would survive
  a later `jnp.where` mask in the backward pass, so the square root is guarded.
  """
  squared = jnp.sum(jnp.square(vectors), axis=-1)
  positive = squared > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def displacement_per_step(predicted_xy, target: TrajectoryTarget):
  """(..., T, 2) predicted centres -> (..., T) L2 error [m], 0 at invalid steps."""
  error = safe_norm(predicted_xy - target.xy)
  return jnp.where(target.valid, error, 0.0)


def yaw_error_per_step(predicted_yaw, target: TrajectoryTarget):
  """(..., T) predicted headings -> (..., T) |wrapped error| [rad], 0 if invalid."""
  error = jnp.abs(geometry.wrap_angle(predicted_yaw - target.yaw))
  return jnp.where(target.valid, error, 0.0)


def per_sample_loss(predicted, target: TrajectoryTarget, yaw_weight):
  """(..., T, 3) predicted poses -> (...) summed position + weighted yaw error."""
  position = displacement_per_step(predicted[..., :2], target).sum(axis=-1)
  heading = yaw_error_per_step(predicted[..., 2], target).sum(axis=-1)
  return position + yaw_weight * heading


def trajectory_loss(predicted, target: TrajectoryTarget, yaw_weight):
  """(B, T, 3) predicted poses -> () batch-mean of `per_sample_loss`."""
  return jnp.mean(per_sample_loss(predicted, target, yaw_weight))


def average_displacement(predicted, target: TrajectoryTarget):
  """(..., T, 3) predicted poses -> () ADE over all valid steps of the batch [m].

  0 when no step is valid (rather than NaN), so an all-padding batch cannot
  poison a running mean.
  """
  total = displacement_per_step(predicted[..., :2], target).sum()
  count = target.valid.sum()
  return total / jnp.maximum(count, 1)


def mean_displacement_per_step(predicted, target: TrajectoryTarget):
  """(..., T, 3) predicted poses -> (T,) error at each horizon step, averaged
  over the samples where that step is valid [m] (0 where none is)."""
  error = displacement_per_step(predicted[..., :2], target)
  batch_axes = tuple(range(error.ndim - 1))
  count = target.valid.sum(axis=batch_axes)
  return error.sum(axis=batch_axes) / jnp.maximum(count, 1)


def last_valid_index(valid):
  """(..., T) bool -> (...) int32 index of the last true entry (0 if none)."""
  future = valid.shape[-1]
  last = future - 1 - jnp.argmax(valid[..., ::-1], axis=-1)
  return jnp.where(valid.any(-1), last, 0).astype(jnp.int32)


def at_last_valid_step(per_step, valid):
  """(..., T) values, (..., T) bool -> (...) the value at each row's last valid
  step, 0 where no step is valid: the FDE's step (module docstring)."""
  final = jnp.take_along_axis(per_step, last_valid_index(valid)[..., None], -1)[
      ..., 0
  ]
  return jnp.where(valid.any(-1), final, 0.0)


def final_displacement(predicted, target: TrajectoryTarget):
  """(..., T, 3) predicted poses -> () FDE [m] (module docstring) of the batch:
  mean over the samples with a valid step of the error at their last valid
  step (0 when none has one)."""
  error = displacement_per_step(predicted[..., :2], target)
  final = at_last_valid_step(error, target.valid)
  return final.sum() / jnp.maximum(target.valid.any(-1).sum(), 1)
