"""The fine-tuning check on constructed rows: pairs, losses from the log, table."""

import json
import math

from avplan_jax.sweeps import finetune_check
from tests import sweep_rows


def _finetuned_row(model_dir, seed=0, ade=1.10, before_ade=1.40):
  row = sweep_rows.row(
      "range_20m_fov_70_1h_1200steps_ft",
      seed,
      ade,
      finetune=True,
      before=(before_ade, 0.01),
      train_steps=74,
      finetune_hours=0.1,
  )
  row["model_dir"] = model_dir
  return row


def _write_log(folder, losses):
  folder.mkdir(parents=True)
  with open(folder / "metrics.jsonl", "w") as f:
    # Out of step order, with an eval record between: the check sorts by
    # step and reads training records only.
    records = [
        {"phase": "finetune", "step": 20 * (i + 1), "loss": loss}
        for i, loss in enumerate(losses)
    ]
    records.insert(1, {"phase": "eval", "step": 20, "loss": 99.0})
    for record in reversed(records):
      f.write(json.dumps(record) + "\n")


def test_a_finetuned_row_is_paired_with_its_base_and_its_log(tmp_path):
  _write_log(tmp_path / "runs" / "ft", [12.0, 10.5, 9.25])
  row = _finetuned_row("runs/ft")
  base = sweep_rows.row("range_20m_fov_70_1h_1200steps", 0, 1.40)

  found = finetune_check.checks([base, row], workdir=str(tmp_path))

  assert len(found) == 1  # the base row is no fine-tuning check
  check = found[0]
  assert check.cell == "range_20m_fov_70_1h_1200steps_ft"
  assert check.steps == 74 and check.hours == 0.1
  assert (check.ade_before, check.ade_after) == (1.40, 1.10)
  assert (check.loss_first, check.loss_last) == (12.0, 9.25)


def test_a_row_without_its_log_reads_nan_losses_and_the_table_says_na(
    tmp_path,
):
  row = _finetuned_row("runs/not_there", seed=1, ade=1.5, before_ade=1.25)
  (check,) = finetune_check.checks([row], workdir=str(tmp_path))
  assert math.isnan(check.loss_first) and math.isnan(check.loss_last)

  table = finetune_check.markdown([check])
  line = table.splitlines()[-1]
  assert "| 1 | 74 | 0.100 |" in line
  assert "1.250 → 1.500" in line and "+0.250" in line
  assert "n/a → n/a" in line
