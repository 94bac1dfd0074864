"""Resume after SIGKILL with the Grain loader (`data.loader`).

The structure of `test_checkpoint`'s SIGKILL test, over a Grain phase iterator
whose position travels in the checkpoint. Run as a module
(`python -m tests.data.test_grain_resume WORKDIR`) this file is the worker that
the test starts and kills.
"""

import json
import os
import sys

import pytest

from avplan_jax.data import loader
from avplan_jax.train import batch_source
from avplan_jax.train import checkpoint
from avplan_jax.train import loop
from tests import kill_resume
from tests import training_fixtures


def _train(workdir, seconds=0.0):
  config = kill_resume.resume_config()  # 2 epochs of 4 steps
  samples = training_fixtures.road_samples(config)
  records = (
      kill_resume.SlowRecords(samples, seconds)
      if seconds
      else batch_source.InMemoryRecords(samples)
  )
  batches = loader.train_loader(
      records, config, process_index=0, process_count=1, prefetch=0
  )
  return loop.train_and_evaluate(
      config,
      workdir,
      batches,
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )


def test_grain_run_killed_mid_epoch_resumes_to_the_same_parameters(tmp_path):
  killed_dir = str(tmp_path / "killed")
  reference, killed = kill_resume.train_while_killing(
      "tests.data.test_grain_resume",
      killed_dir,
      lambda: _train(str(tmp_path / "uninterrupted")),
  )
  kill_resume.assert_killed_after_a_checkpoint(killed)
  steps = kill_resume.finalised_steps(killed_dir)
  assert steps and max(steps) < 8
  # Each checkpoint holds the data position of its step: its next batch.
  latest = max(steps)
  with open(
      os.path.join(
          loop.checkpoint_dir(killed_dir),
          str(latest),
          "data",
          "process_0-of-1.json",
      )
  ) as f:
    assert json.load(f) == {"next_index": latest}

  # The resumed run starts its phase iterator at that position (phase_steps
  # refuses any other) and ends where the uninterrupted run did, bitwise.
  resumed = _train(killed_dir)
  kill_resume.assert_resumed_to_the_reference(resumed, reference, 8)


def test_a_damaged_data_position_reads_as_a_damaged_checkpoint(tmp_path):
  workdir = str(tmp_path / "run")
  _train(workdir)
  step_dir = os.path.join(loop.checkpoint_dir(workdir), "8")
  position = os.path.join(step_dir, "data", "process_0-of-1.json")
  saved = open(position, "rb").read()
  damages = [
      ("truncated or corrupt", saved[: len(saved) // 2]),  # a save cut short
      ("missing", None),
      ("truncated or corrupt", b"\xa5" * len(saved)),  # other bytes
  ]
  for what, damaged in damages:
    if damaged is None:
      os.remove(position)
    else:
      with open(position, "wb") as f:
        f.write(damaged)
    with pytest.raises(checkpoint.DamagedCheckpointError) as error:
      _train(workdir)
    assert str(error.value) == (
        f"checkpoint {step_dir} (step 8) is damaged: a file in its data/ "
        f"folder is {what}; delete {step_dir} to resume from the "
        "previous checkpoint, or rerun with --overwrite to start afresh"
    )
  with open(position, "wb") as f:
    f.write(saved)
  _train(workdir)  # whole again: the run is found finished


if __name__ == "__main__":
  _train(sys.argv[1], seconds=0.5)
