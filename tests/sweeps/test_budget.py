"""Cutting a plan to a budget: whole priority groups, highest first, seeds kept."""

import pytest

from avplan_jax.sweeps import budget
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import plan
from configs.sweeps import cell, make_sweep

HOUR = 3600.0


def _group(name, cells=1, seeds=5, hours_per_run=1.0, folder=None):
  """Runs of `cells` cells x `seeds` seeds, each its own model of
  `hours_per_run` (nothing shared), in scratch workdir `folder`."""
  return (
      name,
      [
          budget.RunCost(
              folder=folder or name,
              row=f"{name}/{c}/{s}",
              pieces=((("trained", f"{name}/{c}/{s}"), hours_per_run * HOUR),),
          )
          for c in range(cells)
          for s in range(seeds)
      ],
  )


def _kept(choices):
  return [c.name for c in choices if c.kept]


def test_the_lowest_priority_groups_are_cut_first():
  groups = [_group("a"), _group("b"), _group("c")]  # 5 h each
  choices = budget.choose_groups(groups, 12 * HOUR)
  assert _kept(choices) == ["a", "b"]
  assert [c.seconds / HOUR for c in choices] == [5.0, 5.0, 5.0]
  assert [c.runs for c in choices] == [5, 5, 5]


def test_a_group_too_dear_is_cut_whole_and_a_cheaper_lower_one_fills_in():
  groups = [
      _group("a"),
      _group("dear", cells=4),
      _group("c", hours_per_run=0.2),
  ]
  choices = budget.choose_groups(groups, 8 * HOUR)
  # 'dear' (20 h) does not fit the 3 h left after 'a'; 'c' (1 h) does, and it
  # never displaces 'a'.
  assert _kept(choices) == ["a", "c"]


def test_seeds_are_never_split_to_fill_a_budget():
  # 5 seeds of 2 h: a 7 h budget would hold 3 of them, but a group is kept
  # with all its seeds or not at all.
  (choice,) = budget.choose_groups([_group("a", hours_per_run=2.0)], 7 * HOUR)
  assert not choice.kept and choice.runs == 5 and choice.seconds == 10 * HOUR


@pytest.mark.parametrize(
    "budget_hours, kept",
    [
        (100.0, ["a", "b", "c"]),  # fits all
        (15.0, ["a", "b", "c"]),  # exactly all
        (6.0, ["a"]),  # only the first
        (4.9, []),  # none
    ],
)
def test_budgets_that_fit_all_the_first_or_none(budget_hours, kept):
  groups = [_group("a"), _group("b"), _group("c")]
  assert _kept(budget.choose_groups(groups, budget_hours * HOUR)) == kept


def test_shared_work_is_paid_once_and_only_by_a_kept_group():
  def run(folder, row, model, world=None):
    return budget.RunCost(
        folder=folder,
        row=row,
        pieces=((("trained", model), 1 * HOUR),),
        worlds=(((world, 0.5 * HOUR),) if world else ()),
    )

  base = ("base", [run("grid", "r1", "m1", world="w0")])
  twin = ("twin", [run("grid", "r2", "m1", world="w0")])  # same folder, model
  other = ("other", [run("elsewhere", "r3", "m1", world="w0")])
  copy = ("copy", [run("elsewhere", "r1", "m1")])  # the same config: borrows
  choices = budget.choose_groups([base, twin, other, copy], 10 * HOUR)
  assert [c.seconds / HOUR for c in choices] == [1.5, 0.0, 1.0, 0.0]
  # A cut group pays for nothing: with a dear 'base' cut, 'twin' trains the
  # model and makes the world itself.
  dear = run("grid", "r0", "m0")
  base = ("base", [dear, *base[1]])
  choices = budget.choose_groups([base, twin], 2.0 * HOUR)
  assert _kept(choices) == ["twin"]
  assert [c.seconds / HOUR for c in choices] == [2.5, 1.5]


def test_run_cost_prices_a_run_as_the_cost_estimate_does():
  sweep = make_sweep(
      "quickstart", "toy", [cell("ft", finetune__enabled=True)], seeds=(0,)
  )
  (run,) = plan.expand(sweep)
  priced = budget.run_cost("toy", run)
  work = cost.count_work([run])
  expected = cost.estimate(work, run.config).seconds
  assert work.finetune_steps > 0
  assert sum(s for _, s in priced.pieces) == pytest.approx(expected)
  # Base training, fine-tuning, and two evaluations (base and fine-tuned).
  assert sorted(kind for (kind, _), _ in priced.pieces) == [
      "evaluated",
      "evaluated",
      "finetuned",
      "trained",
  ]
  hours = run.config.data.train_hours + run.config.data.val_hours
  assert sum(s for _, s in priced.worlds) == pytest.approx(
      cost.generation_seconds(hours)
  )
  # A given step rate prices the training pieces only.
  slower = budget.run_cost("toy", run, train_step_s=10.0)
  steps = work.train_steps + work.finetune_steps
  assert sum(s for _, s in slower.pieces) == pytest.approx(
      expected + steps * (10.0 - cost.MEASURED_RATES[0].train_step_s)
  )
