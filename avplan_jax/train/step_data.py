"""Which host batch each training step reads, so a resumed run reads what an
uninterrupted one would.

Step s of a phase reads batch s % steps_per_epoch of epoch s // steps_per_epoch.
A builtin source is read epoch by epoch, skipping to a resumed step
(`step_batches`); a source with a resumable phase iterator (Grain) stands at the
resumed step already, restored with the checkpoint (`phase_steps`). Training
batches must be full: a padded batch is an error naming it.
"""

from __future__ import annotations

import itertools

import jax

from avplan_jax.train import batch_source


def step_batches(batches, start_step: int, num_steps: int):
  """Yields (step, host samples) for steps start_step .. num_steps - 1.

  Step s reads batch s % steps_per_epoch of epoch s // steps_per_epoch, so a
  run resumed at any step sees what an uninterrupted one would.

  Raises:
    ValueError: when the source yields fewer batches than steps_per_epoch, or
      a padded batch (training batches must be full).
  """
  steps_per_epoch = int(batches.steps_per_epoch)
  step = start_step
  while step < num_steps:
    epoch, position = divmod(step, steps_per_epoch)
    stop = min(steps_per_epoch, position + num_steps - step)
    for host_batch in itertools.islice(
        batch_source.epoch_batches(batches, epoch), position, stop
    ):
      yield step, _full_batch(host_batch, step, steps_per_epoch)
      step += 1
    if step < (epoch * steps_per_epoch + stop):
      raise ValueError(
          f"the batch source ended after {step - epoch * steps_per_epoch} "
          f"batches of epoch {epoch}; it promised steps_per_epoch="
          f"{steps_per_epoch}"
      )


def _full_batch(host_batch, step: int, steps_per_epoch: int):
  """The samples of training step `step`'s host batch; raises ValueError if it
  holds padding (training batches must be full)."""
  samples, valid = batch_source.unpack(host_batch)
  if valid is not None and not valid.all():
    epoch, position = divmod(step, steps_per_epoch)
    raise ValueError(
        f"batch {position} of epoch {epoch} is padded "
        f"({int((~valid).sum())} invalid samples); training needs full "
        "batches (a loader with drop_remainder=True)"
    )
  return samples


def phase_steps(data, start_step: int, num_steps: int, steps_per_epoch: int):
  """Yields (step, host samples) for steps start_step .. num_steps - 1 from a
  phase iterator of (step, host batch) (`batch_source.phase_iterator`) that
  stands at start_step: fresh, or restored from the checkpoint of that step.

  Nothing before start_step is read, unlike `step_batches`.

  Raises:
    ValueError: the iterator stands at another step (its saved position does
      not belong to the checkpoint), ends early, or yields a padded batch.
  """
  step = start_step
  while step < num_steps:
    try:
      found, host_batch = next(data)
    except StopIteration:
      raise ValueError(
          f"the phase iterator ended before step {step} of " f"{num_steps}"
      ) from None
    if int(found) != step:
      raise ValueError(
          f"the data iterator stands at step {int(found)}, the "
          f"training state at step {step}; its saved position "
          "does not belong to this checkpoint"
      )
    yield step, _full_batch(host_batch, step, steps_per_epoch)
    step += 1


def training_steps(batches, data, start_step: int, num_steps: int):
  """(step, host samples) from start_step on: from the phase iterator `data`
  if the source has one (`phase_steps`), else from its epochs
  (`step_batches`)."""
  if data is None:
    return step_batches(batches, start_step, num_steps)
  return phase_steps(data, start_step, num_steps, int(batches.steps_per_epoch))


def check_batch_size(host_batch, expected: int, phase: str) -> None:
  """Raises ValueError if the source's batches are not of the per-process
  batch size `expected`."""
  size = host_batch.ego_future_xy.shape[0]
  if size != expected:
    raise ValueError(
        f"{phase}: the batch source yields batches of {size}, expected the "
        f"per-process batch size {expected} (config.train.batch_size / "
        f"{jax.process_count()} processes)"
    )
