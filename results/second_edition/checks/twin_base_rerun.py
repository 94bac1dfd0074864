"""Did a fine-tuned twin's retrained base model reproduce the published one?

Before sitting 10 the machine was replaced and the trained models went with
it (RUN.md, "The machine was replaced"), so every fine-tuned twin of a
range_fov cell trains its base model again before it fine-tunes. Its row
keeps that model's metrics before fine-tuning (`metrics_before_finetune`), and
the base cell's own row, published earlier, holds the first training's. Same
config, same code (`51eaad3`), same pinned packages: the two should agree.
Run from the repository root:

  python results/second_edition/checks/twin_base_rerun.py \
      results/second_edition/quality_grid

For each fine-tuned row whose base model has a row of its own in the same
folder (matched by training key, not by name), prints how many of the
evaluation's metrics agree within rerun_row's tolerance and the largest differences. A twin whose base
model was trained once for both rows (part 9) compares that model with
itself, so there agreement is expected by construction; only a retrained
base is a rerun. Exit status 1 when some pair differs.
"""

import glob
import json
import os
import sys

from avplan_jax.sweeps import plan
from avplan_jax.workflows import rerun_row


def rows_by_training_key(folder: str) -> tuple[dict, list]:
  """({training key: base row}, [fine-tuned rows]) of folder/results/."""
  bases, twins = {}, []
  for path in sorted(glob.glob(os.path.join(folder, "results", "*.json"))):
    with open(path) as f:
      row = json.load(f)
    row["_path"] = path
    key = plan.training_key(rerun_row.row_config(row))
    if row.get("metrics_before_finetune"):
      twins.append((key, row))
    else:
      bases[key] = row
  return bases, twins


def main(folder: str) -> int:
  bases, twins = rows_by_training_key(folder)
  differing_pairs = 0
  for key, twin in twins:
    base = bases.get(key)
    if base is None:
      print(f"{os.path.basename(twin['_path'])}: no base row in {folder}")
      continue
    before = twin["metrics_before_finetune"]
    # The base row also records its training's bookkeeping (steps, hours,
    # seconds), which the metrics before fine-tuning do not repeat.
    recorded = {k: v for k, v in base["metrics"].items() if k in before}
    comparisons = rerun_row.compare_metrics(recorded, before)
    judged = [c for c in comparisons if c.verdict != rerun_row.NOT_JUDGED]
    differing = [c for c in judged if c.verdict == rerun_row.DIFFERS]
    differing_pairs += bool(differing)
    largest = sorted(
        (c for c in differing if c.difference is not None),
        key=lambda c: -abs(c.difference),
    )[:3]
    shown = ", ".join(
        f"{c.name} {c.recorded:.6g} -> {c.rerun:.6g}" for c in largest
    )
    print(
        f"{os.path.basename(base['_path'])} vs "
        f"{os.path.basename(twin['_path'])}: "
        f"{len(judged) - len(differing)} of {len(judged)} metrics agree"
        + (f"; largest differences: {shown}" if shown else "")
    )
  print(f"{len(twins)} fine-tuned rows, {differing_pairs} differ from their base")
  return 1 if differing_pairs else 0


if __name__ == "__main__":
  if len(sys.argv) != 2:
    raise SystemExit(__doc__)
  raise SystemExit(main(sys.argv[1]))
