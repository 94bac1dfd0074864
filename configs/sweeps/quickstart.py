r"""The README's main job: a few cells that show the range and FoV effects.

python -m experiments.sweep --config configs/sweeps/quickstart.py --workdir /tmp/quickstart
"""

from configs.sweeps import cell, make_sweep


def get_config(preset="quickstart"):
  cells = [
      cell("range_full_fov_360", eval__influence=True),
      cell("range_20m_fov_360", degrade__range_m=20.0),
      cell("range_full_fov_70", degrade__fov_deg=70.0),
      cell("range_20m_fov_70", degrade__range_m=20.0, degrade__fov_deg=70.0),
  ]
  return make_sweep(
      preset, "quickstart", cells, report=("range", "fov", "influence")
  )
