"""Tests of the step's on-device pipeline: degrade -> perturb -> rasterize.

Each distinct pipeline is compiled once per module (a compile takes seconds):
the plain rasterizer (the reference), training with degradation and
perturbation, and training without either.
"""

import functools

import jax
import numpy as np
import pytest

from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import inputs
from avplan_jax.train import loss as loss_lib
from tests import training_fixtures


def _config(range_m, probability):
  config = training_fixtures.tiny_config()
  config.degrade.range_m = range_m
  config.perturb.probability = probability
  return config


# A 5 m range removes every agent of the straight road (the nearest is 10 m
# ahead); probability 1 perturbs every sample.
HARSH = _config(range_m=5.0, probability=1.0)


@pytest.fixture(scope="module")
def samples():
  return jax.tree.map(lambda x: x[:4], training_fixtures.road_samples(HARSH))


@functools.lru_cache(maxsize=None)
def _compiled(config_name, degrade, train):
  config = {
      "harsh": HARSH,
      "unperturbed": _config(range_m=5.0, probability=0.0),
  }[config_name]
  prepare = inputs.make_prepare_inputs(config, degrade=degrade)
  return jax.jit(lambda s, key: prepare(s, key, train))


@pytest.fixture(scope="module")
def reference(samples):
  params = rasterize.RasterParams.from_config(HARSH.raster)
  return jax.jit(rasterize.rasterize_batch, static_argnums=1)(samples, params)


def _agent_pixels(rasters):
  params = rasterize.RasterParams.from_config(HARSH.raster)
  return float(rasters[..., rasterize.channel_index(params, "agents_0")].sum())


def test_evaluation_path_is_exactly_the_rasterizer(samples):
  # Compared as programs (jaxprs): whatever the degradation and perturbation
  # settings, evaluation computes rasterize_batch and returns the expert future.
  prepare = inputs.make_prepare_inputs(HARSH)
  params = rasterize.RasterParams.from_config(HARSH.raster)
  got = jax.make_jaxpr(lambda s: prepare(s, None, False))(samples)
  expected = jax.make_jaxpr(
      lambda s: (
          rasterize.rasterize_batch(s, params),
          loss_lib.TrajectoryTarget.from_sample(s),
      )
  )(samples)
  assert str(got) == str(expected)


def test_training_without_degradation_or_perturbation_changes_nothing(
    samples, reference
):
  rasters, target = _compiled("unperturbed", False, True)(
      samples, jax.random.key(0)
  )
  np.testing.assert_array_equal(rasters, reference)
  np.testing.assert_array_equal(target.xy, samples.ego_future_xy)
  np.testing.assert_array_equal(target.valid, samples.ego_future_valid)


def test_training_degrades_the_agents(samples, reference):
  rasters, _ = _compiled("harsh", True, True)(samples, jax.random.key(1))
  assert _agent_pixels(reference) > 0
  assert _agent_pixels(rasters) == 0


def test_training_perturbation_depends_on_the_key(samples):
  prepare = _compiled("harsh", True, True)
  _, target_a = prepare(samples, jax.random.key(1))
  _, target_b = prepare(samples, jax.random.key(2))
  _, again = prepare(samples, jax.random.key(1))
  assert not np.allclose(target_a.xy, samples.ego_future_xy)
  assert not np.allclose(target_a.xy, target_b.xy)
  np.testing.assert_array_equal(target_a.xy, again.xy)


def test_degradation_seed_follows_the_run_seed_unless_pinned():
  config = training_fixtures.tiny_config()
  assert config.degrade.seed == -1  # the default: derived from config.seed
  derived = {}
  for seed in (0, 1, 2):
    config.seed = seed
    derived[seed] = inputs.degrade_seed(config)
    assert inputs.degrade_seed(config) == derived[seed]  # reproducible
    assert 0 <= derived[seed] < 2**31
  assert len(set(derived.values())) == 3  # each run seed its own noise
  config.degrade.seed = 7
  assert inputs.degrade_seed(config) == 7  # pinned: whatever config.seed is
  config.degrade.seed = -2
  with pytest.raises(
      ValueError, match=r"config\.degrade\.seed must be .* got -2"
  ):
    inputs.degrade_seed(config)


def test_perturb_solver_is_read_from_the_config(samples):
  def program(config):
    prepare = inputs.make_prepare_inputs(config)
    return str(jax.make_jaxpr(lambda s, k: prepare(s, k, True))(samples, key))

  key = jax.random.key(0)
  before_the_field = _config(range_m=5.0, probability=1.0)
  with before_the_field.unlocked():
    del before_the_field.perturb["solver"]
  first_edition = _config(range_m=5.0, probability=1.0)
  first_edition.perturb.solver = "lm_autodiff"
  # A config without the field ran the first edition's solver, not today's.
  assert program(before_the_field) == program(first_edition)
  assert program(before_the_field) != program(HARSH)
  fast = _config(range_m=5.0, probability=1.0)
  fast.perturb.solver = "lm_fast"
  assert program(fast) != program(first_edition)
  fast.perturb.solver = "newton"
  with pytest.raises(ValueError, match=r"config\.perturb\.solver must be"):
    inputs.make_prepare_inputs(fast)
