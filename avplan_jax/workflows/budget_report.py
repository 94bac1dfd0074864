"""Writing the sensor budget report of a sweep workdir (files on disk).

`write_report(budget_config, results_dir, out_dir)` reads the rows
(`results.read_rows`), costs the cells and finds the fronts
(`sensor_budget`), draws the figure (`budget_front`) and writes
sensor_budget.md and sensor_budget.json into `out_dir`.
"""

from __future__ import annotations

import os

from avplan_jax.evaluation import report
from avplan_jax.plots import budget_front
from avplan_jax.sweeps import results
from avplan_jax.sweeps import sensor_budget


def write_report(budget_config, results_dir: str, out_dir: str) -> str:
  """Writes the report files; returns the recommendation paragraph.

  Raises:
    FileNotFoundError: no result rows under `results_dir`/results.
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
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, "sensor_budget.md"), "w") as f:
    f.write(text)
  report.write_json(payload, os.path.join(out_dir, "sensor_budget.json"))
  return payload["recommendation"]
