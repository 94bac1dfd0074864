r"""The sensor budget report of a sensor sweep: costs, Pareto fronts, advice.

  python -m experiments.sensor_budget --config configs/sensor_budget.py \
      --results /tmp/mix --config.budget_usd=50000

Reads RESULTS/results/*.json (the sweep's rows), writes sensor_budget.md,
sensor_budget.json and the figure into --out (default: RESULTS) and prints
the recommendation. --scaling adds the cost per AV-equivalent hour of the
sensor fleets of a data-scaling report (experiments.data_scaling).
"""

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.workflows import budget_report

_CONFIG = config_flags.DEFINE_config_file(
    "config",
    "configs/sensor_budget.py",
    "Cost model (configs/sensor_budget.py).",
    lock_config=True,
)
_RESULTS = flags.DEFINE_string(
    "results", None, "Sweep workdir holding results/<cell>__seed<k>.json."
)
_OUT = flags.DEFINE_string("out", "", "Output folder (default: --results).")
_SCALING = flags.DEFINE_string(
    "scaling",
    "",
    "A data-scaling report's data_scaling.json (experiments.data_scaling): "
    "price its sensor fleets' equivalent hours (cost per AV-equivalent hour).",
)
flags.mark_flags_as_required(["results"])


def main(argv):
  del argv
  paragraph = budget_report.write_report(
      _CONFIG.value,
      _RESULTS.value,
      _OUT.value or _RESULTS.value,
      scaling_path=_SCALING.value,
  )
  print(paragraph)


if __name__ == "__main__":
  cli.run(main)
