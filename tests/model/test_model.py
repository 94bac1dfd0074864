"""Tests of the ResNet backbones and the planner head."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.model import planner
from avplan_jax.model import resnet
from avplan_jax.train import state as state_lib
from configs import base


def _config(
    name="resnet_tiny", width=4, dtype="float32", trajectory="positions"
):
  config = base.get_config()
  config.model.name = name
  config.model.width = width
  config.model.dtype = dtype
  config.model.trajectory = trajectory
  return config


def _init(model, rasters):
  return state_lib.run_initializer(
      lambda r: model.init(jax.random.key(0), r, train=False), rasters
  )


def _apply(model, variables, rasters):
  return jax.jit(lambda v, r: model.apply(v, r, train=False))(
      variables, rasters
  )


@pytest.fixture(scope="module")
def tiny():
  """(model, variables) of the tiny planner for (B, 32, 32, 2) rasters.

  Initialised once: compiling an init (its random initialisers) is the slowest
  part of these tests.
  """
  model = planner.planner_from_config(_config())
  return model, _init(model, jnp.zeros((1, 32, 32, 2)))


def _param_count(model, raster_shape):
  shapes = jax.eval_shape(
      lambda: model.init(
          jax.random.key(0), jnp.zeros(raster_shape), train=False
      )
  )
  return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(shapes["params"]))


def test_tiny_param_count_matches_hand_count():
  # Width 4, 2 input channels, T = 12:
  # stem 7*7*2*4 + BN 2*4 = 400; stage 0 basic block 4->4: 2 * (3*3*4*4 + 8)
  # = 304; stage 1 block 4->8 stride 2: 3*3*4*8 + 16 + 3*3*8*8 + 16 +
  # shortcut 4*8 + 16 = 944; head 8*36 + 36 = 324.
  model = planner.planner_from_config(_config())
  assert _param_count(model, (1, 32, 32, 2)) == 400 + 304 + 944 + 324


@pytest.mark.parametrize(
    "name, backbone_params, features",
    [
        # torchvision's published totals minus their 1000-way fc layer.
        ("resnet18", 11_689_512 - 513_000, 512),
        ("resnet34", 21_797_672 - 513_000, 512),
        ("resnet50", 25_557_032 - 2_049_000, 2048),
    ],
)
def test_standard_resnets_match_published_param_counts(
    name, backbone_params, features
):
  model = planner.planner_from_config(_config(name, width=64))
  head = features * 36 + 36
  assert _param_count(model, (1, 224, 224, 3)) == backbone_params + head


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("trajectory", ["positions", "deltas"])
def test_planner_output_shape_and_dtype(tiny, batch, trajectory):
  # The parametrisation adds no parameter, so both share the variables.
  model = planner.planner_from_config(_config(trajectory=trajectory))
  rasters = jax.random.uniform(jax.random.key(1), (batch, 32, 32, 2))
  out = _apply(model, tiny[1], rasters)
  assert out.shape == (batch, 12, 3)
  assert out.dtype == jnp.float32


def test_poses_from_head_decodes_both_parametrisations():
  raw = jnp.array([[[1.0, 0.5, 0.1], [2.0, -0.5, 0.2], [0.5, 0.0, -0.3]]])
  np.testing.assert_array_equal(planner.poses_from_head(raw, "positions"), raw)
  np.testing.assert_allclose(
      planner.poses_from_head(raw, "deltas"),
      [[[1.0, 0.5, 0.1], [3.0, 0.0, 0.3], [3.5, 0.0, 0.0]]],
      atol=1e-6,
  )


def test_poses_from_head_can_be_jitted():
  raw = jnp.arange(2 * 4 * 3, dtype=jnp.float32).reshape(2, 4, 3)
  jitted = jax.jit(planner.poses_from_head, static_argnums=1)
  np.testing.assert_allclose(jitted(raw, "deltas"), jnp.cumsum(raw, axis=1))


def test_planner_apply_can_be_jitted(tiny):
  model, variables = tiny
  rasters = jax.random.uniform(jax.random.key(1), (2, 32, 32, 2))
  with jax.disable_jit():
    reference = model.apply(variables, rasters, train=False)
  np.testing.assert_allclose(
      _apply(model, variables, rasters), reference, rtol=1e-5, atol=1e-6
  )


def test_bfloat16_compute_keeps_float32_params_and_output(tiny):
  rasters = jax.random.uniform(jax.random.key(1), (2, 32, 32, 2))
  full, variables = tiny
  half = planner.planner_from_config(_config(dtype="bfloat16"))
  half_variables = jax.eval_shape(lambda: _init(half, rasters))
  assert all(
      x.dtype == jnp.float32 for x in jax.tree.leaves(half_variables["params"])
  )
  # Same parameters, lower-precision convolutions: close, not equal.
  out_full = _apply(full, variables, rasters)
  out_half = _apply(half, variables, rasters)
  assert out_half.dtype == jnp.float32
  np.testing.assert_allclose(out_half, out_full, rtol=0.05, atol=0.05)
  assert not np.array_equal(out_half, out_full)


def test_eval_mode_prediction_does_not_depend_on_the_batch(tiny):
  model, variables = tiny
  rasters = jax.random.uniform(jax.random.key(1), (3, 32, 32, 2))
  together = _apply(model, variables, rasters)
  alone = _apply(model, variables, rasters[:1])
  np.testing.assert_allclose(alone[0], together[0], rtol=1e-5, atol=1e-6)


def test_train_mode_updates_batch_statistics(tiny):
  model, variables = tiny
  rasters = 2.0 + jax.random.uniform(jax.random.key(1), (3, 32, 32, 2))
  _, updates = jax.jit(
      lambda v, r: model.apply(v, r, train=True, mutable=["batch_stats"])
  )(variables, rasters)
  before = variables["batch_stats"]["backbone"]["stem_norm"]["mean"]
  after = updates["batch_stats"]["backbone"]["stem_norm"]["mean"]
  np.testing.assert_array_equal(before, 0.0)  # flax initialises means to 0
  assert np.all(np.abs(after) > 0)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("name", "resnet99", "config.model.name='resnet99'"),
        ("dtype", "float8", "config.model.dtype='float8'"),
        ("trajectory", "splines", "config.model.trajectory='splines'"),
        ("width", 0, "config.model.width=0"),
    ],
)
def test_bad_model_config_names_the_field(field, value, message):
  config = _config()
  config.model[field] = value
  with pytest.raises(ValueError, match=message.replace(".", r"\.")):
    planner.planner_from_config(config)


def test_backbone_registry_lists_the_four_variants():
  assert set(resnet.BACKBONES) == {
      "resnet_tiny",
      "resnet18",
      "resnet34",
      "resnet50",
  }
