"""Writing the sensor budget report of a sweep workdir (files on disk).

`write_report(budget_config, results_dir, out_dir)` reads the rows
(`results.read_rows`), costs the cells and finds the fronts
(`sensor_budget`), draws the figure (`budget_front`) and writes
sensor_budget.md and sensor_budget.json into `out_dir`.
"""

from __future__ import annotations

import json
import os

from avplan_jax.evaluation import report
from avplan_jax.plots import budget_front
from avplan_jax.sweeps import results
from avplan_jax.sweeps import sensor_budget


def write_report(
    budget_config, results_dir: str, out_dir: str, scaling_path: str = ""
) -> str:
  """Writes the report files; returns the recommendation paragraph.

  `scaling_path`: a data-scaling report's data_scaling.json
  (`workflows.data_scaling_report`); its sensor fleets' equivalent hours are
  priced by `budget_config` in a section of their own (cost per AV-equivalent
  hour, `sensor_budget.av_equivalent_lines`). "" leaves it out.

  Raises:
    FileNotFoundError: no result rows under `results_dir`/results, or no
      file at a given `scaling_path`.
  """
  rows = results.read_rows(results_dir)
  if not rows:
    raise FileNotFoundError(
        f"{os.path.join(results_dir, 'results')}: no result "
        "rows (results/<cell>__seed<k>.json)"
    )
  metrics = tuple(budget_config.metrics)
  budget = float(budget_config.budget_usd)
  cells, skipped = sensor_budget.cells_of(rows, budget_config)
  figure = None
  if cells:
    path = os.path.join(out_dir, budget_config.figure)
    budget_front.draw_fronts(cells, metrics, budget, path)
    figure = os.path.basename(path)
  text, payload = sensor_budget.report_markdown(
      cells, skipped, metrics, budget, figure
  )
  if scaling_path:
    with open(scaling_path) as f:
      scaling_payload = json.load(f)
    lines = sensor_budget.av_equivalent_lines(scaling_payload, budget_config)
    text += "\n".join(
        [
            "",
            "## Cost per AV-equivalent hour (data-scaling fits)",
            "",
            f"From `{scaling_path}`: the hours of each sensor fleet whose "
            "fitted val ADE matches the AV-grade fit at the hours given, "
            "priced by this cost model.",
            "",
        ]
        + ([f"- {line}" for line in lines] or ["- No sensor fleet there."])
        + [""]
    )
    payload["av_equivalent"] = lines
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, "sensor_budget.md"), "w") as f:
    f.write(text)
  report.write_json(payload, os.path.join(out_dir, "sensor_budget.json"))
  return payload["recommendation"]
