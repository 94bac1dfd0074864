"""The smallest sweep settings that still run every stage (data, training,
fine-tuning, open and closed loop): tests of sweep runners and launchers."""

from avplan_jax.config_overrides import apply_overrides
from configs.sweeps import cell, make_sweep

TINY = {
    "data.train_hours": 0.007,  # 2 scenes
    "data.val_hours": 0.007,
    "data.frame_stride": 8,
    "data.max_agents": 16,
    "data.max_lanes": 24,
    "raster.size": (32, 32),
    "raster.pixel_size": 3.5,
    "model.width": 4,
    "train.batch_size": 16,
    "train.epochs": 1,
    "train.warmup_steps": 1,
    "train.log_every_steps": 1,
    "train.host_devices": 1,  # the test process's one CPU device
    "finetune.epochs": 1,
    "finetune.train_fraction": 0.5,
    "eval.batch_size": 32,
    "eval.closed_loop_scenes": 1,
    "eval.closed_loop_batch": 1,
}


def tiny_sweep(data_root, cells=None, seeds=(0,), name="tiny"):
  """A locked sweep config of `cells` (default: AV-grade and its fine-tuned
  twin) at the TINY settings, data under `data_root`."""
  if cells is None:
    cells = [cell("av_grade"), cell("av_grade_ft", finetune__enabled=True)]
  config = make_sweep("quickstart", name, cells, seeds=seeds)
  overrides = dict(TINY, **{"data.root": str(data_root)})
  return apply_overrides(config, overrides, f"{name} sweep")
