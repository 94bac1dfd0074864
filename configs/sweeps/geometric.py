r"""Geometric accuracy: positional noise (IoU) x rotational noise.

AV-grade is IoU 1.0 and 0 deg; the study used IoU 0.1 and 30 deg as the noisy
levels and found ~1 cm of ADE difference.

  python -m experiments.sweep --config configs/sweeps/geometric.py:cpu --workdir /tmp/geo
"""

from configs.sweeps import cell, make_sweep

IOUS = (1.0, 0.5, 0.1)
ROTATIONS_DEG = (0.0, 30.0)


def get_config(preset="cpu"):
  cells = [
      cell(
          f"iou_{iou:g}_rot_{rot:g}",
          degrade__iou=iou,
          degrade__rotation_noise_deg=rot,
      )
      for iou in IOUS
      for rot in ROTATIONS_DEG
  ]
  return make_sweep(preset, "geometric", cells, report=("geometry",))
