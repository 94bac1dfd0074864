"""Work split over a CPU mesh of 4 host devices: the results of one device.

Training inputs are the same to the bit; closed-loop rollouts up to the
float rounding of the planner's batched forward pass.

Run as a module (`python -m tests.train.test_cpu_mesh OUT.npz`) this file is the
worker that makes a batch's training inputs and closed-loop rollouts, each
with and without the mesh, on the 4 host devices XLA_FLAGS provides.
"""

import functools
import os
import subprocess
import sys

import jax
import numpy as np

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import scene_batching
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.testing import scene_factory
from avplan_jax.train import inputs
from avplan_jax.train import sharding
from benchmarks import bench_closed_loop
from tests import training_fixtures
from tests import host_device_env

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def _training_inputs(config, mesh):
  """{"rasters", "xy"} of 8 training samples (degraded, perturbed,
  rasterized) with each device rasterizing its part, and as one global loop.
  Evaluation inputs are the same rasterization, unperturbed."""
  samples = sharding.host_batch_to_global(
      training_fixtures.road_samples(config, frames=range(4, 8)),
      sharding.batch_sharding(mesh),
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
  return made


def _rollouts(config, mesh):
  """Final stop reasons, steps and poses of 8 scenes (ego at different
  speeds, a random planner) rolled out whole and split over the mesh, two
  scenes per device."""
  shape = samples_lib.SampleShape.from_config(config.data)
  raster_params = rasterize.RasterParams.from_config(config.raster)
  policy = bench_closed_loop.tiny_policy(raster_params, shape.future_frames, 4)
  scenes = scene_batching.stack_scenes(
      [
          scene_factory.straight_road_scene(
              num_frames=16, speed=speed, scene_index=i
          )
          for i, speed in enumerate(np.linspace(3.0, 12.0, 8))
      ]
  )
  params = closed_loop.ClosedLoopParams(
      sample_shape=shape,
      start_frame=shape.history_frames,
      max_steps=8,
      max_deviation_m=2.0,
      reactive=None,
  )
  made = {}
  for name, run_mesh in [("global", None), ("per_device", mesh)]:
    result = closed_loop.make_rollout_fn(policy, params, run_mesh)(scenes)
    made[f"{name}_reason"] = np.asarray(result.final.reason)
    made[f"{name}_steps"] = np.asarray(result.final.steps)
    made[f"{name}_poses"] = np.asarray(result.poses)
    # A queue of the 8 scenes on 4 slots: one per device when split.
    queued = closed_loop.make_rollout_fn(policy, params, run_mesh, slots=4)(
        scenes, np.ones(8, bool)
    )
    made[f"{name}_queue_reason"] = np.asarray(queued.final.reason)
    made[f"{name}_queue_steps"] = np.asarray(queued.final.steps)
    made[f"{name}_queue_poses"] = np.asarray(queued.poses)
  return made


def _worker(out_path):
  config = training_fixtures.tiny_config()
  config.degrade.range_m = 20.0  # every stage of the pipeline does work
  mesh = sharding.data_mesh()
  np.savez(
      out_path,
      num_devices=jax.device_count(),
      **_training_inputs(config, mesh),
      **_rollouts(config, mesh),
  )


def test_four_cpu_devices_give_the_results_of_one(tmp_path):
  # 8 samples and 8 scenes over 4 devices: all three split paths run.
  env = host_device_env.with_host_devices(4)
  out = str(tmp_path / "made.npz")
  worker = subprocess.run(
      [sys.executable, "-m", "tests.train.test_cpu_mesh", out],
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
  for part in (
      "rasters",
      "xy",
      "reason",
      "steps",
      "queue_reason",
      "queue_steps",
  ):
    np.testing.assert_array_equal(
        made[f"per_device_{part}"], made[f"global_{part}"], err_msg=part
    )
  # The planner's forward pass rounds by batch size (`make_rollout_fn`): the
  # split rollouts are the same up to float rounding, not to the bit.
  for part in ("poses", "queue_poses"):
    np.testing.assert_allclose(
        made[f"per_device_{part}"], made[f"global_{part}"], rtol=0, atol=1e-5
    )
  # A queue's scenes drive as they do in one batch.
  np.testing.assert_array_equal(
      made["global_queue_steps"], made["global_steps"]
  )
  assert made["global_rasters"].shape[0] == 8
  assert made["global_rasters"].any()
  assert (made["global_steps"] > 0).all()


if __name__ == "__main__":
  _worker(sys.argv[1])
