r"""Geometric accuracy: positional noise (IoU) x rotational noise.

AV-grade is IoU 1.0 and 0 deg; the study used IoU 0.1 and 30 deg as the noisy
levels and found ~1 cm of ADE difference. A 20 m / 360 deg cell is the yardstick
the finding compares the noise with.

  python -m experiments.sweep --config configs/sweeps/geometric.py:cpu --workdir /tmp/geo
"""

from configs.sweeps import cell, make_sweep

IOUS = (1.0, 0.5, 0.1)
ROTATIONS_DEG = (0.0, 30.0)


def cells():
  """The noise cells, then the 20 m / 360 deg yardstick."""
  noisy = [
      cell(
          f"iou_{iou:g}_rot_{rot:g}",
          degrade__iou=iou,
          degrade__rotation_noise_deg=rot,
      )
      for iou in IOUS
      for rot in ROTATIONS_DEG
  ]
  # The finding weighs the noise against the effect of a 20 m range (R in
  # findings.geometry_finding), so the report needs that cell beside the noisy
  # ones; it is the quality grid's cell, config for config (the study borrows
  # its rows).
  return noisy + [cell("range_20m_fov_360", degrade__range_m=20.0)]


def get_config(preset="cpu"):
  return make_sweep(preset, "geometric", cells(), report=("geometry",))
