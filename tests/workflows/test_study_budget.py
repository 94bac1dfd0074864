"""A plan's priority groups priced, cut to a budget, and the table that says so."""

from avplan_jax.sweeps import budget
from avplan_jax.sweeps import parts
from avplan_jax.workflows import study_budget
from configs.sweeps import cell, make_sweep


def _groups():
  sweep = make_sweep(
      "quickstart",
      "toy",
      [
          cell(c, degrade__range_m=r)
          for c, r in (("a", 20.0), ("b", 40.0), ("c", 60.0))
      ],
      seeds=(0, 1),
  )
  return [
      ("first", [parts.Part("toy", (parts.Step(sweep, ("a", "b")),))]),
      ("second", [parts.Part("toy", (parts.Step(sweep, ("c",)),))]),
  ]


def test_the_table_names_each_group_its_runs_hours_and_what_was_cut():
  groups = _groups()
  priced = study_budget.priced_groups(groups)
  assert [len(runs) for _, runs in priced] == [4, 2]
  first_s = budget.seconds_of(priced[0][1])
  # A budget that holds the first group only.
  choices = budget.choose_groups(priced, first_s * 1.2)
  assert [c.kept for c in choices] == [True, False]
  table = study_budget.budget_table(groups, choices, first_s * 1.2)
  lines = table.splitlines()
  assert lines[2].startswith("| 1 | first | 2 | 4 |") and "| kept |" in lines[2]
  assert lines[3].startswith("| 2 | second | 1 | 2 |") and "| CUT |" in lines[3]
  assert "**total kept** | 2 | 4 |" in lines[4]
  assert lines[-1].startswith("cut: second;")
  assert study_budget.kept_parts(groups, choices) == groups[0][1]
