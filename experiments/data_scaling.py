r"""The data-scaling report of a sweep workdir: fits, figure, equivalent hours.

  python -m experiments.data_scaling --workdir results/data_scaling
  python -m experiments.data_scaling --workdir /tmp/ds --out /tmp/ds_report \
      --budget_config configs/sensor_budget.py --draws 1000

Reads WORKDIR/results/*.json (the rows of configs/sweeps/data_scaling.py),
writes data_scaling.md, data_scaling.json and figures/data_scaling.png into
--out (default: WORKDIR) and prints the markdown
(`avplan_jax/workflows/data_scaling_report.py`). The sensor profiles'
equivalent hours are priced with the cost model of --budget_config
(`--nocosts` leaves the prices out).
"""

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.sweeps import scaling
from avplan_jax.workflows import data_scaling_report

_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Sweep workdir holding results/<cell>__seed<k>.json."
)
_OUT = flags.DEFINE_string("out", "", "Output folder (default: --workdir).")
_BUDGET_CONFIG = config_flags.DEFINE_config_file(
    "budget_config",
    "configs/sensor_budget.py",
    "Cost model of the sensor-budget report (configs/sensor_budget.py).",
    lock_config=True,
)
_COSTS = flags.DEFINE_bool(
    "costs", True, "Price the equivalent hours with --budget_config."
)
_DRAWS = flags.DEFINE_integer(
    "draws", scaling.DRAWS, "Bootstrap draws per interval."
)
flags.mark_flags_as_required(["workdir"])


def main(argv):
  del argv
  print(
      data_scaling_report.write_report(
          _WORKDIR.value,
          _OUT.value or None,
          budget_config=_BUDGET_CONFIG.value if _COSTS.value else None,
          draws=_DRAWS.value,
      )
  )


if __name__ == "__main__":
  cli.run(main)
