r"""Quality grid: range {20, 40, 60 m, full} x FoV {70, 130, 270, 360 deg}.

16 cells, same training data, same epochs, evaluated on AV-grade input.

  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu --workdir /tmp/grid
"""

from avplan_jax.sweeps import run_groups
from configs.sweeps import cell, make_sweep, range_fov_name

# The grid's axes, as the sweep's reports read them.
RANGES_M = run_groups.RANGES_M
FOVS_DEG = run_groups.FOVS_DEG


def cells(finetune=False):
  return [
      cell(
          range_fov_name(r, f) + ("_ft" if finetune else ""),
          degrade__range_m=r,
          degrade__fov_deg=f,
          finetune__enabled=finetune,
      )
      for r in RANGES_M
      for f in FOVS_DEG
  ]


def get_config(preset="cpu"):
  return make_sweep(preset, "quality_grid", cells(), report=("range", "fov"))
