"""Learning-rate schedules and the AdamW optimizer, from `config.train`.

The total step count is not a config field: it follows from the data
(steps_per_epoch * epochs, capped by train.max_steps), so the caller passes it.
"""

from __future__ import annotations

import jax
import optax

SCHEDULES = ("warmup_cosine", "warmup_constant")


def learning_rate_schedule(
    name: str, peak_learning_rate: float, warmup_steps: int, total_steps: int
) -> optax.Schedule:
  """Linear warmup from 0 to the peak, then cosine decay to 0 or constant.

  Args:
    name: "warmup_cosine" (decay reaches 0 at `total_steps`) or
      "warmup_constant".
    peak_learning_rate: rate reached at the end of the warmup.
    warmup_steps: length of the linear warmup (clipped to total_steps).
    total_steps: number of optimizer steps of the run (>= 1).

  Returns:
    step -> learning rate.
  """
  if name not in SCHEDULES:
    raise ValueError(
        f"config.train.schedule={name!r} is not one of {SCHEDULES}"
    )
  if total_steps < 1:
    raise ValueError(
        f"total_steps={total_steps} must be positive (is the "
        "training set empty?)"
    )
  if warmup_steps < 0:
    raise ValueError(f"config.train.warmup_steps={warmup_steps} is negative")
  warmup_steps = min(warmup_steps, total_steps)
  warmup = optax.linear_schedule(0.0, peak_learning_rate, max(warmup_steps, 1))
  if name == "warmup_constant":
    after = optax.constant_schedule(peak_learning_rate)
  else:
    after = optax.cosine_decay_schedule(
        peak_learning_rate, max(total_steps - warmup_steps, 1)
    )
  if warmup_steps == 0:
    return after
  return optax.join_schedules([warmup, after], [warmup_steps])


def decay_mask(params):
  """Pytree of bools: weight-decay kernels only.

  Biases and BatchNorm scales/offsets (1-D leaves) are left undecayed, the usual
  choice for ResNets: decaying them only shrinks normalisation, not capacity.
  """
  return jax.tree.map(lambda leaf: leaf.ndim > 1, params)


def make_optimizer(
    schedule: optax.Schedule, weight_decay: float
) -> optax.GradientTransformation:
  """AdamW with the given schedule and decoupled weight decay on kernels."""
  return optax.adamw(schedule, weight_decay=weight_decay, mask=decay_mask)
