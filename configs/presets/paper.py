r"""Paper scale (GPU): ResNet-50 at 224 x 224, 0.5 m/px, 100 h, 15 epochs.

  python -m experiments.sweep --config configs/sweeps/quality_grid.py:paper --workdir /data/grid

The quantity-vs-quality sweep scales `data.train_hours` to 10/100/1000 h.
"""

from avplan_jax.config_overrides import apply_overrides
from configs import base

OVERRIDES = {
    "data.train_hours": 100.0,
    "data.val_hours": 10.0,
    "model.name": "resnet50",
    "model.dtype": "bfloat16",
    "train.batch_size": 256,
    "train.epochs": 15,
    "train.learning_rate": 1e-3,
    "train.warmup_steps": 1000,
    "train.checkpoint_every_steps": 5000,
    "eval.closed_loop_scenes": -1,
    "eval.closed_loop_batch": 64,
    "eval.influence_samples": 4096,
}


def get_config():
  return apply_overrides(base.get_config(), OVERRIDES, "paper preset")
