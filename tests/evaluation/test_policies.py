"""Tests of the policies' headings (`evaluation.policies`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import policies
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.testing import scene_factory
from configs import base

T = 12


def _circle(speed, curvature):
  """(T, 2) points every 0.1 s along a circle from the origin, (T,) headings."""
  s = speed * 0.1 * np.arange(1, T + 1)
  if curvature == 0:
    return np.stack([s, np.zeros_like(s)], -1), np.zeros_like(s)
  xy = (
      np.stack([np.sin(curvature * s), 1 - np.cos(curvature * s)], -1)
      / curvature
  )
  return xy, curvature * s


@pytest.mark.parametrize(
    "speed,curvature", [(8.0, 0.05), (3.0, -0.25), (12.0, 0.0)]
)
def test_path_headings_are_the_tangents_of_a_circle(speed, curvature):
  xy, yaw = _circle(speed, curvature)
  headings = np.asarray(policies.path_headings(jnp.float32(xy)))
  # Central chords are exact tangents on a circle; the last (backward) chord
  # lags by half a step's turn.
  np.testing.assert_allclose(headings[:-1], yaw[:-1], atol=1e-4)
  np.testing.assert_allclose(
      headings[-1], yaw[-1] - curvature * speed * 0.05, atol=1e-4
  )


def test_path_headings_of_a_car_backing_up_or_standing():
  backing, _ = _circle(2.0, 0.0)
  np.testing.assert_allclose(
      policies.path_headings(jnp.float32(-backing)), 0.0, atol=1e-6
  )
  standing = np.zeros((2, T, 2), np.float32)
  standing[1] += 1e-3  # jitter below a centimetre
  np.testing.assert_array_equal(
      policies.path_headings(jnp.float32(standing)), 0.0
  )


def _small_rasters_and_two_samples():
  """(16 x 16 box-only raster params, 2 samples of the straight road)."""
  config = base.get_config().raster
  with config.unlocked():
    config.size, config.map_layers = (16, 16), False
  shape = samples_lib.SampleShape(
      history_frames=0,
      future_frames=T,
      max_agents=2,
      max_lanes=2,
      max_crosswalks=1,
  )
  batch = samples_lib.samples_at_frames(
      scene_factory.straight_road_scene(), jnp.arange(2), shape
  )
  return rasterize.RasterParams.from_config(config), batch


def test_model_policy_takes_headings_from_the_path_when_asked():
  xy, yaw = _circle(8.0, 0.05)
  garbage_yaw = np.full((T, 1), 2.5, np.float32)
  output = np.concatenate([xy, garbage_yaw], -1).astype(np.float32)

  def apply_fn(variables, rasters, train):
    del variables, train
    return jnp.broadcast_to(output, (rasters.shape[0], T, 3))

  params, batch = _small_rasters_and_two_samples()
  from_path = jax.jit(policies.make_model_policy(apply_fn, {}, params, "path"))
  poses = np.asarray(from_path(batch))
  np.testing.assert_allclose(
      poses[..., :2], np.broadcast_to(xy, (2, T, 2)), atol=1e-6
  )
  np.testing.assert_allclose(
      poses[:, :-1, 2], np.broadcast_to(yaw[:-1], (2, T - 1)), atol=1e-4
  )
  own = policies.make_model_policy(apply_fn, {}, params, "model")(batch)
  np.testing.assert_array_equal(np.asarray(own)[..., 2], 2.5)
  with pytest.raises(ValueError, match="headings='yaw'"):
    policies.make_model_policy(apply_fn, {}, params, "yaw")


def test_headings_follow_the_yaw_weight():
  config = base.get_config()
  assert (
      policies.headings_for(config) == "path"
  )  # the study's loss: no yaw term
  with config.unlocked():
    config.train.yaw_weight = 1.0
  assert policies.headings_for(config) == "model"


def test_apply_policy_compiles_once_per_policy_and_shape():
  # The open loop and its pictures' figure share one compilation.
  def apply_fn(variables, rasters, train):
    del train
    moved = rasters.mean() * 0.0 + variables["x"]
    return jnp.broadcast_to(moved, (rasters.shape[0], T, 3))

  params, batch = _small_rasters_and_two_samples()
  policy = policies.as_pytree(
      policies.make_model_policy(apply_fn, {"x": jnp.float32(2.0)}, params)
  )
  assert jax.tree.leaves(policy) == []  # the weights are the policy's own
  before = policies.apply_policy._cache_size()
  for _ in range(2):
    poses = policies.apply_policy(policy, batch)
    np.testing.assert_array_equal(poses, 2.0)
  assert policies.apply_policy._cache_size() == before + 1
  # A Partial's bound arguments are leaves, passed in as inputs.
  bound = jax.tree_util.Partial(lambda x, s: x + 0.0 * s.ego_yaw, jnp.ones(2))
  assert len(jax.tree.leaves(policies.as_pytree(bound))) == 1
  assert policies.as_pytree(bound) is bound
