"""Closed-loop survival: the share of scenes still driving against simulated time.

A closed-loop count (completed, off reference, collisions) says how scenes
ended, not when; a planner that leaves the road after 1 s and one that leaves
it after 20 s count the same. The survival curve keeps the time: at each
simulated step, the share of scenes still driving and the share stopped by
each reason ("end": reached the scene's last frame or step budget;
"passive_rear": a log-replayed agent ran into a slower ego from behind, which
the planner could not prevent, so it counts as reached; "collision";
"off_reference"), which add up to 1.

Stops are read from a sweep row's per-scene closed-loop counts
(`closed_loop.per_scene_counts`: a scene's stop step is its simulated steps,
its reason a collision or an off-reference event, else its end); a row with a
per-scene "stop_reason" list uses it instead, and a "passive_rear" flag list
turns its collisions into passive-rear stops. One simulated step is one frame.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from avplan_jax.data import structs

REASONS = ("end", "passive_rear", "off_reference", "collision")
# Stops that count as a scene reached (the study issue's completion rule).
REACHED_REASONS = ("end", "passive_rear")
# l5kit's closed-loop notebook simulates 5 s: log-replayed agents are
# trustworthy only for the first seconds of a scene.
SHORT_HORIZON_S = 5.0


class Stop(NamedTuple):
  """How one scene's rollout stopped."""

  step: int  # simulated steps when it stopped
  reason: str  # one of REASONS


class SurvivalCurve(NamedTuple):
  """Shares of scenes per simulated step t = 0 .. T-1 (each (T,)).

  Attributes:
    times_s: t / frame rate [s].
    driving: share of scenes that had not stopped by step t (stop step > t).
    stopped: {reason: share stopped by step t (stop step <= t) for it}.
    scenes: scenes pooled into the curve.
  """

  times_s: np.ndarray
  driving: np.ndarray
  stopped: dict[str, np.ndarray]
  scenes: int


def row_stops(row: dict, part: str = "closed_loop") -> list[Stop] | None:
  """The per-scene stops of one sweep row, or None without per-scene data.

  Args:
    row: a sweep result row (`results.read_rows`).
    part: the per-scene part ("closed_loop"; log replay in the study).

  Raises:
    ValueError: the per-scene lists differ in length (names the run).
  """
  counts = (row.get("per_scene") or {}).get(part)
  if not counts or "simulated_steps" not in counts:
    return None
  steps = [int(s) for s in counts["simulated_steps"]]
  if "stop_reason" in counts:
    reasons = [str(r) for r in counts["stop_reason"]]
  elif "collisions" in counts and "off_reference" in counts:
    reasons = [
        "collision" if c else ("off_reference" if o else "end")
        for c, o in zip(counts["collisions"], counts["off_reference"])
    ]
  else:
    return None
  if "passive_rear" in counts:
    reasons = [
        "passive_rear" if r == "collision" and passive else r
        for r, passive in zip(reasons, counts["passive_rear"])
    ]
  if len(reasons) != len(steps):
    raise ValueError(
        f"result row {row.get('run')!r}: per-scene {part} lists differ in "
        f"length ({len(steps)} steps, {len(reasons)} stop reasons)"
    )
  return [Stop(s, r) for s, r in zip(steps, reasons)]


def scene_length(rows: Sequence[dict], part: str = "closed_loop") -> int | None:
  """The most steps any scene of the rows could simulate (their per-scene
  "scene_steps"), or None where no row has them: the curve's natural span."""
  lengths = [
      int(max(counts["scene_steps"]))
      for row in rows
      if (counts := (row.get("per_scene") or {}).get(part))
      and counts.get("scene_steps")
  ]
  return max(lengths) if lengths else None


def survival_curve(
    stops: Sequence[Stop],
    num_steps: int | None = None,
    frame_rate_hz: float = structs.FRAME_RATE_HZ,
) -> SurvivalCurve:
  """The survival curve of some scenes (e.g. all seeds of one cell).

  Args:
    stops: (S,) per-scene stops; S >= 1.
    num_steps: T, steps of the curve (default: the latest stop + 1).
    frame_rate_hz: simulated steps per second.

  Raises:
    ValueError: no stops, or a reason outside `REASONS`.
  """
  if not stops:
    raise ValueError("survival_curve: no scenes")
  unknown = sorted({s.reason for s in stops} - set(REASONS))
  if unknown:
    raise ValueError(f"unknown stop reasons {unknown}; expected {REASONS}")
  step = np.array([s.step for s in stops], np.int64)
  reason = np.array([s.reason for s in stops])
  t = np.arange(int(step.max()) + 1 if num_steps is None else max(num_steps, 1))
  stopped_by = step[None, :] <= t[:, None]  # (T, S)
  return SurvivalCurve(
      times_s=t / frame_rate_hz,
      driving=1.0 - stopped_by.mean(axis=1),
      stopped={
          r: (stopped_by & (reason == r)[None, :]).mean(axis=1) for r in REASONS
      },
      scenes=len(stops),
  )


def not_failed_share(
    stops: Sequence[Stop],
    horizon_s: float | None = SHORT_HORIZON_S,
    frame_rate_hz: float = structs.FRAME_RATE_HZ,
) -> float:
  """Share of scenes not stopped by a collision or by leaving the reference
  within `horizon_s` (None: the whole scene); a scene that reached its end,
  or stopped at a passive rear collision, counts as not failed. NaN without
  scenes.

  Step k ends at k / frame rate seconds, so a failure at step 50 of a 10 Hz
  rollout is a failure within 5 s.
  """
  if not stops:
    return float("nan")
  limit = np.inf if horizon_s is None else horizon_s * frame_rate_hz
  failed = [
      s.reason not in REACHED_REASONS and s.step <= limit + 1e-9 for s in stops
  ]
  return 1.0 - float(np.mean(failed))
