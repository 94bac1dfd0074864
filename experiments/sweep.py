r"""Runs a sweep: every (cell, seed) -> data -> train -> fine-tune -> evaluate.

  python -m experiments.sweep --config configs/sweeps/quickstart.py --workdir /tmp/quickstart
  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu \
      --workdir /tmp/grid --config.train.epochs=3 [--dry_run]
  python -m experiments.sweep --config configs/sweeps/quality_grid.py:cpu \
      --workdir /tmp/grid --cell range_20m_fov_70 --seed 0   # one cell, one seed
  python -m experiments.sweep ... --launcher=slurm [--dry_run]   # SLURM jobs
  python -m experiments.sweep ... --status           # every cell x seed's state
  python -m experiments.sweep ... --rewrite_reports  # summary from the rows

Rerunning skips runs finished with exactly this config and resumes an
interrupted one; a run whose row was made by other settings is made again (the
old row goes to results/superseded/), and --dry_run lists it as "redo" with
the fields that differ. --launcher=slurm (`pip install -e .[cluster]`, WORKDIR
and data.root on a shared file system) submits one job per trained model and
a gather job after them; a rerun submits only what is not done, queued or
running. The summary (summary.csv/json), report.md and figures land in WORKDIR.
"""

import sys

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.workflows import cluster
from avplan_jax.data import folders
from avplan_jax.sweeps import contrasts
from avplan_jax.sweeps import results
from avplan_jax.workflows import sweep_runner as runner
from configs import cluster as cluster_config

_CONFIG = config_flags.DEFINE_config_file(
    "config",
    None,
    "Sweep config file (configs/sweeps/NAME.py[:PRESET]).",
    lock_config=True,
)
_CLUSTER = config_flags.DEFINE_config_dict(
    "cluster",
    cluster_config.get_config(),
    "Cluster resources of --launcher=slurm (configs/cluster.py).",
)
_WORKDIR = flags.DEFINE_string("workdir", None, "Sweep output folder.")
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "List the runs and stop.")
_CELLS = flags.DEFINE_multi_string("cell", [], "Run only these cells.")
_SEEDS = flags.DEFINE_multi_integer("seed", [], "Run only these seeds.")
_REPORT = flags.DEFINE_bool("report", True, "Write report.md and figures.")
_LAUNCHER = flags.DEFINE_enum(
    "launcher",
    "local",
    cluster.LAUNCHERS,
    "local: run here, one run after another; slurm: one cluster job per "
    "trained model (a cell x seed and the runs that reuse its model).",
)
_STATUS = flags.DEFINE_bool(
    "status",
    False,
    "List every cell x seed as done / pending / running / interrupted / "
    "failed / not submitted, with its job id and log, and stop.",
)
_REWRITE = flags.DEFINE_bool(
    "rewrite_reports",
    False,
    "Rewrite summary and report from the rows in WORKDIR/results/ and stop "
    "(runs nothing).",
)
_MODELS_DIR = flags.DEFINE_string(
    "models_dir",
    None,
    "Folder of trained models (default WORKDIR/runs); sweeps given one "
    "folder share the models they have in common.",
)
flags.mark_flags_as_required(["config", "workdir"])


def _config_flags(argv) -> list[str]:
  """The --config.X=Y overrides of this command, for the jobs' commands."""
  return [a for a in argv[1:] if a.startswith("--config.")]


def main(argv):
  del argv
  sweep_config, workdir = _CONFIG.value, _WORKDIR.value
  if not (_STATUS.value or _DRY_RUN.value):  # those only read the workdir
    folders.check_writable(workdir, "--workdir")
  if _REWRITE.value:
    runner.gather(sweep_config, workdir, _REPORT.value)
    print(f"rewrote the summary and report in {workdir}")
    return
  if _STATUS.value or _LAUNCHER.value == "slurm":
    jobs = cluster.sweep_jobs(sweep_config, workdir, _CELLS.value, _SEEDS.value)
    if _STATUS.value:
      print(cluster.status_table(cluster.statuses(jobs, workdir)))
      return
    cluster.launch(
        jobs,
        workdir,
        _CLUSTER.value,
        cluster.gather_sweep,
        (sweep_config, workdir, _REPORT.value, tuple(jobs)),
        dry_run=_DRY_RUN.value,
        config_flags=_config_flags(sys.argv),
    )
    return
  summary = runner.run_sweep(
      sweep_config,
      workdir,
      cells=_CELLS.value,
      seeds=_SEEDS.value,
      dry_run=_DRY_RUN.value,
      write_report=_REPORT.value,
      models_dir=_MODELS_DIR.value,
  )
  if summary:
    print(runner.summary_table(summary))
    detectable = contrasts.DETECTABLE_TABLES.get(sweep_config.sweep.name)
    if detectable:
      print("\n" + "\n".join(detectable(results.read_rows(workdir))))
    print(f"\nresults, summary.csv and report.md in {workdir}")


if __name__ == "__main__":
  cli.run(main)
