"""Orbax checkpoints of a `TrainState`: periodic saves, keep-last-k, resume.

A checkpoint holds two items, so that fine-tuning can read the weights without
the optimizer:
  "model":     {"params", "batch_stats"}
  "optimizer": {"step", "opt_state"}
A batch source without a resumable iterator has no data position to save: it
follows from the step (epoch = step // steps_per_epoch), because the data order
is a function of (seed, epoch). A Grain data iterator (`data.loader`'s
`phase_iterator`) is saved as a third item, "data", by Grain's checkpoint
handler (one JSON file per process), so a resumed run continues at the next
batch without reading the earlier ones.
Orbax writes each step to a temporary folder and renames it when complete, so a
run killed mid-save leaves only complete checkpoints behind.
"""

from __future__ import annotations

import json
import os
from typing import Optional

import jax
import orbax.checkpoint as ocp

from avplan_jax.train import state as state_lib


def _abstract(tree):
  """Shapes, dtypes and shardings of `tree`, the restore target.

  A leaf without a sharding (a `jax.eval_shape` template) is restored onto
  this process's first device: left to Orbax, it takes the sharding saved in
  the checkpoint, which a run trained on 2 host devices
  (`train.host_devices`) names, and a one-device process (evaluation) cannot
  place ("Topology mismatch").
  """
  here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

  def target(leaf):
    abstract = ocp.utils.to_shape_dtype_struct(leaf)
    if not hasattr(abstract, "shape"):  # a Python scalar leaf: kept as is
      return abstract
    if getattr(abstract, "sharding", None) is None:
      abstract = jax.ShapeDtypeStruct(
          abstract.shape, abstract.dtype, sharding=here
      )
    return abstract

  return jax.tree.map(target, tree)


def _stored_target(step_dir, template):
  """The restore target of a step's "model" item: the shapes and dtypes it
  was saved with, on this process's first device.

  Evaluation restores the weights as saved and then compares their shapes
  with the config's model (`workflows.evaluate.restore_model` names the
  arrays that differ); a target of the config's shapes would make Orbax
  refuse a mismatch in its own words instead. Where the saved metadata
  cannot be read or is shaped as another tree, the template's shapes stand
  (Orbax then names what it cannot restore).
  """
  try:
    # step_dir is the epath.Path that ocp.path.step.find_step_path returns.
    stored = ocp.PyTreeCheckpointHandler().metadata(step_dir / "model")
    stored = getattr(stored, "tree", stored)
    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(
        lambda _, saved: jax.ShapeDtypeStruct(
            tuple(saved.shape), saved.dtype, sharding=here
        ),
        template,
        stored,
    )
  except Exception:  # pylint: disable=broad-except
    return _abstract(template)


def _grain_checkpoint():
  """grain.checkpoint, imported only by runs that save a Grain iterator."""
  import grain  # pylint: disable=g-import-not-at-top

  return grain.checkpoint


class DamagedCheckpointError(ValueError):
  """A checkpoint whose files cannot be read as they were saved: truncated,
  overwritten with other bytes, or missing."""


# The items saved with `ocp.args.StandardSave`, which `_unreadable_item` can
# read back without a template.
STANDARD_ITEMS = ("model", "optimizer")
# The Grain data position: one JSON file per process, named as Grain's
# handler names it.
DATA_ITEM = "data"


def _read_data_item(item_dir: str) -> None:
  """Parses this process's file of a Grain data item as JSON; raises what
  reading or parsing it raises (FileNotFoundError when it is missing)."""
  name = f"process_{jax.process_index()}-of-{jax.process_count()}.json"
  with open(os.path.join(item_dir, name), encoding="utf-8") as f:
    json.load(f)


def _unreadable_item(step_dir: str, items) -> Optional[tuple[str, Exception]]:
  """(item, error) of the first of `items` in `step_dir` that cannot be read
  as saved, or None when all read.

  Read without a template, an item fails only when its own files are broken:
  a template of another structure (a genuine config mismatch) plays no part.
  """
  for item in items:
    try:
      if item == DATA_ITEM:
        _read_data_item(os.path.join(step_dir, item))
        continue
      with ocp.StandardCheckpointer() as reader:
        reader.restore(os.path.join(step_dir, item))
    except Exception as error:  # pylint: disable=broad-except
      return item, error
  return None


def _damage_message(step_dir: str, step: int, item: str, error) -> str:
  """One line for a person: which checkpoint, and how to go on without it."""
  missing = isinstance(error, FileNotFoundError)
  what = "missing" if missing else "truncated or corrupt"
  return (
      f"checkpoint {step_dir} (step {step}) is damaged: a file in its {item}/ "
      f"folder is {what}; delete {step_dir} to resume from the previous "
      f"checkpoint, or rerun with --overwrite to start afresh"
  )


# The file Orbax writes with every PyTree item: its tree, shapes and dtypes.
ITEM_METADATA_FILE = "_METADATA"


def _restore_checked(restore, step_dir: str, step: int, items):
  """`restore()`, whose failure is reported as `DamagedCheckpointError` when
  the files of `items` in `step_dir` are broken; any other failure (e.g. a
  template of another model) is raised as it came."""
  # An item's tree metadata is the one file a restore onto a given sharding
  # can do without, so its absence is checked here: it is still damage.
  for item in items:
    metadata = os.path.join(step_dir, item, ITEM_METADATA_FILE)
    if item != DATA_ITEM and not os.path.exists(metadata):
      raise DamagedCheckpointError(
          _damage_message(step_dir, step, item, FileNotFoundError(metadata))
      )
  try:
    return restore()
  except Exception as error:  # pylint: disable=broad-except
    # Orbax and TensorStore raise ValueError, KeyError, FileNotFoundError or
    # UnicodeDecodeError for a broken file, the same kinds as for a mismatch;
    # only reading the items alone tells them apart.
    broken = _unreadable_item(step_dir, items)
    if broken is None:
      raise
    raise DamagedCheckpointError(
        _damage_message(step_dir, step, *broken)
    ) from error


def _model_item(state: state_lib.TrainState):
  return {"params": state.params, "batch_stats": state.batch_stats}


def _optimizer_item(state: state_lib.TrainState):
  return {"step": state.step, "opt_state": state.opt_state}


def check_options(save_every_steps: int, keep: int) -> None:
  """Raises ValueError naming the config field of a cadence or count < 1
  (callable before the workdir is made)."""
  if save_every_steps < 1:
    raise ValueError(
        f"config.train.checkpoint_every_steps={save_every_steps} must be >= 1"
    )
  if keep < 1:
    raise ValueError(f"config.train.keep_checkpoints={keep} must be >= 1")


class Checkpointer:
  """Saves every `save_every_steps` steps into `directory`, keeping the last k.

  Attributes:
    directory: absolute folder of the step sub-folders.
    save_every_steps: the save cadence.
  """

  def __init__(self, directory: str, save_every_steps: int, keep: int):
    check_options(save_every_steps, keep)
    self.directory = os.path.abspath(directory)
    self.save_every_steps = save_every_steps
    # The cadence is decided by `save`; the manager keeps the last k and, on
    # resume, deletes what a killed run left half-written.
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=True, cleanup_tmp_directories=True
    )
    self._manager = ocp.CheckpointManager(self.directory, options=options)

  def latest_step(self) -> Optional[int]:
    """Step of the newest complete checkpoint, None if there is none."""
    return self._manager.latest_step()

  def all_steps(self) -> list[int]:
    """Steps of the complete checkpoints kept, ascending."""
    return sorted(self._manager.all_steps())

  def save(
      self,
      state: state_lib.TrainState,
      step: int,
      force: bool = False,
      data_iterator=None,
  ) -> bool:
    """Saves `state` as `step` if step is a multiple of save_every_steps (or
    `force`); True if it saved. `data_iterator`: a Grain iterator whose state
    (read now, before this returns) is saved with it.

    `step` is passed in (it equals state.step) so that deciding costs no device
    round trip. The save is asynchronous: the arrays are copied off the device
    before this returns and the files are written in the background (`wait`).
    """
    if not (force or step % self.save_every_steps == 0):
      return False
    items = dict(
        model=ocp.args.StandardSave(_model_item(state)),
        optimizer=ocp.args.StandardSave(_optimizer_item(state)),
    )
    if data_iterator is not None:
      items[DATA_ITEM] = _grain_checkpoint().CheckpointSave(data_iterator)
    return self._manager.save(
        step, force=True, args=ocp.args.Composite(**items)
    )

  def restore(
      self,
      template: state_lib.TrainState,
      step: Optional[int] = None,
      data_iterator=None,
  ) -> state_lib.TrainState:
    """`template` with every array replaced by checkpoint `step` (default latest).

    The template fixes structure, dtypes and shardings (e.g. a freshly created
    state). `data_iterator`: a fresh Grain iterator of the same pipeline, set
    in place to the saved data position.

    Raises:
      FileNotFoundError: no checkpoint, or (with `data_iterator`) one saved
        without a data position (e.g. by a run from a source without one).
      DamagedCheckpointError: a file of the checkpoint is broken (with
        `data_iterator`, its data position's too).
    """
    step = self.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {self.directory}")
    items = dict(
        model=ocp.args.StandardRestore(_abstract(_model_item(template))),
        optimizer=ocp.args.StandardRestore(
            _abstract(_optimizer_item(template))
        ),
    )
    if data_iterator is not None:
      if not os.path.isdir(os.path.join(self.directory, str(step), DATA_ITEM)):
        raise FileNotFoundError(
            f"checkpoint {step} in {self.directory} holds no data position; "
            f"it was not saved with a Grain data iterator"
        )
      items[DATA_ITEM] = _grain_checkpoint().CheckpointRestore(data_iterator)
    restored = _restore_checked(
        lambda: self._manager.restore(step, args=ocp.args.Composite(**items)),
        os.path.join(self.directory, str(step)),
        step,
        STANDARD_ITEMS + ((DATA_ITEM,) if data_iterator is not None else ()),
    )
    model, optimizer = restored["model"], restored["optimizer"]
    return template.replace(
        step=optimizer["step"],
        opt_state=optimizer["opt_state"],
        params=model["params"],
        batch_stats=model["batch_stats"],
    )

  def wait(self):
    """Blocks until background saves are on disk."""
    self._manager.wait_until_finished()

  def close(self):
    self._manager.close()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def complete_steps(directory: str) -> list[int]:
  """Steps of the complete (finalized) checkpoints in `directory`, ascending.

  Reading goes without a `CheckpointManager`: a read-only manager logs "Given
  directory is read only" at WARNING on every open, whatever its options, and
  evaluation opens one per run of a sweep.
  """
  return sorted(ocp.path.step.checkpoint_steps(directory))


def restore_variables(directory: str, template, step: Optional[int] = None):
  """{"params", "batch_stats"} of checkpoint `step` (default latest) in `directory`.

  Args:
    directory: a `Checkpointer` folder (e.g. the pre-training run's).
    template: {"params", "batch_stats"} pytree fixing structure, dtypes and
      shardings.

  Raises:
    FileNotFoundError: naming the folder when it holds no checkpoint (of that
      step).
    DamagedCheckpointError: a file of the checkpoint's "model" item is broken.
  """
  directory = os.path.abspath(directory)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"checkpoint folder {directory} does not exist")
  steps = complete_steps(directory)
  if not steps:
    raise FileNotFoundError(f"no checkpoint in {directory}")
  step = steps[-1] if step is None else int(step)
  if step not in steps:
    raise FileNotFoundError(
        f"no checkpoint of step {step} in {directory}; available: {steps}"
    )
  # The step folder as `Checkpointer` names it (the manager's default format);
  # only the "model" item is read.
  step_dir = ocp.path.step.find_step_path(
      directory, ocp.path.step.standard_name_format(), step=step
  )
  args = ocp.args.Composite(
      model=ocp.args.StandardRestore(_stored_target(step_dir, template))
  )

  def restore():
    with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as reader:
      return reader.restore(step_dir, args=args)

  return _restore_checked(restore, str(step_dir), step, ("model",))["model"]
