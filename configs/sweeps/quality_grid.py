r"""Quality grid: range {20, 40, 60 m, full} x FoV {70, 130, 270, 360 deg}.

16 cells, same training data, same epochs, evaluated on AV-grade input.

  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu --workdir /tmp/grid
"""

from configs.sweeps import cell, make_sweep, range_fov_name

RANGES_M = (20.0, 40.0, 60.0, float("inf"))
FOVS_DEG = (70.0, 130.0, 270.0, 360.0)


def cells(finetune=False):
  return [
      cell(range_fov_name(r, f) + ("_ft" if finetune else ""),
           degrade__range_m=r, degrade__fov_deg=f, finetune__enabled=finetune)
      for r in RANGES_M for f in FOVS_DEG
  ]


def get_config(preset="cpu"):
  return make_sweep(preset, "quality_grid", cells(),
                    report=("range", "fov"))
