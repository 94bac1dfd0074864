"""Does fine-tuning train? Fine-tuned rows against their base models.

Issue 31 asks, at the learning curves' scale, whether fine-tuning with the
paper's ratio (a tenth of the training set, 2 epochs, lr / 10) still moves the
planner: at the first edition's 0.25 h it was 20 SGD steps. A fine-tuned row
(`finetune.enabled`) carries the base model's metrics
(`metrics_before_finetune`) beside its own, and its model folder's
metrics.jsonl holds the fine-tuning phase's training losses. `checks(rows)`
pairs the two per row; `markdown(found)` is the report's table.
"""

from __future__ import annotations

import json
import math
import os
from typing import NamedTuple, Sequence

from avplan_jax.sweeps import run_groups


class FinetuneCheck(NamedTuple):
  """One fine-tuned row against its base model.

  ade_before / ade_after: val ADE [m] of the base and the fine-tuned model;
  loss_first / loss_last: the fine-tuning phase's first and last logged
  training loss (NaN where its log is not beside the row); steps: its SGD
  steps; hours: the fine-tuning set's hours.
  """

  cell: str
  seed: int
  steps: float
  hours: float
  ade_before: float
  ade_after: float
  loss_first: float
  loss_last: float


# The training log's phase of a fine-tuning run (train/loop.py's records).
FINETUNE_PHASE = "finetune"


def _train_losses(model_dir: str) -> list[float]:
  """The logged fine-tuning losses of a model folder's metrics.jsonl, by step
  ([] where it is not there)."""
  path = os.path.join(model_dir, "metrics.jsonl")
  if not os.path.exists(path):
    return []
  with open(path) as f:
    records = [json.loads(line) for line in f if line.strip()]
  train = [
      r for r in records if r.get("phase") == FINETUNE_PHASE and "loss" in r
  ]
  return [r["loss"] for r in sorted(train, key=lambda r: r["step"])]


def check_of(row: dict, workdir: str = "") -> FinetuneCheck:
  """The check of one fine-tuned row; a relative model_dir is under
  `workdir`."""
  losses = _train_losses(os.path.join(workdir, row.get("model_dir") or ""))
  return FinetuneCheck(
      cell=str(row.get("cell")),
      seed=int(row.get("seed", -1)),
      steps=run_groups.metric_value(row, "train_steps"),
      hours=run_groups.metric_value(row, "finetune_hours"),
      ade_before=run_groups.metric_value(
          row, "ade", section="metrics_before_finetune"
      ),
      ade_after=run_groups.metric_value(row, "ade"),
      loss_first=losses[0] if losses else math.nan,
      loss_last=losses[-1] if losses else math.nan,
  )


def checks(rows: Sequence[dict], workdir: str = "") -> list[FinetuneCheck]:
  """The checks of the fine-tuned rows among `rows`, by cell and seed."""
  found = [
      check_of(row, workdir)
      for row in rows
      if run_groups.config_value(row, "finetune.enabled")
  ]
  return sorted(found, key=lambda c: (c.cell, c.seed))


def _number(value: float, digits: int = 3) -> str:
  return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"


def markdown(found: Sequence[FinetuneCheck]) -> str:
  """A table of the checks: steps, hours, val ADE before -> after with the
  change, and the fine-tuning loss first -> last."""
  lines = [
      "| cell | seed | fine-tune steps | hours | val ADE before → after [m] "
      "| change | loss first → last |",
      "|---|---|---|---|---|---|---|",
  ]
  for c in found:
    change = c.ade_after - c.ade_before
    change_text = f"{change:+.3f}" if math.isfinite(change) else "n/a"
    steps = f"{c.steps:g}" if math.isfinite(c.steps) else "n/a"
    lines.append(
        f"| {c.cell} | {c.seed} | {steps} | {_number(c.hours, 3)} | "
        f"{_number(c.ade_before)} → {_number(c.ade_after)} | "
        f"{change_text} | "
        f"{_number(c.loss_first, 2)} → {_number(c.loss_last, 2)} |"
    )
  return "\n".join(lines)
