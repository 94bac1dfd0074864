"""Tests of the jitted train/eval steps on the tiny planner."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.train import inputs
from avplan_jax.train import starting_state
from avplan_jax.train import phases
from avplan_jax.train import loss as loss_lib
from avplan_jax.train import sharding
from avplan_jax.train import state as state_lib
from avplan_jax.train import step as step_lib
from tests import training_fixtures


def _setup(config, prepare_inputs, samples, num_steps=100):
  """(plan, step-0 state, jitted train step, jitted eval step, device batch)."""
  phase = phases.Phase(
      "train", epochs=1, learning_rate=config.train.learning_rate, degrade=True
  )
  plan = phases.plan_phase(config, phase, steps_per_epoch=num_steps)
  replicated = sharding.replicated_sharding(plan.mesh)
  batch_shard = sharding.batch_sharding(plan.mesh)
  state = starting_state.initial_state(
      plan, config.seed, phases.raster_shape(prepare_inputs, samples)
  )
  train_step = step_lib.make_train_step(
      prepare_inputs,
      seed=config.seed,
      yaw_weight=config.train.yaw_weight,
      learning_rate_fn=plan.schedule,
      state_sharding=replicated,
      batch_sharding=batch_shard,
  )
  eval_step = step_lib.make_eval_step(
      prepare_inputs,
      yaw_weight=config.train.yaw_weight,
      state_sharding=replicated,
      batch_sharding=batch_shard,
  )
  batch = sharding.host_batch_to_global(samples, batch_shard)
  return plan, state, train_step, eval_step, batch


@pytest.fixture(scope="module")
def tiny():
  config = training_fixtures.tiny_config()
  config.train.schedule = "warmup_constant"
  config.train.warmup_steps = 0
  config.train.learning_rate = 0.05
  samples = jax.tree.map(
      lambda x: x[:4], training_fixtures.road_samples(config)
  )
  return (config,) + _setup(
      config, training_fixtures.stand_in_prepare_inputs, samples
  )


@pytest.fixture(scope="module")
def real():
  """The tiny setup with the real degrade -> perturb -> rasterize pipeline."""
  config = training_fixtures.tiny_config()
  config.train.schedule = "warmup_constant"
  config.train.warmup_steps = 0
  config.train.learning_rate = 0.05
  config.degrade.range_m = 25.0  # drops the agent 30 m ahead
  config.degrade.iou = 0.8
  samples = jax.tree.map(
      lambda x: x[:4], training_fixtures.road_samples(config)
  )
  return (config,) + _setup(config, inputs.make_prepare_inputs(config), samples)


def _copy(state):
  # The step donates its input state; tests that reuse one pass a copy.
  return jax.tree.map(jnp.copy, state)


def test_one_step_end_to_end(tiny):
  config, plan, state, train_step, _, batch = tiny
  new_state, metrics = train_step(_copy(state), batch)
  assert int(new_state.step) == 1
  metrics = jax.device_get(metrics)
  assert set(metrics) == {"loss", "ade", "fde", "grad_norm", "learning_rate"}
  assert all(np.isfinite(v) for v in metrics.values())
  assert metrics["grad_norm"] > 0
  np.testing.assert_allclose(metrics["learning_rate"], 0.05, rtol=1e-6)
  changed = jax.tree.map(
      lambda a, b: bool(np.any(a != b)), state.params, new_state.params
  )
  assert changed["head"] == {"kernel": True, "bias": True}
  assert changed["backbone"]["stem_conv"]["kernel"]
  # A block's last norm scale starts at 0, so the layers before it get no
  # gradient on the first step (kernels there still move by weight decay;
  # norm parameters, undecayed, do not), but the scale itself does.
  block = changed["backbone"]["BasicBlock_0"]
  assert block["BatchNorm_1"]["scale"]
  assert block["BatchNorm_0"] == {"scale": False, "bias": False}
  stem_mean = new_state.batch_stats["backbone"]["stem_norm"]["mean"]
  assert np.any(stem_mean != 0)  # running statistics were updated


def test_step_loss_matches_an_independent_forward_pass(tiny):
  config, _, state, train_step, _, batch = tiny
  _, metrics = train_step(_copy(state), batch)

  @jax.jit
  def forward_loss(state, batch):
    rasters, target = training_fixtures.stand_in_prepare_inputs(
        batch, step_lib.step_key(config.seed, 0), True
    )
    predicted, _ = state.apply_fn(
        {"params": state.params, "batch_stats": state.batch_stats},
        rasters,
        train=True,
        mutable=["batch_stats"],
    )
    return loss_lib.trajectory_loss(predicted, target, config.train.yaw_weight)

  expected = forward_loss(state, batch)
  np.testing.assert_allclose(metrics["loss"], expected, rtol=1e-5)


def test_one_step_end_to_end_with_the_real_pipeline(real):
  _, _, state, train_step, eval_step, batch = real
  new_state, metrics = train_step(_copy(state), batch)
  assert int(new_state.step) == 1
  assert all(np.isfinite(v) for v in jax.device_get(metrics).values())
  sums = jax.device_get(eval_step(new_state, batch, np.ones(4, bool)))
  assert sums["samples"] == 4 and np.isfinite(sums["loss_sum"])
  # 8 channels: agents_0, ego_0 and the 6 map layers.
  assert state.params["backbone"]["stem_conv"]["kernel"].shape[2] == 8


def test_loss_decreases_on_a_fixed_batch(real):
  _, _, state, train_step, _, batch = real
  state = _copy(state)
  losses = []
  for _ in range(20):
    state, metrics = train_step(state, batch)
    losses.append(float(metrics["loss"]))
  assert int(state.step) == 20
  # The untrained head predicts ~0: the first loss is about the sum of the
  # expert's distances travelled. Perturbation (p = 0.5) redraws the targets
  # every step, so the loss is noisy: the mean of the last 5 steps must be
  # under half the first.
  assert np.mean(losses[-5:]) < 0.5 * losses[0], losses


def test_same_state_and_batch_give_the_same_step(tiny):
  _, _, state, train_step, _, batch = tiny
  first, metrics_a = train_step(_copy(state), batch)
  second, metrics_b = train_step(_copy(state), batch)
  assert float(metrics_a["loss"]) == float(metrics_b["loss"])
  jax.tree.map(np.testing.assert_array_equal, first.params, second.params)


def test_step_keys_are_folded_from_seed_and_step():
  a = jax.random.key_data(step_lib.step_key(3, 7))
  np.testing.assert_array_equal(
      a,
      jax.random.key_data(
          jax.random.fold_in(
              jax.random.fold_in(jax.random.key(3), step_lib.STEP_STREAM), 7
          )
      ),
  )
  assert not np.array_equal(a, jax.random.key_data(step_lib.step_key(3, 8)))
  assert not np.array_equal(a, jax.random.key_data(step_lib.step_key(4, 7)))


def test_training_prepares_inputs_with_train_true_and_eval_with_false(tiny):
  config, plan, state, _, _, batch = tiny
  calls = []

  def recording(samples, key, train):
    calls.append(train)  # runs once per trace
    return training_fixtures.stand_in_prepare_inputs(samples, key, train)

  replicated = sharding.replicated_sharding(plan.mesh)
  batch_shard = sharding.batch_sharding(plan.mesh)
  step_lib.make_train_step(
      recording,
      seed=0,
      yaw_weight=1.0,
      learning_rate_fn=plan.schedule,
      state_sharding=replicated,
      batch_sharding=batch_shard,
  ).lower(state, batch)
  step_lib.make_eval_step(
      recording,
      yaw_weight=1.0,
      state_sharding=replicated,
      batch_sharding=batch_shard,
  ).lower(state, batch, np.ones(4, bool))
  assert calls == [True, False]


def test_eval_step_sums_match_the_loss_functions(tiny):
  config, _, state, _, eval_step, batch = tiny
  sums = jax.device_get(eval_step(state, batch, np.ones(4, bool)))
  rasters, target = jax.jit(
      lambda b: training_fixtures.stand_in_prepare_inputs(b, None, False)
  )(batch)
  predicted = jax.jit(step_lib.predict)(state, rasters)
  np.testing.assert_allclose(
      sums["loss_sum"] / sums["samples"],
      loss_lib.trajectory_loss(predicted, target, config.train.yaw_weight),
      rtol=1e-5,
  )
  np.testing.assert_allclose(
      sums["displacement_sum"] / sums["valid_steps"],
      loss_lib.average_displacement(predicted, target),
      rtol=1e-5,
  )
  assert sums["samples"] == 4
  assert sums["valid_steps"] == int(np.sum(batch.ego_future_valid))


def test_eval_step_leaves_out_padding_samples(tiny):
  config, _, state, _, eval_step, batch = tiny
  valid = np.array([True, False, True, False])
  sums = jax.device_get(eval_step(state, batch, valid))
  rasters, target = jax.jit(
      lambda b: training_fixtures.stand_in_prepare_inputs(b, None, False)
  )(batch)
  predicted = jax.jit(step_lib.predict)(state, rasters)
  per_sample = loss_lib.per_sample_loss(
      predicted, target, config.train.yaw_weight
  )
  np.testing.assert_allclose(
      sums["loss_sum"], per_sample[0] + per_sample[2], rtol=1e-5
  )
  assert sums["samples"] == 2
  assert sums["valid_steps"] == int(np.sum(batch.ego_future_valid[valid]))


def test_run_initializer_computes_the_function_value():
  out = state_lib.run_initializer(
      lambda key, x: x + jax.random.uniform(key, x.shape),
      jax.random.key(1),
      jnp.ones(3),
  )
  expected = 1.0 + jax.random.uniform(jax.random.key(1), (3,))
  np.testing.assert_allclose(out, expected, rtol=1e-6)
