"""The training state: step, parameters, BatchNorm statistics, optimizer state."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp
import optax
from flax.training import train_state


class TrainState(train_state.TrainState):
  """flax's TrainState plus the BatchNorm running statistics.

  Attributes (besides step, params, opt_state, apply_fn, tx):
    batch_stats: the model's "batch_stats" collection (running means and
      variances), updated by every training step, used by evaluation.
  """

  batch_stats: Any


def init_variables(model: nn.Module, rng, raster_shape):
  """Initial {"params", "batch_stats"} of `model` for rasters (B, H, W, C).

  Only the raster's shape matters, so a zero raster is used. Pure: jit it (as
  `loop.initial_state` does), eager initialisation dispatches op by op.
  """
  rasters = jnp.zeros(raster_shape, jnp.float32)
  variables = model.init(rng, rasters, train=False)
  return {"params": variables["params"],
          "batch_stats": variables.get("batch_stats", {})}


def create_train_state(model: nn.Module, tx: optax.GradientTransformation,
                       variables) -> TrainState:
  """A step-0 state holding `variables` ({"params", "batch_stats"}) and a fresh
  optimizer state for `tx`."""
  return TrainState.create(apply_fn=model.apply, params=variables["params"],
                           batch_stats=variables["batch_stats"], tx=tx)
