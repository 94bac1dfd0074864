"""Small configs, samples and inputs shared by the training tests.

Everything is sized so that a jitted train step compiles in a few seconds on
CPU: resnet_tiny of width 4, 32x32 rasters, batch 4, few agents and lanes.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import samples as samples_lib
from avplan_jax.testing import scene_factory
from avplan_jax.train import loss as loss_lib
from avplan_jax.train import run_config
from configs import base

RASTER_SIZE = 32


def tiny_config():
  """The base config shrunk for tests (every override is a real field)."""
  config = base.get_config()
  config.seed = 3
  config.data.history_frames = 3
  config.data.future_frames = 12
  config.data.max_agents = 4
  config.data.max_lanes = 4
  config.data.max_crosswalks = 2
  config.raster.size = (RASTER_SIZE, RASTER_SIZE)
  config.raster.pixel_size = 1.0
  config.model.name = "resnet_tiny"
  config.model.width = 4
  config.train.batch_size = 4
  config.train.epochs = 2
  config.train.learning_rate = 3e-3
  config.train.warmup_steps = 2
  config.train.log_every_steps = 2
  config.train.checkpoint_every_steps = 2
  config.train.keep_checkpoints = 2
  config.train.host_devices = 1  # the test process's one CPU device
  return config


def drop_saved_field(workdir, section, field):
  """Removes config.SECTION.FIELD from a run folder's saved config.json, as a
  folder saved before the field existed has it."""
  path = run_config.config_path(str(workdir))
  with open(path) as f:
    saved = json.load(f)
  del saved[section][field]
  with open(path, "w") as f:
    json.dump(saved, f)


def road_samples(config, speeds=(6.0, 12.0), frames=range(4, 12)):
  """Numpy `Sample`s (len(speeds) * len(frames)) from straight-road scenes."""
  shape = samples_lib.SampleShape.from_config(config.data)
  parts = []
  for scene_index, speed in enumerate(speeds):
    scene = scene_factory.straight_road_scene(
        num_frames=40, speed=speed, scene_index=scene_index
    )
    parts.append(
        samples_lib.samples_at_frames(
            scene, jnp.asarray(list(frames), jnp.int32), shape
        )
    )
  batch = jax.tree.map(lambda *x: np.concatenate(x), *parts)
  return jax.device_get(batch)


def _blobs(points, valid, size, pixel_size):
  """(B, K, 2) ego-frame points -> (B, size, size) sum of unit Gaussians."""
  coords = (jnp.arange(size) - size / 4) * pixel_size  # ego at 1/4 of W
  x = coords[None, None, None, :]
  y = ((size / 2) - jnp.arange(size))[None, None, :, None] * pixel_size
  d2 = (x - points[..., 0, None, None]) ** 2 + (
      y - points[..., 1, None, None]
  ) ** 2
  return jnp.where(valid[..., None, None], jnp.exp(-0.5 * d2), 0.0).sum(1)


def stand_in_prepare_inputs(samples, key, train):
  """A 2-channel raster (ego history, agents); in training, brightened by a
  key-dependent offset so the training path depends on `key`.

  Stands in for the real degrade -> perturb -> rasterize pipeline in tests of
  the step machinery. The offset is read off the key's bits rather than drawn
  with jax.random: XLA:CPU takes seconds to compile a random draw.
  """
  ego = _blobs(
      samples.ego_history_xy, samples.ego_history_valid, RASTER_SIZE, 1.0
  )
  agents = _blobs(
      samples.agent_xy[:, :, 0], samples.agent_valid[:, :, 0], RASTER_SIZE, 1.0
  )
  rasters = jnp.stack([ego, agents], axis=-1)
  if train:
    bits = jax.random.key_data(key).astype(jnp.uint32)
    rasters = rasters + 0.01 * (bits.sum() % 1000).astype(jnp.float32) / 1000
  return rasters, loss_lib.TrajectoryTarget.from_sample(samples)
