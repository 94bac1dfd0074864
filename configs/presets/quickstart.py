r"""Quickstart scale: minutes on a 2-core CPU, shows the effect of range and FoV.

  python -m experiments.train --config configs/presets/quickstart.py --workdir /tmp/q

Small synthetic world (0.2 h train, 0.03 h validation), 112 x 112 raster at
1 m/px (the same 112 m window as the paper's 224 x 224 at 0.5 m), tiny ResNet.
"""

from avplan_jax.config_overrides import apply_overrides
from configs import base

OVERRIDES = {
    "data.train_hours": 0.2,
    "data.val_hours": 0.03,
    "data.frame_stride": 3,
    "raster.size": (112, 112),
    "raster.pixel_size": 1.0,
    "model.name": "resnet_tiny",
    "model.width": 16,
    "train.batch_size": 32,
    "train.epochs": 3,
    "train.learning_rate": 2e-3,
    "train.warmup_steps": 20,
    "train.log_every_steps": 20,
    "train.checkpoint_every_steps": 200,
    "eval.closed_loop_scenes": -1,  # every validation scene
    "eval.closed_loop_batch": 5,
    "eval.influence_samples": 32,
}


def get_config():
  return apply_overrides(base.get_config(), OVERRIDES, "quickstart preset")
