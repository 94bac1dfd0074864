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

An estimated 9 h in all, in 31 parts (how it was estimated: `get_config`).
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
    # No loader pin: the first edition's rows were made with the builtin
    # loader (pinned here until a4a8a3e, removed since); they are kept as made
    # and checked for integrity only, so the preset now trains with Grain,
    # the one loader, and its identity differs from theirs.
}


def get_config():
  """The study preset.

  Total time: 31 parts (`configs/sweeps/study_plan.py`); the first grid parts (a
  cell and its fine-tuned twin, 6 runs) took 15 min on the quiet 2-core machine
  (27-36 min while it was shared with tests), so the whole study is an
  estimated 9 h (`results/quality_grid/parts.csv` logs each part's wall time;
  `python -m benchmarks.bench_study` gives a lower bound from timed steps).
  Data generation is included. Run it in parts with `python -m
  experiments.study`; published rows are picked up by the next sitting.
  """
  return apply_overrides(quickstart.get_config(), OVERRIDES, "study preset")
