"""The sensor fleet in the training input pipeline (train.inputs)."""

import jax
import numpy as np

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import inputs
from configs import sensors
from tests import training_fixtures


def _prepare(shares):
  config = training_fixtures.tiny_config()
  config.perturb.probability = 0.0
  config = apply_overrides(config, sensors.mix_overrides(shares))
  prepare = inputs.make_prepare_inputs(config)
  return config, jax.jit(lambda s, key: prepare(s, key, True))


def test_av_grade_fleet_trains_on_the_logs_and_dashcam_does_not():
  config, av = _prepare({"av_lidar_suite": 1.0})
  samples = training_fixtures.road_samples(config)  # 2 scenes x 8 frames
  params = rasterize.RasterParams.from_config(config.raster)
  reference = np.asarray(rasterize.rasterize_batch(samples, params))
  rasters, _ = av(samples, jax.random.key(0))
  np.testing.assert_array_equal(rasters, reference)
  _, dashcam = _prepare({"dashcam": 1.0})
  rasters, _ = dashcam(samples, jax.random.key(0))
  assert (np.asarray(rasters) != reference).any()
  # A mix: the samples of one scene are all recorded by the same profile.
  config, mix = _prepare({"av_lidar_suite": 0.5, "dashcam": 0.5})
  rasters, _ = mix(samples, jax.random.key(0))
  changed = (np.asarray(rasters) != reference).any(axis=(1, 2, 3))
  for scene in np.unique(samples.scene_index):
    in_scene = changed[samples.scene_index == scene]
    assert in_scene.all() or not in_scene.any()
