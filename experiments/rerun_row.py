r"""Reruns one committed result row and compares its metrics.

  python -m experiments.rerun_row --row results/quickstart/results/av_grade__seed0.json \
      [--workdir /tmp/rerun] [--data_root /tmp/avplan_data] [--rtol 1e-6] [--atol 1e-9]

Runs the row's (cell, seed) from its recorded config in a scratch workdir
(default: a new temporary folder, kept and named at the end) and prints every
metric recorded against rerun, with the difference and a verdict (within
tolerance / differs), and notes where the row was made by other code (its
edition, the commit in the sweep's parts.csv) or other packages than today's:
there a difference is expected. Exit status 0 when every judged metric is
within tolerance, 1 otherwise.
"""

import tempfile

from absl import app
from absl import flags

from avplan_jax import cli
from avplan_jax.workflows import rerun_row

_ROW = flags.DEFINE_string(
    "row", None, "A result row (results/*/results/*.json)."
)
_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Scratch sweep workdir (default: a new temporary folder)."
)
_DATA_ROOT = flags.DEFINE_string(
    "data_root",
    None,
    "Where generated data lives (default: configs/base.py's).",
)
_RTOL = flags.DEFINE_float(
    "rtol", rerun_row.DEFAULT_RTOL, "Relative tolerance.", lower_bound=0.0
)
_ATOL = flags.DEFINE_float(
    "atol", rerun_row.DEFAULT_ATOL, "Absolute tolerance.", lower_bound=0.0
)
flags.mark_flags_as_required(["row"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  workdir = _WORKDIR.value or tempfile.mkdtemp(prefix="rerun_row_")
  comparisons, notes, _ = rerun_row.check_row(
      _ROW.value,
      workdir,
      data_root=_DATA_ROOT.value,
      rtol=_RTOL.value,
      atol=_ATOL.value,
  )
  print(rerun_row.format_report(comparisons, notes, _ROW.value))
  print(f"rerun workdir: {workdir}")
  if any(c.verdict == rerun_row.DIFFERS for c in comparisons):
    raise SystemExit(1)


if __name__ == "__main__":
  cli.run(main)
