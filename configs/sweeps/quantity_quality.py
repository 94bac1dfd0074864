r"""Quantity vs quality: 1x AV-grade vs 10x degraded, with and without fine-tuning.

The 10x cells train on ten times the preset's `data.train_hours`; fine-tuning uses
the first 10% of that data at AV-grade quality, i.e. exactly the 1x AV-grade
quantity, as in the study (1000 h low quality + 100 h AV-grade). 10x AV-grade is
the upper line.

  python -m experiments.sweep --config configs/sweeps/quantity_quality.py:cpu --workdir /tmp/qq
"""

from configs import presets
from configs.sweeps import cell, make_sweep, range_fov_name

DEGRADED = ((20.0, 360.0), (40.0, 270.0), (40.0, 130.0), (60.0, 360.0))


def get_config(preset="cpu"):
  hours = presets.get(preset or "cpu").data.train_hours
  cells = [
      cell("av_grade_1x"),
      cell("av_grade_10x", data__train_hours=10 * hours),
  ]
  for r, f in DEGRADED:
    for finetune in (False, True):
      cells.append(
          cell(
              range_fov_name(r, f) + "_10x" + ("_ft" if finetune else ""),
              data__train_hours=10 * hours,
              degrade__range_m=r,
              degrade__fov_deg=f,
              finetune__enabled=finetune,
          )
      )
  return make_sweep(preset, "quantity_quality", cells, report=("quantity",))
