"""A training phase and everything it fixes before its first step.

Pre-training and fine-tuning are both one `Phase` (epochs, peak learning rate,
degraded input or not) read off the config. `plan_phase` turns a phase and the
size of its batch source into a `PhasePlan`: the model, the learning-rate
schedule over the phase's steps, the optimizer, the step count and the device
mesh. Nothing here touches a workdir, a checkpoint or a batch.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import optax

from avplan_jax.model import planner
from avplan_jax.train import host_devices
from avplan_jax.train import optimizer as optimizer_lib
from avplan_jax.train import sharding


@dataclasses.dataclass(frozen=True)
class Phase:
  """What distinguishes pre-training from fine-tuning.

  Attributes:
    name: "train" or "finetune" (the metrics' "phase").
    epochs: epochs over the batch source.
    learning_rate: peak learning rate of the schedule.
    degrade: apply `config.degrade` to the training inputs.
  """

  name: str
  epochs: int
  learning_rate: float
  degrade: bool


def pretraining(config) -> Phase:
  """Pre-training on (degraded) data: config.train.epochs at the base rate."""
  return Phase(
      name="train",
      epochs=config.train.epochs,
      learning_rate=config.train.learning_rate,
      degrade=True,
  )


def finetuning(config) -> Phase:
  """Fine-tuning on AV-grade data: config.finetune.epochs at learning_rate *
  finetune.learning_rate_factor, without degradation."""
  return Phase(
      name="finetune",
      epochs=config.finetune.epochs,
      learning_rate=(
          config.train.learning_rate * config.finetune.learning_rate_factor
      ),
      degrade=False,
  )


def total_steps(steps_per_epoch: int, epochs: int, max_steps: int) -> int:
  """Optimizer steps of a phase: epochs * steps_per_epoch, capped by max_steps > 0."""
  steps = steps_per_epoch * epochs
  return min(steps, max_steps) if max_steps > 0 else steps


class PhasePlan(NamedTuple):
  """Everything a phase fixes before its first step.

  Attributes:
    model: the planner.
    schedule: learning rate per step.
    tx: the optimizer.
    num_steps: optimizer steps of the phase.
    mesh: the data-parallel device mesh.
  """

  model: planner.Planner
  schedule: optax.Schedule
  tx: optax.GradientTransformation
  num_steps: int
  mesh: jax.sharding.Mesh


def plan_phase(config, phase: Phase, steps_per_epoch: int) -> PhasePlan:
  """Model, optimizer and step count of `phase` over a source of that size."""
  train_config = config.train
  num_steps = total_steps(steps_per_epoch, phase.epochs, train_config.max_steps)
  schedule = optimizer_lib.learning_rate_schedule(
      train_config.schedule,
      phase.learning_rate,
      train_config.warmup_steps,
      num_steps,
  )
  return PhasePlan(
      model=planner.planner_from_config(config),
      schedule=schedule,
      tx=optimizer_lib.make_optimizer(schedule, train_config.weight_decay),
      num_steps=num_steps,
      mesh=sharding.data_mesh(host_devices.training_devices(config)),
  )


def raster_shape(prepare_inputs, host_batch) -> tuple[int, int, int]:
  """(H, W, C) of the rasters `prepare_inputs` makes, without making any."""
  spec = jax.eval_shape(lambda s: prepare_inputs(s, None, False)[0], host_batch)
  return tuple(spec.shape[1:])
