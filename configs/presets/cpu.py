r"""CPU scale: every experiment of the study at reduced scale, a few hours on CPU.

  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu --workdir /tmp/grid

1 h of synthetic training data (144 scenes), 0.25 h validation, 112 x 112 raster at
1 m/px, small ResNet-18 (width 16), 6 epochs.
"""

from avplan_jax.config_overrides import apply_overrides
from configs import base

# Only what differs from configs/base.py (batch 64, lr 1e-3, 100 warm-up steps
# and 256 influence samples are base values).
OVERRIDES = {
    "data.train_hours": 1.0,
    "data.val_hours": 0.25,
    "data.frame_stride": 2,
    "raster.size": (112, 112),
    "raster.pixel_size": 1.0,
    "model.name": "resnet18",
    "model.width": 16,
    "train.epochs": 6,
    "eval.closed_loop_scenes": -1,  # every validation scene
    "eval.closed_loop_batch": 12,
}


def get_config():
  return apply_overrides(base.get_config(), OVERRIDES, "cpu preset")
