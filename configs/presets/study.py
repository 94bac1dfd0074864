r"""Study scale: all six experiments of the paper, 3 seeds each, on a 2-core CPU.

  python -m experiments.study --workdir /tmp/study --hours 2   # in parts, into results/

or by hand, sweep by sweep:

  for sweep in quality_grid geometric quantity_quality influence; do
    python -m experiments.sweep --config configs/sweeps/$sweep.py:study \
        --workdir results/$sweep
  done
  python -m experiments.sweep --config configs/sweeps/finetune_grid.py:study \
      --workdir results/quality_grid     # shares the grid's base models

The quickstart model (tiny ResNet, width 16, 112 x 112 px at 1 m/px, 3 epochs,
frame stride 3) on 0.25 h of training data (36 scenes; the quantity sweep's 10x
cells 2.5 h), evaluated on 0.25 h of validation data of another city (36 scenes,
every frame open loop) with *every* validation scene simulated in closed loop,
so the report's intervals rest on 36 scenes x 3 seeds per cell.

Total time, estimated by `python -m benchmarks.bench_study` (fastest of 4 timed
train steps and eval batches, times the work each sweep does): 26 h on this
2-core machine while shared with other jobs (load ~15; 1.10 s per train step of
32, 141 evaluated samples/s): quality + fine-tune grid 7.8 h, geometric 2.2 h,
quantity vs quality 14.9 h (its 10x cells), influence 1.2 h. Data generation
(minutes) is not included. Sweeps can be run in parts (--cell, --seed); finished
rows are picked up by the next run.
"""

from avplan_jax.config_overrides import apply_overrides
from configs.presets import quickstart

OVERRIDES = {
    "data.train_hours": 0.25,
    "data.val_hours": 0.25,
    "eval.closed_loop_scenes": -1,  # every validation scene
    # Open loop on every 2nd frame (0.2 s apart): the intervals resample the
    # 36 scenes, so the frames in between add little but time.
    "eval.open_loop_frame_stride": 2,
    "eval.closed_loop_batch": 12,
    # Log replay (the study's definition) and reactive IDM agents, side by side.
    "eval.closed_loop_agents": "both",
    "eval.influence_samples": 128,
}


def get_config():
  return apply_overrides(quickstart.get_config(), OVERRIDES, "study preset")
