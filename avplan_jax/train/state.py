"""The training state: step, parameters, BatchNorm statistics, optimizer state."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax.training import train_state

# An initialiser runs once, but its many random draws take XLA:CPU's optimiser
# ~10 s to compile even for a tiny net; unoptimised it compiles in ~1 s (and
# draws the same weights to within an ulp). Other backends compile it quickly.
_CPU_INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}


def run_initializer(fn, *args, out_shardings=None):
  """fn(*args), jitted and compiled for this one call (on CPU, unoptimised).

  For functions run once per process, such as `model.init`, whose compile time
  would dominate their run time.
  """
  lowered = jax.jit(fn, out_shardings=out_shardings).lower(*args)
  on_cpu = jax.default_backend() == "cpu"
  return lowered.compile(
      compiler_options=_CPU_INIT_COMPILER_OPTIONS if on_cpu else None
  )(*args)


class TrainState(train_state.TrainState):
  """flax's TrainState plus the BatchNorm running statistics.

  Attributes (besides step, params, opt_state, apply_fn, tx):
    batch_stats: the model's "batch_stats" collection (running means and
      variances), updated by every training step, used by evaluation.
  """

  batch_stats: Any


def init_variables(model: nn.Module, rng, raster_shape):
  """Initial {"params", "batch_stats"} of `model` for rasters (B, H, W, C).

  Only the raster's shape matters, so a zero raster is used. Pure: run it
  through `run_initializer` (eager initialisation dispatches op by op).
  """
  rasters = jnp.zeros(raster_shape, jnp.float32)
  variables = model.init(rng, rasters, train=False)
  return {
      "params": variables["params"],
      "batch_stats": variables.get("batch_stats", {}),
  }


def create_train_state(
    model: nn.Module, tx: optax.GradientTransformation, variables
) -> TrainState:
  """A step-0 state holding `variables` ({"params", "batch_stats"}) and a fresh
  optimizer state for `tx`."""
  return TrainState.create(
      apply_fn=model.apply,
      params=variables["params"],
      batch_stats=variables["batch_stats"],
      tx=tx,
  )
