"""Tests of the Orbax checkpoint wrapper, including resume after SIGKILL.

Run as a module (`python -m tests.train.test_checkpoint WORKDIR`) this file is
the worker that the SIGKILL test starts and kills.
"""

import logging
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tests import host_device_env
from avplan_jax.train import batch_source
from avplan_jax.train import checkpoint
from avplan_jax.train import loop
from avplan_jax.train import state as state_lib
from tests import kill_resume
from tests import training_fixtures

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def _small_state(value=1.0):
  """A TrainState without a model: enough to exercise save/restore quickly."""
  params = {"dense": {"kernel": jnp.full((3, 2), value), "bias": jnp.zeros(2)}}
  return state_lib.TrainState.create(
      apply_fn=None,
      params=params,
      tx=optax.adamw(1e-2),
      batch_stats={"norm": {"mean": jnp.arange(2.0) * value}},
  )


def _stepped(state, times=1):
  """`state` after `times` optimizer steps with a fixed gradient."""
  for _ in range(times):
    grads = jax.tree.map(lambda p: jnp.ones_like(p) * 0.5, state.params)
    state = state.apply_gradients(grads=grads)
  return state


def _assert_same(a, b):
  jax.tree.map(np.testing.assert_array_equal, a, b)


def test_round_trip_restores_every_array(tmp_path):
  saved = _stepped(_small_state(), times=3)
  with checkpoint.Checkpointer(str(tmp_path), 1, keep=2) as checkpointer:
    assert checkpointer.save(saved, 3)
    checkpointer.wait()
  with checkpoint.Checkpointer(str(tmp_path), 1, keep=2) as checkpointer:
    assert checkpointer.latest_step() == 3
    restored = checkpointer.restore(_small_state(value=7.0))
  assert int(restored.step) == 3
  _assert_same(restored.params, saved.params)
  _assert_same(restored.batch_stats, saved.batch_stats)
  _assert_same(restored.opt_state, saved.opt_state)
  # The Adam moments are non-trivial, so the comparison above is not vacuous.
  assert float(jnp.abs(restored.opt_state[0].mu["dense"]["bias"]).sum()) > 0


def test_saves_on_the_cadence_and_keeps_the_last_k(tmp_path):
  state = _small_state()
  with checkpoint.Checkpointer(str(tmp_path), 2, keep=2) as checkpointer:
    assert [checkpointer.save(state, s) for s in (1, 2, 3, 4, 5, 6)] == [
        False,
        True,
        False,
        True,
        False,
        True,
    ]
    assert checkpointer.save(state, 7, force=True)
    checkpointer.wait()
    assert checkpointer.all_steps() == [6, 7]


def test_restore_variables_reads_weights_only(tmp_path):
  saved = _stepped(_small_state(value=2.0))
  with checkpoint.Checkpointer(str(tmp_path), 1, keep=1) as checkpointer:
    checkpointer.save(saved, 1)
  template = _small_state(value=0.0)
  variables = checkpoint.restore_variables(
      str(tmp_path),
      {"params": template.params, "batch_stats": template.batch_stats},
  )
  assert set(variables) == {"params", "batch_stats"}
  _assert_same(variables["params"], saved.params)
  _assert_same(variables["batch_stats"], saved.batch_stats)


_SAVE_ON_TWO_DEVICES = """
import sys
import jax
from avplan_jax.train import checkpoint
from tests.train.test_checkpoint import _small_state, _stepped
assert len(jax.devices()) == 2
mesh = jax.sharding.Mesh(jax.devices(), ("data",))
both = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
saved = jax.device_put(_stepped(_small_state(value=2.0)), both)
with checkpoint.Checkpointer(sys.argv[1], 1, keep=1) as checkpointer:
  checkpointer.save(saved, 1)
"""


def test_weights_saved_on_two_host_devices_restore_on_one(tmp_path):
  # `experiments.train` saves replicated over train.host_devices (2 by
  # default) and `experiments.evaluate` restores in a one-device process
  # from an eval_shape template: Orbax refused ("Topology mismatch").
  env = host_device_env.with_host_devices(2)
  subprocess.run(
      [sys.executable, "-c", _SAVE_ON_TWO_DEVICES, str(tmp_path)],
      cwd=REPO_ROOT,
      env=env,
      check=True,
  )
  template = jax.eval_shape(lambda: _small_state(value=0.0))
  variables = checkpoint.restore_variables(
      str(tmp_path),
      {"params": template.params, "batch_stats": template.batch_stats},
  )
  expected = _stepped(_small_state(value=2.0))
  _assert_same(variables["params"], expected.params)
  _assert_same(variables["batch_stats"], expected.batch_stats)
  assert variables["params"]["dense"]["kernel"].devices() == {jax.devices()[0]}


def test_reading_checkpoints_logs_no_warning(tmp_path, caplog):
  # Evaluation reads every run's checkpoints; a read-only CheckpointManager
  # warned "Given directory is read only" on each open.
  saved = _stepped(_small_state(value=2.0))
  with checkpoint.Checkpointer(str(tmp_path), 1, keep=2) as checkpointer:
    checkpointer.save(saved, 1)
    checkpointer.save(saved, 2)
  template = _small_state(value=0.0)
  with caplog.at_level(logging.WARNING):
    assert checkpoint.complete_steps(str(tmp_path)) == [1, 2]
    checkpoint.restore_variables(
        str(tmp_path),
        {"params": template.params, "batch_stats": template.batch_stats},
        step=1,
    )
  assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
  with pytest.raises(FileNotFoundError, match=r"step 3 .*available: \[1, 2\]"):
    checkpoint.restore_variables(str(tmp_path), {}, step=3)


def test_missing_checkpoints_name_the_folder(tmp_path):
  empty = tmp_path / "empty"
  with checkpoint.Checkpointer(str(empty), 1, keep=1) as checkpointer:
    assert checkpointer.latest_step() is None
    with pytest.raises(FileNotFoundError, match=str(empty)):
      checkpointer.restore(_small_state())
  template = {"params": {}, "batch_stats": {}}
  with pytest.raises(FileNotFoundError, match=str(empty)):
    checkpoint.restore_variables(str(empty), template)
  with pytest.raises(FileNotFoundError, match="does not exist"):
    checkpoint.restore_variables(str(tmp_path / "nowhere"), template)


@pytest.mark.parametrize(
    "every, keep, message",
    [
        (0, 1, "config.train.checkpoint_every_steps=0"),
        (1, 0, "config.train.keep_checkpoints=0"),
    ],
)
def test_bad_cadence_names_the_field(tmp_path, every, keep, message):
  with pytest.raises(ValueError, match=message.replace(".", r"\.")):
    checkpoint.Checkpointer(str(tmp_path), every, keep)


# --- Resume after SIGKILL. ---------------------------------------------------


def _resume_source(config, seconds=0.0):
  """A callable source without a saved data position (every run here, killed
  or not, so a resumed run rereads the epoch; the loader's saved position is
  `tests/data/test_grain_resume`'s)."""
  samples = training_fixtures.road_samples(config)  # 16 samples: 4 steps/epoch
  source = batch_source.in_memory_batches(
      samples, config.train.batch_size, seed=config.seed
  )
  return kill_resume.SlowSource(source, seconds)


def _train(workdir, seconds=0.0):
  config = kill_resume.resume_config()
  return loop.train_and_evaluate(
      config,
      workdir,
      _resume_source(config, seconds),
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )


def test_run_killed_after_a_checkpoint_resumes_to_the_same_parameters(tmp_path):
  killed_dir = str(tmp_path / "killed")
  reference, killed = kill_resume.train_while_killing(
      "tests.train.test_checkpoint",
      killed_dir,
      lambda: _train(str(tmp_path / "uninterrupted")),
  )
  kill_resume.assert_killed_after_a_checkpoint(killed)
  # Killed after a checkpoint, before the end (step 8).
  steps_at_kill = killed.outcome["steps_at_kill"]
  assert steps_at_kill and max(steps_at_kill) < 8

  resumed = _train(killed_dir)
  kill_resume.assert_resumed_to_the_reference(resumed, reference, 8)


if __name__ == "__main__":
  _train(sys.argv[1], seconds=0.5)
