"""The study's plan: `Part`s (one sweep's cells each) in running order.

Plain data, built by `configs/sweeps/study_plan.py`; `workflows/study.py`
runs them.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import ml_collections


@dataclasses.dataclass(frozen=True)
class Step:
  """Some cells of one sweep: `cells` of the locked `sweep_config`, every seed."""

  sweep_config: ml_collections.ConfigDict
  cells: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Part:
  """Steps run together in one scratch workdir / results folder `name`.

  Attributes:
    name: the folder under the scratch workdir and under results/ (sweeps
      that share trained models, like the quality and fine-tune grids, share
      a name).
    steps: run in order; a fine-tuned cell sits in the same part as its base
      cell, because trained models are not published and a later sitting
      would have to train the base again.
  """

  name: str
  steps: tuple[Step, ...]

  @property
  def label(self) -> str:
    return "; ".join(
        f"{s.sweep_config.sweep.name}: {', '.join(s.cells)}" for s in self.steps
    )


def parts_of(
    name: str,
    sweep_config: ml_collections.ConfigDict,
    cell_groups: Optional[Sequence[Sequence[str]]] = None,
) -> list[Part]:
  """One part per group of cells of one sweep (default: one part per cell)."""
  if cell_groups is None:
    cell_groups = [[c["name"]] for c in sweep_config.sweep.cells]
  return [
      Part(name, (Step(sweep_config, tuple(group)),)) for group in cell_groups
  ]
