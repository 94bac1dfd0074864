"""Issues 14 and 32's performance goals, checked where benchmarks measure them.

Each benchmark that measures one of the issue's figures ends with a line
`goal_line` writes: the figure, its goal, and whether this run meets it.
Goals are held here and printed by benchmarks, never asserted by tests: a
timed assertion fails on a loaded machine and passes on a fast one.
"""

from __future__ import annotations

from typing import NamedTuple


class Goal(NamedTuple):
  """A performance goal: `figure` should be at least (or most) `target`."""

  figure: str
  target: float
  unit: str
  at_least: bool = True
  # The issue whose target this is: issue 32 restated issue 14's goals and
  # added its own, so every target here is now issue 32's.
  issue: int = 32

  def met(self, value: float) -> bool:
    return value >= self.target if self.at_least else value <= self.target


# Against l5kit 1.5's BoxRasterizer on the real L5 scene (one pinned core).
L5_BOXES_SPEEDUP = Goal("real-L5 boxes raster vs l5kit", 5.0, "x")
# At each preset bench_train_step times (issue 32: cpu, cpu_study and study).
PIPELINE_SHARE = Goal("pipeline share of the train step", 10.0, "%", False)
# 10x the 1.0-1.6 k samples/s measured when the issue was filed, on this
# machine (machine dependent: compare runs of one machine only).
PERTURBATION_RATE = Goal("perturbation (p = 1), batch 64", 16_000.0, "/s")
# Issue 32: evaluation at the simulation limit. Simulated steps/s against the
# rate of what every step must do, rasterizing plus the planner's forward pass,
# on the same batch (the simulation's own bookkeeping <= 20 %; issue 14 had it
# against the forward pass alone).
CLOSED_LOOP_SHARE = Goal("closed loop vs rasterize + forward", 80.0, "%")
# Masked predictions/s of `influence.agent_influence` against rasterize +
# forward on a batch of as many samples (B * (N + 1)).
INFLUENCE_SHARE = Goal("influence vs rasterize + forward", 80.0, "%")
# The paper's whole raster (history 0, exact-coverage map, uint8) per second
# of CPU time (bench_rasterize --map-coverage --dtype uint8).
WHOLE_RASTER_RATE = Goal("whole raster per core", 1_000.0, "/s")
# Hours of driving generated per wall-clock minute (issue 32: a 2 h set with
# per-run worlds, whole command; bench_synthetic --whole_command).
SYNTHETIC_RATE = Goal("synthetic generation", 10.0, "h/min")
# Issue 32: the study preset's evaluation of one cell (open loop and both
# closed-loop modes) against the same evaluation at commit dfffc65
# (bench_evaluation).
STUDY_EVALUATION_SHARE = Goal(
    "study-preset evaluation of a cell vs dfffc65", 50.0, "%", False
)


def _number(value: float) -> str:
  return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def goal_line(goal: Goal, value: float, detail: str = "") -> str:
  """One printable line: figure, value, goal and verdict (and `detail`)."""
  sign = ">=" if goal.at_least else "<="
  verdict = "met" if goal.met(value) else "NOT met"
  line = (
      f"issue {goal.issue} goal, {goal.figure}: {_number(value)} {goal.unit} "
      f"(goal {sign} {_number(goal.target)} {goal.unit}): {verdict}"
  )
  return f"{line}; {detail}" if detail else line
