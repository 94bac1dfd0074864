"""A plan's priority groups priced and cut to a time budget, and its table.

The plan (e.g. `configs/sweeps/second_edition.groups`) gives its parts in
priority groups; each run is priced by `sweeps/cost.py` in its part's scratch
workdir (`sweeps/budget.run_cost`), and `sweeps/budget.choose_groups` keeps
whole groups, highest first, while the budget lasts.
"""

from __future__ import annotations

from typing import Optional, Sequence

from avplan_jax.sweeps import budget
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import parts as parts_lib
from avplan_jax.workflows import study

Groups = Sequence[tuple[str, Sequence[parts_lib.Part]]]


def priced_groups(
    groups: Groups, train_step_s: Optional[float] = None
) -> list[tuple[str, list[budget.RunCost]]]:
  """[(group name, `RunCost` of each of its runs)], in the groups' order."""
  return [
      (
          name,
          [
              budget.run_cost(part.name, run, train_step_s)
              for part in group
              for run in study.part_runs(part)
          ],
      )
      for name, group in groups
  ]


def kept_parts(
    groups: Groups, choices: Sequence[budget.GroupChoice]
) -> list[parts_lib.Part]:
  """The parts of the kept groups, in the plan's order."""
  kept = {c.name for c in choices if c.kept}
  return [part for name, group in groups if name in kept for part in group]


def budget_table(
    groups: Groups,
    choices: Sequence[budget.GroupChoice],
    budget_seconds: float,
) -> str:
  """Markdown table: per priority group its cells, runs, estimated hours
  (what it adds to the groups kept above it) and kept / cut; then totals."""
  cells = {
      name: sum(len(step.cells) for part in group for step in part.steps)
      for name, group in groups
  }
  lines = [
      "| priority | group | cells | runs | est. hours | kept |",
      "|---|---|---|---|---|---|",
  ]
  for rank, choice in enumerate(choices, 1):
    lines.append(
        f"| {rank} | {choice.name} | {cells[choice.name]} | {choice.runs} "
        f"| {choice.seconds / 3600:.1f} | {'kept' if choice.kept else 'CUT'} |"
    )
  kept = [c for c in choices if c.kept]
  cut = [c for c in choices if not c.kept]
  spent = sum(c.seconds for c in kept)
  lines.append(
      f"| | **total kept** | {sum(cells[c.name] for c in kept)} "
      f"| {sum(c.runs for c in kept)} | {spent / 3600:.1f} | of "
      f"{budget_seconds / 3600:g} h |"
  )
  lines.append("")
  lines.append(
      "cut: "
      + (", ".join(c.name for c in cut) if cut else "nothing")
      + f"; {cost.describe_seconds(max(budget_seconds - spent, 0.0))} of the "
      "budget left"
  )
  return "\n".join(lines)
