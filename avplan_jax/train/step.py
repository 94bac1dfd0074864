"""The jitted training and evaluation steps.

A training step is, all on device: prepare_inputs (degrade -> perturb ->
rasterize, see `avplan_jax.train.inputs`) -> planner -> loss -> AdamW update.
Its randomness is `fold_in(key(seed), step)`, so a resumed run replays the same
keys without saving one. Evaluation never degrades or perturbs.

`prepare_inputs(samples, key, train) -> (rasters, target)` is a parameter, so the
step does not depend on how rasters are made; with train=False it must not use
the key (evaluation passes None).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import optax

from avplan_jax.data import structs
from avplan_jax.train import loss as loss_lib
from avplan_jax.train import state as state_lib

PrepareInputs = Callable[
    [structs.Sample, jax.Array, bool],
    tuple[jax.Array, loss_lib.TrajectoryTarget],
]

# Independent random streams derived from the run's seed.
INIT_STREAM = 0
STEP_STREAM = 1
DEGRADE_STREAM = 2  # the degradation seed, unless config.degrade.seed pins it


def stream_key(seed: int, stream: int):
  """The root key of one random stream (INIT_STREAM, STEP_STREAM, ...) of a run."""
  return jax.random.fold_in(jax.random.key(seed), stream)


def step_key(seed: int, step):
  """Key of training step `step` (() int, may be traced): fold_in(stream, step)."""
  return jax.random.fold_in(stream_key(seed, STEP_STREAM), step)


def train_step(
    state: state_lib.TrainState,
    samples: structs.Sample,
    *,
    prepare_inputs: PrepareInputs,
    seed: int,
    yaw_weight: float,
    learning_rate_fn: optax.Schedule,
):
  """One optimizer step on a batch.

  Args:
    state: current state (step s).
    samples: `Sample` batch, leading dim B.
    prepare_inputs: samples, key, train -> ((B, H, W, C) rasters, target).
    seed: run seed; the step's key is `step_key(seed, state.step)`.
    yaw_weight: weight of the heading term of the loss.
    learning_rate_fn: the optimizer's schedule (only logged here).

  Returns:
    (state at step s + 1, metrics) with scalar metrics "loss", "ade", "fde",
    "grad_norm" (of the loss gradient) and "learning_rate" (used by this step).
  """
  rasters, target = prepare_inputs(samples, step_key(seed, state.step), True)

  def loss_fn(params):
    predicted, updates = state.apply_fn(
        {"params": params, "batch_stats": state.batch_stats},
        rasters,
        train=True,
        mutable=["batch_stats"],
    )
    loss = loss_lib.trajectory_loss(predicted, target, yaw_weight)
    return loss, (predicted, updates["batch_stats"])

  grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
  (loss, (predicted, batch_stats)), grads = grad_fn(state.params)
  metrics = {
      "loss": loss,
      "ade": loss_lib.average_displacement(predicted, target),
      "fde": loss_lib.final_displacement(predicted, target),
      "grad_norm": optax.global_norm(grads),
      "learning_rate": jnp.asarray(learning_rate_fn(state.step), jnp.float32),
  }
  new_state = state.apply_gradients(grads=grads, batch_stats=batch_stats)
  return new_state, metrics


def predict(state: state_lib.TrainState, rasters):
  """(B, H, W, C) rasters -> (B, T, 3) planned poses, BatchNorm in eval mode."""
  return state.apply_fn(
      {"params": state.params, "batch_stats": state.batch_stats},
      rasters,
      train=False,
  )


def eval_step(
    state: state_lib.TrainState,
    samples: structs.Sample,
    sample_valid,
    *,
    prepare_inputs: PrepareInputs,
    yaw_weight: float,
):
  """Sums over an AV-grade batch (no degradation, no perturbation).

  Sums, not means, so batches combine exactly: ADE = displacement_sum /
  valid_steps, loss = loss_sum / samples.

  Args:
    state: the state evaluated.
    samples: `Sample` batch, leading dim B.
    sample_valid: (B,) bool, false for padding samples (left out of the sums).

  Returns:
    Dict of scalars "loss_sum", "displacement_sum", "valid_steps", "samples".
  """
  # No randomness without training (no perturbation): no key.
  rasters, target = prepare_inputs(samples, None, False)
  target = target.replace(valid=target.valid & sample_valid[:, None])
  predicted = predict(state, rasters)
  per_sample = jnp.where(
      sample_valid, loss_lib.per_sample_loss(predicted, target, yaw_weight), 0.0
  )
  displacement = loss_lib.displacement_per_step(predicted[..., :2], target)
  return {
      "loss_sum": per_sample.sum(),
      "displacement_sum": displacement.sum(),
      "valid_steps": target.valid.sum().astype(jnp.float32),
      "samples": sample_valid.sum().astype(jnp.float32),
  }


def make_train_step(
    prepare_inputs: PrepareInputs,
    *,
    seed: int,
    yaw_weight: float,
    learning_rate_fn: optax.Schedule,
    state_sharding,
    batch_sharding,
):
  """`train_step` jitted for data parallelism.

  Args:
    state_sharding: sharding of the state (replicated over the mesh).
    batch_sharding: sharding of the batch (split along 'data').

  Returns:
    (state, samples) -> (state, metrics); the input state is donated. Metrics
    come back replicated.
  """
  step = functools.partial(
      train_step,
      prepare_inputs=prepare_inputs,
      seed=seed,
      yaw_weight=yaw_weight,
      learning_rate_fn=learning_rate_fn,
  )
  return jax.jit(
      step,
      in_shardings=(state_sharding, batch_sharding),
      out_shardings=(state_sharding, state_sharding),
      donate_argnums=(0,),
  )


def make_eval_step(
    prepare_inputs: PrepareInputs,
    *,
    yaw_weight: float,
    state_sharding,
    batch_sharding,
):
  """`eval_step` jitted like `make_train_step`: (state, samples, sample_valid)
  -> sums; the state is not donated."""
  step = functools.partial(
      eval_step, prepare_inputs=prepare_inputs, yaw_weight=yaw_weight
  )
  return jax.jit(
      step,
      in_shardings=(state_sharding, batch_sharding, batch_sharding),
      out_shardings=state_sharding,
  )
