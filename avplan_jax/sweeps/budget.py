"""Which priority groups of a plan fit a time budget: whole groups, highest first.

A plan too dear for its budget is cut by whole groups of cells, never by seeds
(a contrast with fewer seeds than planned would carry a weaker verdict than
its report claims). The groups come in priority order; `choose_groups` walks
them highest first and keeps a group if its runs fit what is left of the
budget, else cuts it whole and goes on: a lower group never displaces a
higher one, but it may use time a dearer higher group could not.

A group's cost is what it adds to the groups kept before it (`RunCost`): a
model trained in a scratch workdir serves every run of that workdir, a run
of exactly another kept run's config borrows that row, and a synthetic world
is generated once for all.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Optional, Sequence

from avplan_jax.sweeps import cost
from avplan_jax.sweeps import plan


@dataclasses.dataclass(frozen=True)
class RunCost:
  """What one run needs, priced, with the keys that let runs share it.

  Attributes:
    folder: its scratch workdir (models and evaluations are shared within it).
    row: its config hash (a run of the same hash borrows the row: free).
    pieces: ((kind, key), seconds) of its training, fine-tuning and
      evaluations, shared by runs of one folder with the same kind and key.
    worlds: (world key, seconds) of the synthetic worlds it needs generated,
      shared by every run.
  """

  folder: str
  row: str
  pieces: tuple[tuple[tuple[str, object], float], ...]
  worlds: tuple[tuple[object, float], ...] = ()


@dataclasses.dataclass
class Spent:
  """What the runs counted so far have paid for (`seconds_of` adds to it)."""

  rows: set = dataclasses.field(default_factory=set)
  pieces: set = dataclasses.field(default_factory=set)  # (folder, kind, key)
  worlds: set = dataclasses.field(default_factory=set)

  def copy(self) -> "Spent":
    return Spent(set(self.rows), set(self.pieces), set(self.worlds))


def seconds_of(runs: Iterable[RunCost], spent: Optional[Spent] = None) -> float:
  """Seconds `runs` add to what `spent` already paid for; records them in
  `spent` (None: counts from nothing)."""
  spent = Spent() if spent is None else spent
  seconds = 0.0
  for run in runs:
    if run.row in spent.rows:
      continue
    spent.rows.add(run.row)
    for (kind, key), piece_s in run.pieces:
      if (run.folder, kind, key) not in spent.pieces:
        spent.pieces.add((run.folder, kind, key))
        seconds += piece_s
    for world, world_s in run.worlds:
      if world not in spent.worlds:
        spent.worlds.add(world)
        seconds += world_s
  return seconds


@dataclasses.dataclass(frozen=True)
class GroupChoice:
  """One priority group's outcome: its runs, what it adds to the groups kept
  before it (seconds), and whether it is kept."""

  name: str
  runs: int
  seconds: float
  kept: bool


def choose_groups(
    groups: Sequence[tuple[str, Sequence[RunCost]]], budget_seconds: float
) -> list[GroupChoice]:
  """Each group of `groups` (highest priority first) kept whole or cut whole.

  A group is kept when its seconds (added to the groups kept before it) fit
  in what is left of `budget_seconds`; a cut group costs nothing, so a later,
  cheaper group may still be kept.
  """
  spent = Spent()
  left = float(budget_seconds)
  choices = []
  for name, runs in groups:
    trial = spent.copy()
    seconds = seconds_of(runs, trial)
    kept = seconds <= left
    if kept:
      spent, left = trial, left - seconds
    choices.append(GroupChoice(name, len(runs), seconds, kept))
  return choices


def run_cost(
    folder: str, run: plan.Run, train_step_s: Optional[float] = None
) -> RunCost:
  """`run` in scratch workdir `folder`, priced by `sweeps/cost.py` (train
  steps at `train_step_s` if given, else its measured rate)."""

  def priced(item: cost.WorkItem) -> float:
    steps = item.amount if item.kind != "evaluated" else 0.0
    forwards = item.amount if item.kind == "evaluated" else 0.0
    return cost.estimate(
        cost.Work(train_steps=steps, forwards=forwards),
        run.config,
        train_step_s,
    ).seconds

  return RunCost(
      folder=folder,
      row=run.config_hash,
      pieces=tuple(
          ((item.kind, item.key), priced(item))
          for item in cost.work_items(run.config)
      ),
      worlds=tuple(
          (item.key, cost.generation_seconds(item.amount))
          for item in cost.world_items(run.config)
      ),
  )
