r"""Agent influence of the AV-grade model and of models trained at 20 m and 270 deg.

python -m experiments.sweep --config configs/sweeps/influence.py:cpu --workdir /tmp/infl
"""

from configs.sweeps import cell, make_sweep


def cells():
  return [
      cell("range_full_fov_360", eval__influence=True),
      cell("range_20m_fov_360", degrade__range_m=20.0, eval__influence=True),
      cell("range_full_fov_270", degrade__fov_deg=270.0, eval__influence=True),
  ]


def get_config(preset="cpu"):
  return make_sweep(preset, "influence", cells(), report=("influence",))
