"""Open-loop evaluation during training: loss and ADE after every epoch.

The training loop calls the evaluator after each epoch and after its last
step; its result becomes a metrics record of phase "eval". Evaluation always
sees AV-grade input (`step.make_eval_step`) and leaves the padding samples of
a final, partial batch out of its means.
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import numpy as np

from avplan_jax.train import batch_source
from avplan_jax.train import sharding
from avplan_jax.train import step as step_lib


def evaluate(eval_step, state, eval_batches, batch_shard) -> dict:
  """Open-loop loss and ADE over one pass of `eval_batches` (AV-grade input);
  padding samples of a `loader.HostBatch` are left out."""
  totals = None
  for host_batch in batch_source.epoch_batches(eval_batches, 0):
    samples, valid = batch_source.unpack(host_batch)
    if valid is None:
      valid = np.ones(samples.ego_future_xy.shape[0], bool)
    sums = eval_step(
        state, *sharding.host_batch_to_global((samples, valid), batch_shard)
    )
    totals = (
        sums
        if totals is None
        else jax.tree.map(lambda a, b: a + b, totals, sums)
    )
  if totals is None:
    raise ValueError("the evaluation batch source yielded no batch")
  totals = jax.device_get(totals)
  return {
      "loss": float(totals["loss_sum"] / max(totals["samples"], 1)),
      "ade": float(totals["displacement_sum"] / max(totals["valid_steps"], 1)),
  }


def make_evaluator(
    prepare_inputs, yaw_weight: float, mesh, eval_batches
) -> Optional[Callable]:
  """state -> {"loss", "ade"} over `eval_batches` with a jitted eval step on
  `mesh`; None when there are no evaluation batches."""
  if eval_batches is None:
    return None
  batch_shard = sharding.batch_sharding(mesh)
  eval_step = step_lib.make_eval_step(
      prepare_inputs,
      yaw_weight=yaw_weight,
      state_sharding=sharding.replicated_sharding(mesh),
      batch_sharding=batch_shard,
  )
  return lambda state: evaluate(eval_step, state, eval_batches, batch_shard)
