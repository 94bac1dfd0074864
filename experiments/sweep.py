r"""Runs a sweep: every (cell, seed) -> data -> train -> fine-tune -> evaluate.

  python -m experiments.sweep --config configs/sweeps/quickstart.py --workdir /tmp/quickstart
  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu \
      --workdir /tmp/grid --config.train.epochs=3
  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu \
      --workdir /tmp/grid --dry_run
  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu \
      --workdir /tmp/grid --cell range_20m_fov_70 --seed 0   # one job of a cluster

Rerunning skips runs finished with exactly this config and resumes an
interrupted one; a run whose row was made by other settings is made again (the
old row goes to results/superseded/), and --dry_run lists it as "redo" with
the fields that differ. The summary
(summary.csv/json), the report (report.md) and figures land in the workdir.
"""

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli

from avplan_jax.workflows import sweep_runner as runner

_CONFIG = config_flags.DEFINE_config_file(
    "config",
    None,
    "Sweep config file (configs/sweeps/NAME.py[:PRESET]).",
    lock_config=True,
)
_WORKDIR = flags.DEFINE_string("workdir", None, "Sweep output folder.")
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "List the runs and stop.")
_CELLS = flags.DEFINE_multi_string("cell", [], "Run only these cells.")
_SEEDS = flags.DEFINE_multi_integer("seed", [], "Run only these seeds.")
_REPORT = flags.DEFINE_bool("report", True, "Write report.md and figures.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  del argv
  summary = runner.run_sweep(
      _CONFIG.value,
      _WORKDIR.value,
      cells=_CELLS.value,
      seeds=_SEEDS.value,
      dry_run=_DRY_RUN.value,
      write_report=_REPORT.value,
  )
  if summary:
    print(runner.summary_table(summary))
    print(f"\nresults, summary.csv and report.md in {_WORKDIR.value}")


if __name__ == "__main__":
  cli.run(main)
