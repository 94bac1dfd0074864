"""The input pipeline on a CPU mesh of 4 devices: the same inputs as on one.

Run as a module (`python -m tests.test_sharded_pipeline OUT.npz`) this file
is the worker that makes a batch's inputs with and without the mesh on the 4
host devices XLA_FLAGS provides.
"""

import functools
import os
import subprocess
import sys

import jax
import numpy as np

from avplan_jax.train import inputs
from avplan_jax.train import sharding
from tests import training_fixtures

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _inputs_with_and_without_mesh(out_path):
  """Worker: training inputs of 8 samples (degraded, perturbed, rasterized),
  split over the mesh (each device rasterizes its part) and made as one
  global loop. Evaluation inputs are the same rasterization, unperturbed."""
  config = training_fixtures.tiny_config()
  config.degrade.range_m = 20.0  # every stage of the pipeline does work
  mesh = sharding.data_mesh()
  split = sharding.batch_sharding(mesh)
  samples = sharding.host_batch_to_global(
      training_fixtures.road_samples(config, frames=range(4, 8)), split
  )
  key = jax.random.PRNGKey(7)
  made = {}
  for name, prepare in [
      ("global", inputs.make_prepare_inputs(config)),
      ("per_device", inputs.make_prepare_inputs(config, mesh=mesh)),
  ]:
    rasters, target = jax.jit(functools.partial(prepare, train=True))(
        samples, key
    )
    made[f"{name}_rasters"] = np.asarray(rasters)
    made[f"{name}_xy"] = np.asarray(target.xy)
  np.savez(out_path, num_devices=jax.device_count(), **made)


def test_four_cpu_devices_make_the_inputs_of_one_loop(tmp_path):
  env = dict(os.environ)
  env["XLA_FLAGS"] = (
      env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
  )
  env["JAX_PLATFORMS"] = "cpu"
  out = str(tmp_path / "inputs.npz")
  worker = subprocess.run(
      [sys.executable, "-m", "tests.test_sharded_pipeline", out],
      cwd=REPO_ROOT,
      env=env,
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
      timeout=300,
      check=False,
  )
  assert worker.returncode == 0, worker.stderr.decode()[-3000:]
  made = dict(np.load(out))
  assert int(made.pop("num_devices")) == 4
  for part in ("rasters", "xy"):
    np.testing.assert_array_equal(
        made[f"per_device_{part}"], made[f"global_{part}"]
    )
  assert made["global_rasters"].shape[0] == 8
  assert made["global_rasters"].any()


if __name__ == "__main__":
  _inputs_with_and_without_mesh(sys.argv[1])
