"""Tests of data parallelism: meshes, per-process shards, 4 devices == 1 device.

Run as a module (`python -m tests.train.test_sharding OUT.npz`) this file is the
worker that trains a few steps on however many devices XLA_FLAGS provides.
"""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from avplan_jax.train import batch_source
from avplan_jax.train import loop
from avplan_jax.train import phases
from avplan_jax.train import metrics_log
from avplan_jax.train import sharding
from tests import training_fixtures
from tests import host_device_env

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


@pytest.mark.parametrize(
    "environ, expected",
    [
        ({}, None),
        ({"SLURM_NTASKS": "1"}, None),
        ({"SLURM_NTASKS": "4"}, {}),
        ({"OMPI_COMM_WORLD_SIZE": "2"}, {}),
        (
            {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"},
            {"coordinator_address": "10.0.0.1:1234"},
        ),
        (
            {
                "JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234",
                "JAX_NUM_PROCESSES": "2",
                "JAX_PROCESS_ID": "1",
            },
            {
                "coordinator_address": "10.0.0.1:1234",
                "num_processes": 2,
                "process_id": 1,
            },
        ),
    ],
)
def test_distributed_init_kwargs_follow_the_environment(environ, expected):
  assert sharding.distributed_init_kwargs(environ) == expected


def test_distributed_init_rejects_a_non_integer_count():
  with pytest.raises(ValueError, match="JAX_NUM_PROCESSES='two'"):
    sharding.distributed_init_kwargs(
        {"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two"}
    )


def test_single_process_environment_does_not_initialise():
  assert sharding.initialize_distributed({}) is False


@pytest.mark.parametrize(
    "platforms, current, expected",
    [
        (None, None, "gloo"),  # jax < 0.5.1: no CPU collectives by default
        ("", "none", "gloo"),
        ("cpu", None, "gloo"),
        ("cuda,cpu", None, "gloo"),
        (None, "gloo", None),  # jax's default now: nothing to change
        ("cpu", "mpi", None),  # the user's choice stands
        ("cuda", None, None),  # no CPU backend to give collectives
    ],
)
def test_cpu_collectives_choice(platforms, current, expected):
  assert sharding.cpu_collectives_choice(platforms, current) == expected


def test_process_local_slices_tile_the_global_batch():
  slices = [sharding.process_local_slice(12, p, 3) for p in range(3)]
  assert slices == [slice(0, 4), slice(4, 8), slice(8, 12)]


@pytest.mark.parametrize(
    "batch, devices, processes, message",
    [
        (6, 4, 1, "multiple of the number of devices (4)"),
        (8, 8, 3, "multiple of the number of processes (3)"),
        (0, 1, 1, "batch_size=0"),
    ],
)
def test_per_process_batch_size_checks_divisibility(
    batch, devices, processes, message
):
  with pytest.raises(
      ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
  ):
    sharding.per_process_batch_size(batch, devices, processes)


def test_per_process_batch_size():
  assert sharding.per_process_batch_size(16, 8, 2) == 8


def test_process_shards_of_a_batch_source_make_up_the_global_batch():
  samples = training_fixtures.road_samples(training_fixtures.tiny_config())

  def epoch_samples(process_index, process_count):
    source = batch_source.in_memory_batches(
        samples,
        8,
        seed=5,
        process_index=process_index,
        process_count=process_count,
    )
    return [
        batch_source.unpack(b)[0] for b in batch_source.epoch_batches(source, 3)
    ]

  whole = epoch_samples(0, 1)
  halves = [epoch_samples(p, 2) for p in (0, 1)]
  assert len(whole) == len(halves[0]) == 2
  assert halves[0][0].ego_future_xy.shape[0] == 4
  for index, batch in enumerate(whole):
    joined = jax.tree.map(
        lambda a, b: np.concatenate([a, b]), halves[0][index], halves[1][index]
    )
    jax.tree.map(np.testing.assert_array_equal, joined, batch)


def test_host_batch_to_global_keeps_values_and_splits_the_batch_axis():
  mesh = sharding.data_mesh()
  host = {"xy": np.arange(8.0).reshape(4, 2), "valid": np.ones(4, bool)}
  placed = sharding.host_batch_to_global(host, sharding.batch_sharding(mesh))
  np.testing.assert_array_equal(placed["xy"], host["xy"])
  assert placed["xy"].sharding.spec == jax.sharding.PartitionSpec("data")
  assert mesh.axis_names == ("data",)


def _sharding_config():
  config = training_fixtures.tiny_config()
  config.train.epochs = 1  # 16 samples / batch 4: 4 steps
  config.train.log_every_steps = 1
  config.train.checkpoint_every_steps = 100
  return config


def _train_and_save(out_path):
  """Worker: 4 training steps on all visible devices; saves the final params,
  batch statistics, per-step losses and gradient norms."""
  config = _sharding_config()
  config.train.host_devices = jax.device_count()  # as XLA_FLAGS made them
  samples = training_fixtures.road_samples(config)
  source = batch_source.in_memory_batches(
      samples, config.train.batch_size, seed=config.seed
  )
  workdir = os.path.join(os.path.dirname(out_path), "work")
  # The stand-in pipeline: what is tested is the step's own data parallelism
  # (batch assembly, BatchNorm and gradient reductions); sharding cannot
  # change what the pipeline computes, and its compile would double the time.
  state = loop.train_and_evaluate(
      config,
      workdir,
      source,
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )
  records = metrics_log.read_records(os.path.join(workdir, loop.METRICS_FILE))
  leaves = jax.tree_util.tree_leaves_with_path(
      {"params": state.params, "batch_stats": state.batch_stats}
  )
  arrays = {
      jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves
  }
  np.savez(
      out_path,
      num_devices=jax.device_count(),
      step=int(state.step),
      losses=[r["loss"] for r in records],
      grad_norms=[r["grad_norm"] for r in records],
      **arrays,
  )


def test_four_devices_train_like_one(tmp_path):
  workers = {}
  for devices in (1, 4):
    folder = tmp_path / f"devices_{devices}"
    folder.mkdir()
    env = host_device_env.with_host_devices(devices)
    out = str(folder / "state.npz")
    workers[devices] = (
        out,
        subprocess.Popen(
            [sys.executable, "-m", "tests.train.test_sharding", out],
            cwd=REPO_ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        ),
    )
  results = {}
  for devices, (out, worker) in workers.items():
    _, stderr = worker.communicate(timeout=180)
    assert worker.returncode == 0, stderr.decode()[-3000:]
    results[devices] = dict(np.load(out))
  one, four = results[1], results[4]
  assert int(one.pop("num_devices")) == 1
  assert int(four.pop("num_devices")) == 4
  assert int(one.pop("step")) == int(four.pop("step")) == 4
  # The forward and backward passes on the global batch (BatchNorm statistics
  # included) are the same computation: per-step losses and gradient norms
  # agree to float32 rounding. Batch statistics or gradients computed per
  # device (1 sample each) would differ grossly.
  np.testing.assert_allclose(four.pop("losses"), one.pop("losses"), rtol=1e-6)
  np.testing.assert_allclose(
      four.pop("grad_norms"), one.pop("grad_norms"), rtol=1e-5
  )
  # Parameters and running statistics agree to float32 noise, except where
  # Adam normalised a rounding-level gradient (a dead channel's BatchNorm bias
  # gets ~1e-7 of either sign, and Adam turns that into a full step of +-lr):
  # those few may differ by up to the summed learning rates of the run.
  config = _sharding_config()
  summed_lr = float(
      sum(
          phases.plan_phase(
              config, phases.Phase("train", 1, 3e-3, True), 4
          ).schedule(s)
          for s in range(4)
      )
  )
  assert set(one) == set(four)
  loose, total = 0, 0
  for name in one:
    np.testing.assert_allclose(
        four[name], one[name], rtol=1e-4, atol=summed_lr, err_msg=name
    )
    strict = np.isclose(four[name], one[name], rtol=1e-4, atol=1e-6)
    loose += int(np.sum(~strict))
    total += strict.size
  assert loose < 0.05 * total, (loose, total)


if __name__ == "__main__":
  _train_and_save(sys.argv[1])
