r"""Quickstart scale: minutes on a 2-core CPU, shows the effect of range and FoV.

  python -m experiments.train --config configs/presets/quickstart.py --workdir /tmp/q

Small synthetic world (0.2 h train), 112 x 112 raster at 1 m/px (the same
112 m window as the paper's 224 x 224 at 0.5 m), tiny ResNet. Validation on
0.25 h (36 scenes, the study's size) but sparsely: the intervals resample
scenes, so 36 scenes at every 8th frame measure a contrast better than 5 scenes
at every frame, for the same open-loop time; closed loop on the first 12.
"""

from avplan_jax.config_overrides import apply_overrides
from configs import base

OVERRIDES = {
    "data.train_hours": 0.2,
    "data.val_hours": 0.25,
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
    # Every 8th frame (0.8 s apart): as many open-loop samples as 5 scenes
    # at every frame, spread over 36 scenes (the contrasts' noise is mostly
    # between scenes, not between frames of a scene).
    "eval.open_loop_frame_stride": 8,
    # Closed loop costs per scene simulated: the first 12 scenes, in one batch
    # (about the time 5 scenes in batches of 5 took).
    "eval.closed_loop_scenes": 12,
    "eval.closed_loop_batch": 12,
    "eval.influence_samples": 32,
}


def get_config():
  return apply_overrides(base.get_config(), OVERRIDES, "quickstart preset")
