"""The state a training phase starts from: resumed, pre-trained or fresh.

A phase resumes from its own newest checkpoint if it has one (restored into
the shapes of a fresh state, computed abstractly, so resuming compiles no
initialiser); otherwise fine-tuning starts from the weights of a pre-training
checkpoint with a fresh optimizer, and pre-training from fresh weights drawn
from (seed, INIT_STREAM). Every state is replicated over the phase's mesh.
"""

from __future__ import annotations

from typing import Optional

import jax

from avplan_jax.train import checkpoint
from avplan_jax.train import phases
from avplan_jax.train import sharding
from avplan_jax.train import state as state_lib
from avplan_jax.train import step as step_lib


def _fresh_state(plan: phases.PhasePlan, seed: int, raster_hwc):
  """() -> step-0 state with fresh weights from (seed, INIT_STREAM)."""

  def fresh():
    init_key = step_lib.stream_key(seed, step_lib.INIT_STREAM)
    variables = state_lib.init_variables(
        plan.model, init_key, (1,) + tuple(raster_hwc)
    )
    return state_lib.create_train_state(plan.model, plan.tx, variables)

  return fresh


def initial_state(
    plan: phases.PhasePlan, seed: int, raster_hwc, variables=None
) -> state_lib.TrainState:
  """Step-0 state, replicated over the mesh: fresh weights from
  (seed, INIT_STREAM) for (H, W, C) rasters, or the given
  {"params", "batch_stats"} with a fresh optimizer state."""
  replicated = sharding.replicated_sharding(plan.mesh)
  if variables is not None:
    # Restored weights sit on this host's first device (`checkpoint.
    # restore_variables` restores as saved, so a one-device evaluation can
    # read a mesh's checkpoint), and jit refuses inputs committed to other
    # devices than its output's: copy them onto the mesh first.
    variables = jax.device_put(variables, replicated)
    return jax.jit(
        lambda v: state_lib.create_train_state(plan.model, plan.tx, v),
        out_shardings=replicated,
    )(variables)
  return state_lib.run_initializer(
      _fresh_state(plan, seed, raster_hwc), out_shardings=replicated
  )


def abstract_initial_state(plan: phases.PhasePlan, seed: int, raster_hwc):
  """Shapes, dtypes and shardings of `initial_state`, computing nothing: the
  restore target of a resumed run (so resuming compiles no initialiser)."""
  return jax.eval_shape(
      jax.jit(
          _fresh_state(plan, seed, raster_hwc),
          out_shardings=sharding.replicated_sharding(plan.mesh),
      )
  )


def restore_or_init(
    plan: phases.PhasePlan,
    seed: int,
    checkpointer: checkpoint.Checkpointer,
    raster_hwc,
    init_checkpoint_dir: Optional[str] = None,
    data=None,
) -> state_lib.TrainState:
  """The phase's starting state: its own latest checkpoint in `checkpointer`
  (resume, setting the phase iterator `data`, if any, to the saved
  position), else the weights of the checkpoint folder `init_checkpoint_dir`
  (fine-tuning), else fresh weights."""
  if checkpointer.latest_step() is not None:
    return checkpointer.restore(
        abstract_initial_state(plan, seed, raster_hwc), data_iterator=data
    )
  if init_checkpoint_dir is None:
    return initial_state(plan, seed, raster_hwc)
  abstract = abstract_initial_state(plan, seed, raster_hwc)
  variables = checkpoint.restore_variables(
      init_checkpoint_dir,
      {"params": abstract.params, "batch_stats": abstract.batch_stats},
  )
  return initial_state(plan, seed, raster_hwc, variables)
