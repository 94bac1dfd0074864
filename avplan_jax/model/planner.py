"""The raster planner: BEV raster -> T future ego poses (x, y, yaw), ego frame.

A ResNet backbone pools the raster into a feature vector and a linear head reads
out 3 numbers per future step. How those numbers become poses is the trajectory
parametrisation (`config.model.trajectory`):

  "positions": the head outputs each pose directly (l5kit's planning model).
  "deltas":    the head outputs per-step increments and the poses are their
               running sums, so the net predicts a motion rather than T
               unrelated points.

The head runs in float32 whatever the backbone's compute dtype: bfloat16 keeps
~3 significant digits, i.e. ~8 cm at 20 m, the scale of the errors we measure.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from avplan_jax.model import resnet

TRAJECTORIES = ("positions", "deltas")


def poses_from_head(head_output, trajectory: str):
  """Decodes the head's numbers into poses.

  Args:
    head_output: (..., T, 3) raw head output.
    trajectory: "positions" or "deltas" (see the module docstring).

  Returns:
    (..., T, 3) poses (x [m], y [m], yaw [rad]) in the ego frame.
  """
  if trajectory == "positions":
    return head_output
  if trajectory == "deltas":
    return jnp.cumsum(head_output, axis=-2)
  raise ValueError(
      f"config.model.trajectory={trajectory!r} is not one of {TRAJECTORIES}"
  )


class Planner(nn.Module):
  """Backbone + linear trajectory head.

  Attributes:
    backbone: module mapping (B, H, W, C) rasters to (B, F) features; called
      as `backbone(rasters, train=...)`.
    future_frames: T, the number of predicted poses.
    trajectory: output parametrisation, one of `TRAJECTORIES`.
  """

  backbone: nn.Module
  future_frames: int
  trajectory: str

  @nn.compact
  def __call__(self, rasters, train: bool):
    """rasters: (B, H, W, C) -> (B, T, 3) float32 poses in the ego frame."""
    features = self.backbone(rasters, train=train)
    head = nn.Dense(3 * self.future_frames, dtype=jnp.float32, name="head")
    raw = head(features.astype(jnp.float32))
    raw = raw.reshape(raw.shape[:-1] + (self.future_frames, 3))
    return poses_from_head(raw, self.trajectory)


def planner_from_config(config) -> Planner:
  """The planner described by `config.model`, predicting `config.data.future_frames`."""
  model = config.model
  if model.trajectory not in TRAJECTORIES:
    raise ValueError(
        f"config.model.trajectory={model.trajectory!r} is not one of "
        f"{TRAJECTORIES}"
    )
  backbone = resnet.backbone_from_name(model.name, model.width, model.dtype)
  return Planner(
      backbone=backbone,
      future_frames=config.data.future_frames,
      trajectory=model.trajectory,
  )
