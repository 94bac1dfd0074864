"""The training loop: pre-training (`train_and_evaluate`) and fine-tuning.

Both run one *phase* (`phases`): check the workdir, plan the phase, start from
the newest checkpoint in `workdir/checkpoints` if there is one
(`starting_state`), then step through the batches (`step_data`), logging
(`interval_metrics`, `metrics_log`), checkpointing and evaluating after each
epoch (`epoch_eval`). The workdir receives:

  config.json      the resolved config, written once the phase is set up; a
                   rerun resumes only with an equal config and refuses another
                   one (`avplan_jax.train.run_config.check_workdir`)
  metrics.jsonl    one JSON object per log interval (phase "train"/"finetune")
                   and per epoch of evaluation (phase "eval")
  tensorboard/     the same records as TensorBoard scalars ("train/loss", ...)
  checkpoints/     Orbax checkpoints (see `avplan_jax.train.checkpoint`)

A NaN/inf loss stops the run naming its step, before a checkpoint stores it.
SIGINT or SIGTERM stops it after the step in flight, with a checkpoint of that
step, raising `interruption.Interrupted`; a rerun resumes, saying so, and drops
the metrics the stopped run logged past the checkpoint.
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import numpy as np

from avplan_jax.train import batch_source
from avplan_jax.train import checkpoint
from avplan_jax.train import epoch_eval
from avplan_jax.train import interruption
from avplan_jax.train import interval_metrics
from avplan_jax.train import metrics_log
from avplan_jax.train import phases
from avplan_jax.train import progress
from avplan_jax.train import run_config
from avplan_jax.train import sharding
from avplan_jax.train import starting_state
from avplan_jax.train import state as state_lib
from avplan_jax.train import step as step_lib
from avplan_jax.train import step_data

CONFIG_FILE = run_config.CONFIG_FILE
METRICS_FILE = "metrics.jsonl"
TENSORBOARD_FOLDER = "tensorboard"  # event files of the metrics.jsonl records
CHECKPOINT_FOLDER = "checkpoints"


def checkpoint_dir(workdir: str) -> str:
  """The checkpoint folder of a run's workdir."""
  return os.path.join(os.path.abspath(workdir), CHECKPOINT_FOLDER)


def tensorboard_dir(workdir: str) -> str:
  """The TensorBoard event folder of a run's workdir."""
  return os.path.join(os.path.abspath(workdir), TENSORBOARD_FOLDER)


def _resolve_checkpoint_dir(init_checkpoint_dir: str) -> str:
  """The checkpoint folder meant by `init_checkpoint_dir`: a workdir (its
  checkpoints/ folder) or a checkpoint folder itself."""
  path = os.path.abspath(init_checkpoint_dir)
  nested = os.path.join(path, CHECKPOINT_FOLDER)
  return nested if os.path.isdir(nested) else path


def _default_prepare_inputs(config, degrade: bool, mesh):
  # Imported here so that callers passing their own `prepare_inputs` (tests,
  # other raster pipelines) do not need the pipeline modules.
  from avplan_jax.train import inputs  # pylint: disable=g-import-not-at-top

  return inputs.make_prepare_inputs(config, degrade=degrade, mesh=mesh)


def _agreed_signal(stop) -> Optional[int]:
  """The stop signal received by any process (the largest number), None if none.

  With several processes every one must stop at the same step (the save is
  collective) while a signal may reach some of them only, so they exchange
  what they received: a collective, which all of them call at the same step.
  """
  if stop is None:
    return None
  if jax.process_count() == 1:
    return stop.signal_number
  # pylint: disable-next=g-import-not-at-top
  from jax.experimental import multihost_utils

  received = multihost_utils.process_allgather(
      np.int32(stop.signal_number or 0)
  )
  return int(np.max(received)) or None


def _record(phase_name: str, done: int, steps_per_epoch: int, values) -> dict:
  """A metrics record of step `done`: its phase, step and epoch, then values."""
  return {
      "phase": phase_name,
      "step": done,
      "epoch": done / steps_per_epoch,
      **values,
  }


def _train_loop(
    train_config,
    phase,
    plan,
    state,
    batches,
    checkpointer,
    writer,
    train_step,
    evaluate_now,
    data=None,
    stop=None,
):
  """Steps from state.step to plan.num_steps: log, check, checkpoint, evaluate.

  `train_config`: config.train (the log and checkpoint cadence, the global
  batch size). `data`: the phase iterator of `batches` if it has one (its
  position is saved with every checkpoint), else epochs are read from
  `batches`. `stop`: an `interruption.StopRequest`; once it is requested the
  loop logs and saves the step it has done, as at the last step, and returns.
  """
  steps_per_epoch = int(batches.steps_per_epoch)
  batch_shard = sharding.batch_sharding(plan.mesh)
  start = int(jax.device_get(state.step))
  interval = interval_metrics.IntervalMetrics(start + 1)
  steps = step_data.training_steps(batches, data, start, plan.num_steps)
  with progress.StepBar(
      plan.num_steps, start, phase.name, disable=jax.process_index() != 0
  ) as bar:
    for step_index, host_batch in steps:
      state, metrics = train_step(
          state, sharding.host_batch_to_global(host_batch, batch_shard)
      )
      interval.add(metrics)
      bar.update()
      done = step_index + 1
      is_last = done == plan.num_steps
      log_now = done % train_config.log_every_steps == 0 or is_last
      # Several processes agree at log steps only, where they wait anyway.
      stopping = (
          not is_last
          and (log_now or jax.process_count() == 1)
          and _agreed_signal(stop) is not None
      )
      ends = is_last or stopping
      log_now = log_now or stopping
      save_now = done % train_config.checkpoint_every_steps == 0 or ends
      if log_now or save_now:
        interval.check_finite(steps_per_epoch, phase.name)
      if log_now:
        summary = interval.summary(train_config.batch_size)
        bar.set_postfix(loss=f"{summary['loss']:.3f}")
        writer.write(_record(phase.name, done, steps_per_epoch, summary))
        interval = interval_metrics.IntervalMetrics(done + 1)
      if save_now:
        checkpointer.save(state, done, force=ends, data_iterator=data)
      if evaluate_now is not None and (done % steps_per_epoch == 0 or is_last):
        writer.write(
            _record("eval", done, steps_per_epoch, evaluate_now(state))
        )
      if stopping:
        break
  return state


def _first_batch(batches, global_batch_size: int, mesh, phase_name: str):
  """The samples of the source's first batch, checked to be of the
  per-process batch size (they fix the raster shape)."""
  first_batch, _ = batch_source.unpack(
      next(batch_source.epoch_batches(batches, 0))
  )
  step_data.check_batch_size(
      first_batch,
      sharding.per_process_batch_size(
          global_batch_size, mesh.size, jax.process_count()
      ),
      phase_name,
  )
  return first_batch


def run_phase(
    config,
    workdir: str,
    batches,
    phase: phases.Phase,
    *,
    init_checkpoint_dir: Optional[str] = None,
    eval_batches=None,
    prepare_inputs=None,
) -> state_lib.TrainState:
  """Trains for one phase; resumes from workdir's checkpoints when present.

  Args:
    config: the run config (train.*, model.*, data.future_frames, seed).
    workdir: output folder (created once the config has passed every check).
    batches: training `BatchSource` (see `avplan_jax.train.batch_source`).
    phase: epochs, learning rate and degradation of this phase.
    init_checkpoint_dir: start from these params + batch_stats (fine-tuning)
      unless workdir already holds a checkpoint of this phase.
    eval_batches: optional `BatchSource` evaluated after every epoch.
    prepare_inputs: override of the on-device pipeline (default
      `inputs.make_prepare_inputs(config, degrade=phase.degrade,
      mesh=plan.mesh)`).

  Returns:
    The final `TrainState` (replicated over the devices).

  Raises:
    run_config.WorkdirConfigError: workdir holds a run of another config.
    interruption.Interrupted: SIGINT or SIGTERM arrived; the checkpoint of the
      step done when it was handled is saved, and a rerun resumes from it.
  """
  workdir = os.path.abspath(workdir)
  train_config = config.train
  run_config.check_workdir(config, workdir, finetune=phase.name == "finetune")
  checkpoint.check_options(
      train_config.checkpoint_every_steps, train_config.keep_checkpoints
  )
  plan = phases.plan_phase(config, phase, int(batches.steps_per_epoch))
  if prepare_inputs is None:
    prepare_inputs = _default_prepare_inputs(config, phase.degrade, plan.mesh)
  first_batch = _first_batch(
      batches, train_config.batch_size, plan.mesh, phase.name
  )
  train_step = step_lib.make_train_step(
      prepare_inputs,
      seed=config.seed,
      yaw_weight=train_config.yaw_weight,
      learning_rate_fn=plan.schedule,
      state_sharding=sharding.replicated_sharding(plan.mesh),
      batch_sharding=sharding.batch_sharding(plan.mesh),
  )
  evaluate_now = epoch_eval.make_evaluator(
      prepare_inputs, train_config.yaw_weight, plan.mesh, eval_batches
  )
  raster_hwc = phases.raster_shape(prepare_inputs, first_batch)
  # Made only now, so that a config rejected above (an unknown schedule, a
  # batch size the data does not give) leaves no empty workdir behind.
  os.makedirs(workdir, exist_ok=True)
  is_main = jax.process_index() == 0
  if is_main:
    # Only now: the model, optimizer, steps and inputs of the config are built.
    run_config.save_config(config, workdir)
  steps_per_epoch = int(batches.steps_per_epoch)
  data = batch_source.phase_iterator(
      batches, max(1, -(-plan.num_steps // steps_per_epoch))
  )
  # Outermost: a signal during a save, or while the checkpointer closes or the
  # reader processes stop, must not raise KeyboardInterrupt there.
  with interruption.catch_stop_signals() as stop:
    try:
      with checkpoint.Checkpointer(
          checkpoint_dir(workdir),
          train_config.checkpoint_every_steps,
          train_config.keep_checkpoints,
      ) as checkpointer:
        resumed = checkpointer.latest_step() is not None
        state = starting_state.restore_or_init(
            plan,
            config.seed,
            checkpointer,
            raster_hwc,
            init_checkpoint_dir=(
                None
                if init_checkpoint_dir is None
                else _resolve_checkpoint_dir(init_checkpoint_dir)
            ),
            data=data,
        )
        start = int(jax.device_get(state.step))
        progress.announce_start(phase.name, start, plan.num_steps, resumed)
        with metrics_log.MetricsWriter(
            os.path.join(workdir, METRICS_FILE),
            enabled=is_main,
            tensorboard_dir=tensorboard_dir(workdir),
            start_step=start,
        ) as writer:
          state = _train_loop(
              train_config,
              phase,
              plan,
              state,
              batches,
              checkpointer,
              writer,
              train_step,
              evaluate_now,
              data,
              stop,
          )
        checkpointer.wait()
        signal_number = _agreed_signal(stop)
        if signal_number is not None:
          # The checkpoint of that step is on disk (`wait` above).
          raise interruption.Interrupted(
              signal_number, int(jax.device_get(state.step)), workdir
          )
    finally:
      if data is not None:
        data.close()  # stops its reader processes
  return state


def train_and_evaluate(
    config, workdir: str, batches, eval_batches=None, prepare_inputs=None
) -> state_lib.TrainState:
  """Pre-trains on (degraded) data for config.train.epochs; see `run_phase`."""
  return run_phase(
      config,
      workdir,
      batches,
      phases.pretraining(config),
      eval_batches=eval_batches,
      prepare_inputs=prepare_inputs,
  )


def finetune(
    config,
    workdir: str,
    init_checkpoint_dir: str,
    batches,
    eval_batches=None,
    prepare_inputs=None,
) -> state_lib.TrainState:
  """Fine-tunes a pre-trained planner on AV-grade data.

  Starts from the params and batch_stats of the newest checkpoint in
  `init_checkpoint_dir` (a workdir or its checkpoints/ folder) with a fresh
  optimizer, trains for config.finetune.epochs at learning_rate *
  finetune.learning_rate_factor without degradation (the study: 2 epochs,
  1/10 of the base rate; `phases.finetuning`). `workdir` must differ from the
  pre-training one; a killed fine-tuning resumes from its own checkpoints.
  """
  if _resolve_checkpoint_dir(init_checkpoint_dir) == checkpoint_dir(workdir):
    # Its checkpoints would pass for this phase's own and be "resumed".
    raise ValueError(
        f"init_checkpoint_dir {init_checkpoint_dir} is the checkpoint folder of "
        f"workdir {workdir}; fine-tune into a different workdir"
    )
  return run_phase(
      config,
      workdir,
      batches,
      phases.finetuning(config),
      init_checkpoint_dir=init_checkpoint_dir,
      eval_batches=eval_batches,
      prepare_inputs=prepare_inputs,
  )
