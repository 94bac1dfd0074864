r"""The learning-curve report of sweep folders: tables, figures, the rule's verdict.

  python -m experiments.learning_curve --workdir results/learning_curve
  python -m experiments.learning_curve --workdir /tmp/lc/steps_300,/tmp/lc/steps_1200 \
      --out /tmp/lc_report --budget_hours 24 --planned_runs 138

Reads WORKDIR/results/*.json of each --workdir (comma-separated; the rows of
configs/sweeps/learning_curve.py, a run found twice kept once) and the
training logs beside them where present, writes learning_curve.md,
learning_curve.json and figures/ into --out (default: the first WORKDIR) and
prints the markdown (`avplan_jax/workflows/learning_curve_report.py`).
"""

from absl import flags

from avplan_jax import cli
from avplan_jax.workflows import learning_curve_report

_WORKDIR = flags.DEFINE_list(
    "workdir",
    None,
    "Sweep workdirs holding results/<cell>__seed<k>.json (comma-separated).",
)
_OUT = flags.DEFINE_string(
    "out", "", "Output folder (default: the first --workdir)."
)
_BUDGET_HOURS = flags.DEFINE_float(
    "budget_hours",
    learning_curve_report.BUDGET_HOURS,
    "Wall-time budget of the whole second edition [h], the rows' own time "
    "included.",
)
_PLANNED_RUNS = flags.DEFINE_integer(
    "planned_runs",
    learning_curve_report.PLANNED_RUNS,
    "Runs the second edition makes at the chosen size (default: as many as "
    "the first edition's distinct models).",
)
flags.mark_flags_as_required(["workdir"])


def main(argv):
  del argv
  print(
      learning_curve_report.write_report(
          _WORKDIR.value,
          _OUT.value or None,
          budget_hours=_BUDGET_HOURS.value,
          planned_runs=_PLANNED_RUNS.value,
      )
  )


if __name__ == "__main__":
  cli.run(main)
