r"""Quantity vs quality: 1x AV-grade vs 10x degraded, with and without fine-tuning.

The 10x cells train on ten times the preset's `data.train_hours`; fine-tuning uses
the first 10% of that data at AV-grade quality, i.e. exactly the 1x AV-grade
quantity, as in the study (1000 h low quality + 100 h AV-grade). 10x AV-grade is
the upper line.

Both protocols (issue 31 §2):
* the paper's (cells `*_10x`, `*_10x_ft`): equal epochs, so 10x data also
  gets 10x the SGD steps;
* equal steps (cells `*_10x_equal_steps`, `*_10x_equal_steps_ft`): the 10x
  data in the 1x cell's SGD steps (`one_x_steps`, as `train.max_steps`), so
  what differs from 1x is the data's diversity alone.

  python -m experiments.sweep --config configs/sweeps/quantity_quality.py:cpu --workdir /tmp/qq
"""

import math

from avplan_jax.sweeps import cost
from configs import presets
from configs.sweeps import cell, make_sweep, range_fov_name

DEGRADED = ((20.0, 360.0), (40.0, 270.0), (40.0, 130.0), (60.0, 360.0))
EQUAL_STEPS_SUFFIX = "_equal_steps"


def one_x_steps(config) -> int:
  """SGD steps of the 1x cell: epochs x steps per epoch (hours x
  `cost.FRAMES_PER_HOUR` / frame stride / batch, rounded down), capped by the
  preset's train.max_steps > 0 as training caps it.

  An estimate from the config (the loader's count can differ by a few steps
  per epoch, e.g. 373 against 375 at 1 h of the study preset); every row
  records the steps it trained (`metrics.train_steps`), so a report states
  both arms' real counts.
  """
  samples = config.data.train_hours * cost.FRAMES_PER_HOUR
  per_epoch = math.floor(
      samples / config.data.frame_stride / config.train.batch_size
  )
  steps = config.train.epochs * per_epoch
  cap = config.train.max_steps
  return min(steps, cap) if cap > 0 else steps


def cells(base):
  """The cells on `base` (a preset's config): the paper's arm, then the
  equal-steps arm; their hours and steps are multiples of base's."""
  hours = base.data.train_hours
  # The paper's protocol scales the steps with the data; a preset that caps
  # the steps caps the 1x cell, so its 10x cells get ten times the cap (no
  # preset caps today: the cells below are then exactly the first edition's).
  tenfold = {"data__train_hours": 10 * hours}
  if base.train.max_steps > 0:
    tenfold["train__max_steps"] = 10 * base.train.max_steps
  equal_steps = {
      "data__train_hours": 10 * hours,
      "train__max_steps": one_x_steps(base),
  }
  made = [cell("av_grade_1x"), cell("av_grade_10x", **tenfold)]
  for r, f in DEGRADED:
    for finetune in (False, True):
      made.append(
          cell(
              range_fov_name(r, f) + "_10x" + ("_ft" if finetune else ""),
              degrade__range_m=r,
              degrade__fov_deg=f,
              finetune__enabled=finetune,
              **tenfold,
          )
      )
  # The equal-steps arm, after the paper's cells (whose names and configs it
  # leaves as they were).
  made.append(cell("av_grade_10x" + EQUAL_STEPS_SUFFIX, **equal_steps))
  for r, f in DEGRADED:
    for finetune in (False, True):
      made.append(
          cell(
              range_fov_name(r, f)
              + "_10x"
              + EQUAL_STEPS_SUFFIX
              + ("_ft" if finetune else ""),
              degrade__range_m=r,
              degrade__fov_deg=f,
              finetune__enabled=finetune,
              **equal_steps,
          )
      )
  return made


def get_config(preset="cpu"):
  return make_sweep(
      preset,
      "quantity_quality",
      cells(presets.get(preset or "cpu")),
      report=("quantity",),
  )
