r"""The quality grid, each model fine-tuned on a small AV-grade set.

Fine-tuning (as in the study): 2 epochs on 10% of the training quantity of AV-grade
data at 1/10 of the base learning rate. Cells share names with `quality_grid` plus
"_ft", so the report compares the two when both ran in one workdir.

  python -m experiments.sweep --config configs/sweeps/finetune_grid.py:cpu --workdir /tmp/grid
"""

from configs.sweeps import make_sweep
from configs.sweeps import quality_grid


def get_config(preset="cpu"):
  return make_sweep(
      preset,
      "finetune_grid",
      quality_grid.cells(finetune=True),
      report=("finetune",),
  )
