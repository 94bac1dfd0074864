"""Tests of the learning-rate schedules and the AdamW optimizer."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from avplan_jax.train import optimizer


def _values(schedule, steps):
  return np.array([float(schedule(s)) for s in steps])


def test_warmup_cosine_values():
  # Linear 0 -> 1 over 4 steps, then cos decay over the remaining 8 steps:
  # half way (step 8) the rate is 0.5, at the end 0.
  schedule = optimizer.learning_rate_schedule("warmup_cosine", 1.0, 4, 12)
  np.testing.assert_allclose(
      _values(schedule, [0, 2, 4, 8, 12]), [0.0, 0.5, 1.0, 0.5, 0.0], atol=1e-6
  )
  # One step after the warmup: (1 + cos(pi / 8)) / 2.
  np.testing.assert_allclose(
      float(schedule(5)), (1 + np.cos(np.pi / 8)) / 2, rtol=1e-6
  )


def test_warmup_constant_stays_at_peak():
  schedule = optimizer.learning_rate_schedule("warmup_constant", 0.1, 2, 10)
  np.testing.assert_allclose(
      _values(schedule, [0, 1, 2, 5, 10]), [0.0, 0.05, 0.1, 0.1, 0.1], rtol=1e-6
  )


def test_no_warmup_starts_at_peak():
  schedule = optimizer.learning_rate_schedule("warmup_constant", 0.3, 0, 5)
  np.testing.assert_allclose(_values(schedule, [0, 4]), [0.3, 0.3], rtol=1e-6)


def test_warmup_longer_than_the_run_is_clipped():
  schedule = optimizer.learning_rate_schedule("warmup_cosine", 1.0, 100, 4)
  np.testing.assert_allclose(
      _values(schedule, [0, 2, 4]), [0.0, 0.5, 1.0], atol=1e-6
  )


@pytest.mark.parametrize(
    "args, message",
    [
        (("linear", 1.0, 0, 10), "config.train.schedule='linear'"),
        (("warmup_cosine", 1.0, 0, 0), "total_steps=0"),
        (("warmup_cosine", 1.0, -1, 10), "config.train.warmup_steps=-1"),
    ],
)
def test_bad_schedule_arguments_are_named(args, message):
  with pytest.raises(ValueError, match=message.replace(".", r"\.")):
    optimizer.learning_rate_schedule(*args)


def test_decay_mask_selects_kernels():
  params = {
      "conv": {"kernel": jnp.ones((3, 3, 2, 4))},
      "norm": {"scale": jnp.ones(4), "bias": jnp.ones(4)},
  }
  assert optimizer.decay_mask(params) == {
      "conv": {"kernel": True},
      "norm": {"scale": False, "bias": False},
  }


def test_first_adamw_step_moves_by_the_learning_rate():
  # Adam's first bias-corrected step is -lr * g / (|g| + eps) ~ -lr * sign(g);
  # decoupled decay adds -lr * wd * w on kernels only.
  params = {"kernel": jnp.ones((2, 2)), "bias": jnp.ones((2,))}
  grads = {
      "kernel": jnp.array([[2.0, -0.5], [1e-3, -7.0]]),
      "bias": jnp.array([-3.0, 0.25]),
  }
  schedule = optimizer.learning_rate_schedule("warmup_constant", 0.1, 0, 10)
  tx = optimizer.make_optimizer(schedule, weight_decay=0.5)
  updates, _ = jax.jit(tx.update)(grads, tx.init(params), params)
  new = optax.apply_updates(params, updates)
  np.testing.assert_allclose(
      new["kernel"], 1.0 - 0.1 * np.sign(grads["kernel"]) - 0.1 * 0.5, rtol=1e-5
  )
  np.testing.assert_allclose(
      new["bias"], 1.0 - 0.1 * np.sign(grads["bias"]), rtol=1e-5
  )


def test_schedule_can_be_jitted():
  schedule = optimizer.learning_rate_schedule("warmup_cosine", 1.0, 4, 12)
  np.testing.assert_allclose(jax.jit(schedule)(jnp.int32(8)), 0.5, atol=1e-6)
