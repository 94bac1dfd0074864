"""The study's findings as fixed criteria over sweep results, and their verdicts.

Each finding of Chen et al. (ICRA 2021) that a sweep's rows can test is broken
into *checks*, written down here before any result was seen and the same for
every sweep and scale (the constants below are never tuned). A check is a
contrast between cells, sum_c w_c M_c (M_c: cell c's mean over seeds), that the
study says is positive, e.g. M(20 m) - M(40 m) for "20 -> 40 m improves"; lower
is better for every metric. Its 95 % interval (`intervals.contrast_interval`:
paired bootstrap over validation scenes, in quadrature with a Student-t term
over seeds) decides:

* "reproduced": the interval lies above zero (the study's direction);
* "contradicted": it lies below zero;
* "inconclusive": it holds zero, or the noise cannot be judged: a cell with fewer
  than `MIN_SEEDS` seeds (training noise unmeasured), or a rate check over
  cells that saw fewer than `MIN_RATE_EVENTS` events in total.

Untested checks, and how checks make a finding's verdict: `combine`. The
second edition (`CRITERIA_EDITION`, new criteria in `EDITION_2_CRITERIA`) adds
"not measurable at this scale" and MDEs; edition 1 gives the published verdicts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import measurability
from avplan_jax.sweeps import power
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.intervals import Interval, Term
from avplan_jax.sweeps.run_groups import AV_GRADE, Group, Perception, Setting
from avplan_jax.sweeps.run_groups import range_label

REPRODUCED = "reproduced"
CONTRADICTED = "contradicted"
INCONCLUSIVE = "inconclusive"
VERDICTS = (REPRODUCED, CONTRADICTED, INCONCLUSIVE)
# Edition 2 only: a closed-loop check when the AV-grade model itself mostly
# leaves the reference (`measurability.not_measurable_reason`).
NOT_MEASURABLE = "not measurable at this scale"

# Editions of the criteria. Edition 1 gave the published verdicts
# (results/FINDINGS.md) and stays the default of every finding function, so
# those verdicts are reproduced as they were; edition 2 is fixed in code before
# any second-edition row exists and adds only what `EDITION_2_CRITERIA` lists.
FIRST_EDITION = 1
CRITERIA_EDITION = 2

# --- Criteria constants: fixed before any result was seen, never tuned. ---
# Fewest seeds per cell for a verdict other than "inconclusive".
MIN_SEEDS = 2
# Fewest events (collisions, off-reference) summed over a rate check's cells: a
# bootstrap of a handful of events is not trusted.
MIN_RATE_EVENTS = 10
# Range: beyond 40 m the gains are small = the 20 -> 40 m gain exceeds this
# multiple of the 40 m -> farthest gain.
RANGE_FAR_FACTOR = 2.0
# Fine-tuning "closes most of the gap": the gap after is below this fraction of before.
FINETUNE_CLOSED_FRACTION = 0.5
# Geometric noise "barely matters": |its ADE change| is below this fraction of the
# range effect (ADE(20 m, 360 deg) - ADE(AV-grade)).
GEOMETRY_NEGLIGIBLE_FRACTION = 0.25
# 10x degraded + FT "approaches" 10x AV-grade: its gap to 10x AV-grade is below
# this fraction of the 1x -> 10x AV-grade gain.
QUANTITY_APPROACH_FRACTION = 0.5
# Influence: "most influential agents within 40 m" = a share above INFLUENCE_MAJORITY
# of the (very + slightly) influential agents in distance bins ending at <= 40 m.
INFLUENCE_NEAR_M = 40.0
INFLUENCE_MAJORITY = 0.5
# "A non-negligible share behind": at least this share in the back sector.
INFLUENCE_BEHIND_MIN_SHARE = 0.05

METRICS = (
    ("ade", "ADE [m]"),
    ("collision_rate", "collision rate [per scene step]"),
)

CRITERIA = {
    "range": (
        "Grid cells (IoU 1, no rotation noise, no fine-tuning, the grid's training "
        "hours), M(r) = mean over the FoVs present at every range used; far = full "
        "range, else 60 m. Checks, per metric: (a) M(20 m) - M(40 m) > 0; (b) "
        f"(M(20 m) - M(40 m)) - {RANGE_FAR_FACTOR:g} x (M(40 m) - M(far)) > 0. "
        "Needs 20 m, 40 m and 60 m or full at a shared FoV."
    ),
    "fov": (
        "Grid cells, M(f) = mean over the ranges present at every FoV. Checks, per "
        "metric: (a) gain = M(70°) - M(130°) > 0; (b) gain - (M(130°) - M(270°)) > "
        "0; (c) gain - (M(270°) - M(360°)) > 0; (d) behind = M(270°) - M(360°) > 0. "
        "Needs all four FoVs at a shared range."
    ),
    "geometry": (
        "Full range and FoV, no fine-tuning, ADE. geo = ADE(lowest IoU with the "
        "highest rotation noise) - ADE(AV-grade); R = ADE(20 m, 360°) - "
        "ADE(AV-grade), same training hours. Checks: (a) R > 0; (b) "
        f"{GEOMETRY_NEGLIGIBLE_FRACTION:g} R - geo > 0 and (c) "
        f"{GEOMETRY_NEGLIGIBLE_FRACTION:g} R + geo > 0, i.e. |geo| < "
        f"{GEOMETRY_NEGLIGIBLE_FRACTION:g} R."
    ),
    "finetune": (
        "Per degraded setting with fine-tuning: before = its model before "
        "fine-tuning, after = fine-tuned, ref = AV-grade at the same hours without "
        "fine-tuning; gaps averaged over the settings. Checks, per metric: (a) gap "
        f"before = mean(before - ref) > 0; (b) {FINETUNE_CLOSED_FRACTION:g} x gap "
        "before - mean(after - ref) > 0."
    ),
    "quantity": (
        "Cells found by config: 1x = AV-grade without fine-tuning; 10x = ten times "
        "its training hours. Checks, per metric and degraded setting: (a) M(1x "
        "AV-grade) - M(10x degraded) > 0; where it was fine-tuned, (b) M(1x "
        "AV-grade) - M(10x AV-grade) > 0 and (c) "
        f"{QUANTITY_APPROACH_FRACTION:g} x (M(1x AV-grade) - M(10x AV-grade)) - "
        "(M(10x degraded + FT) - M(10x AV-grade)) > 0 (untested without a 10x "
        "AV-grade cell)."
    ),
    "influence": (
        "Influential = very + slightly influential agents, counts summed over "
        "seeds; Wilson intervals on proportions, Newcombe's on differences of "
        "two, each widened in quadrature by a Student-t term over the per-seed "
        "proportions (training noise; the agents of one scene are counted as "
        "independent). AV-grade model: (a) share of influential agents within "
        f"{INFLUENCE_NEAR_M:g} m (bins ending at <= {INFLUENCE_NEAR_M:g} m) - "
        f"{INFLUENCE_MAJORITY:g} > 0; (b) front / (front + side) - 0.5 > 0 and (c) "
        "front / (front + back) - 0.5 > 0 among influential agents; (d) back "
        f"share - {INFLUENCE_BEHIND_MIN_SHARE:g} > 0. Each range-limited model: "
        "proportion of influential agents beyond its range, AV-grade minus the "
        "model's, > 0; each FoV-limited model: the same for bearing bins wholly "
        "outside its FoV. A range-limited and a FoV-limited model must both have "
        "run (else untested)."
    ),
}
EDITION_2_CRITERIA = {
    "not_measurable": (
        "Every closed-loop (event-rate) check that runs reads "
        f'"{NOT_MEASURABLE}", whatever its interval, when more than '
        f"{100 * measurability.MAX_OFF_REFERENCE_SHARE:g} % of the AV-grade "
        "cell's scenes (pooled over its seeds, at the finding's training "
        "hours) end off the reference: the rates then measure the few steps "
        "before the drift, not the planner."
    ),
    "mde": (
        "An inconclusive check with a bounded interval over >= 2 seeds states "
        "its minimum detectable effect (two-sided, 95 %, "
        f"{100 * power.POWER:g} % power, from the interval's half-width: "
        "`power.mde_from_half_width`): no effect larger than it."
    ),
    "combine": (
        "A finding whose checks are all not measurable is not measurable; "
        "otherwise a not-measurable check counts as inconclusive."
    ),
}
# Analyses edition 2's reports show beside a check without entering its
# verdict. Each was added after some of the edition's rows had been seen, so
# it cannot be a criterion of the edition; the date and what was seen say so.
SUPPLEMENTARY = {
    "paired_by_seed": (
        "Supplementary, not a criterion (added on 2026-12-25, after 15 rows "
        "of the second-edition study, 3 range cells at 360°, had been seen; "
        "the verdicts stay as the criteria above make them): each contrast "
        "check also gives its interval "
        "with the seeds paired. The cells of a seed share its training world, "
        "initialisation, data order and draws, so the seed part is the "
        "Student-t interval of the per-seed contrasts (n - 1 degrees of "
        "freedom) instead of treating the cells as independent trainings; "
        "the scene part is the same paired bootstrap. Its detectable effect "
        "is from its half-width, as above. Shown only where every cell of "
        "the check has the same seeds."
    ),
}
COMBINE_RULE = (
    "A check is reproduced if its 95 % interval lies above 0, contradicted if "
    "below, inconclusive if it holds 0, if a cell has fewer than "
    f"{MIN_SEEDS} seeds, or if a rate check's cells saw fewer than "
    f"{MIN_RATE_EVENTS} events. Combining checks (and metrics): any contradicted "
    "-> contradicted; else any inconclusive or untested -> inconclusive; else "
    "reproduced. A finding with no check that can run is not testable."
)


@dataclasses.dataclass
class Check:
  """One signed contrast of a finding and its verdict (None = untested)."""

  name: str
  interval: Interval | None
  verdict: str | None
  reason: str = ""
  metric: str = ""  # the contrast's metric ("" for shares)
  terms: tuple = ()  # the contrast's `Term`s (() for shares)
  # Edition 2's supplementary interval, seeds paired (`SUPPLEMENTARY`); it
  # does not enter the verdict.
  paired: Interval | None = None

  def line(self) -> str:
    if self.verdict is None:
      return f"{self.name}: untested ({self.reason})"
    reason = f" ({self.reason})" if self.reason else ""
    return (
        f"{self.name} = {fmt_interval(self.interval)} → {self.verdict}{reason}"
        + self._paired_part()
    )

  def _paired_part(self) -> str:
    if self.paired is None:
      return ""
    where = {1: "above 0", -1: "below 0", 0: "holds 0"}[self.paired.sign()]
    mde = power.mde_from_half_width(self.paired.half_width, self.paired.seeds)
    unit = UNITS.get(self.metric, "")
    return (
        f"; paired by seed (supplementary): {fmt_interval(self.paired)}, "
        f"{where}, no effect larger than {fmt(mde)}{unit}"
    )


@dataclasses.dataclass
class Finding:
  """One finding of the study and what these rows say about it.

  Attributes:
    key: "range", "fov", "geometry", "finetune", "quantity" or "influence".
    title: short heading.
    claim: what the study found.
    verdict: one of `VERDICTS`, or None if the rows cannot test it.
    lines: the measured numbers and checks (markdown, one bullet each).
    table: an optional markdown table of per-setting numbers.
    checks: every check, in order.
    edition: the criteria edition its checks were judged by.
  """

  key: str
  title: str
  claim: str
  verdict: str | None
  lines: list[str]
  table: str = ""
  checks: list[Check] = dataclasses.field(default_factory=list)
  edition: int = FIRST_EDITION

  def section(self, number: int, level: str, claim: bool) -> list[str]:
    """Markdown lines of the finding as report section `number` under a
    `level` heading ("##", "###"), with the study's claim if `claim`."""
    out = [
        f"{level} {number}. {self.title}: {self.verdict or 'not testable'}",
        "",
    ]
    if claim:
      out += [f"Study: {self.claim}", ""]
    out += [f"- {line}" for line in self.lines]
    out.append("")
    if self.table:
      out += [self.table, ""]
    return out


CLAIMS = {
    "range": (
        "Range",
        "Performance improves significantly from 20 m to 40 m; "
        "beyond 40 m the gains are small.",
    ),
    "fov": (
        "Field of view",
        "70° -> 130° improves significantly; wider FoVs give "
        "smaller gains, with some value behind (360° vs 270° noticeable).",
    ),
    "geometry": (
        "Geometric noise",
        "Positional (IoU 0.1) and rotational (30°) "
        "noise barely matter (~1 cm ADE), negligible next to range.",
    ),
    "finetune": (
        "Fine-tuning",
        "Fine-tuning on a small AV-grade set closes most "
        "of the domain gap to training on AV-grade data.",
    ),
    "quantity": (
        "Quantity vs quality",
        "10x lower-quality data beats 1x AV-grade; "
        "with fine-tuning it approaches 10x AV-grade.",
    ),
    "influence": (
        "Agent influence",
        "Most influential agents lie within 40 m and "
        "in front of the ego, with a non-negligible share behind; the 20 m "
        "model is less influenced by far agents, the 270° model by agents "
        "behind.",
    ),
}


def fmt(value: float) -> str:
  """4 significant digits, "n/a" for NaN / None."""
  if value is None or not math.isfinite(value):
    return "n/a"
  return f"{(value if value != 0 else 0.0):.4g}"


def fmt_interval(interval: Interval | None) -> str:
  """ "e [low, high] (k seeds)"; "1 seed" where training noise is unmeasured,
  "no interval" where nothing is, the event count of rates, "n/a" if no value.
  """
  if interval is None or not math.isfinite(interval.estimate):
    return "n/a"
  seeds = f"{interval.seeds} seed{'s' if interval.seeds != 1 else ''}"
  notes = [seeds]
  if interval.events >= 0:
    notes.append(f"{interval.events} events")
  elif interval.bounded and not interval.scenes:
    notes.append("no per-scene data")
  if not interval.bounded:
    return f"{fmt(interval.estimate)} ({', '.join(notes)}, no interval)"
  return (
      f"{fmt(interval.estimate)} [{fmt(interval.low)}, {fmt(interval.high)}] "
      f"({', '.join(notes)})"
  )


def combine(verdicts: Sequence[str | None]) -> str | None:
  """`COMBINE_RULE` over check verdicts; None entries are untested checks.

  A check the rows cannot run (a missing cell, no agent in a bin) is *untested*
  and makes the finding "inconclusive", never drops out silently; a finding none
  of whose checks can run is not testable (verdict None, with what it needs).
  Checks combine by `COMBINE_RULE`; findings stated for both metrics (ADE and
  collision rate) check both.
  """
  if not verdicts or all(v is None for v in verdicts):
    return None
  if CONTRADICTED in verdicts:
    return CONTRADICTED
  if all(v == REPRODUCED for v in verdicts):
    return REPRODUCED
  if all(v == NOT_MEASURABLE for v in verdicts):  # edition 2 only
    return NOT_MEASURABLE
  return INCONCLUSIVE


def judge(
    interval: Interval,
    metric: str | None = None,
    terms: Sequence[Term] = (),
    min_seeds: int = MIN_SEEDS,
) -> tuple[str | None, str]:
  """(verdict, reason) of a check whose contrast the study says is > 0."""
  if interval is None or not math.isfinite(interval.estimate):
    return None, "no value"
  if interval.seeds < min_seeds:
    return INCONCLUSIVE, (
        f"{interval.seeds} seed: training noise unmeasured, "
        f"needs {min_seeds}"
    )
  if metric is not None and intervals.is_rate(metric):
    events = intervals.events_of(terms, metric)
    if events < MIN_RATE_EVENTS:
      return INCONCLUSIVE, f"{events} events, needs {MIN_RATE_EVENTS}"
  sign = interval.sign()
  if sign > 0:
    return REPRODUCED, ""
  if sign < 0:
    return CONTRADICTED, ""
  return INCONCLUSIVE, "interval holds 0" if interval.bounded else "no interval"


def contrast_check(name: str, terms: Sequence[Term], metric: str) -> Check:
  """A check of sum_c w_c M_c > 0 over the given cells."""
  interval = intervals.contrast_interval(terms, metric)
  verdict, reason = judge(interval, metric, terms)
  return Check(name, interval, verdict, reason, metric, tuple(terms))


def untested(name: str, reason: str) -> Check:
  return Check(name, None, None, reason)


def _terms(weights: dict, cells: dict) -> list[Term]:
  """Terms from {key: weight} and {key: [Term(1, ...), ...]} (scaled)."""
  return [
      t._replace(weight=t.weight * w)
      for key, w in weights.items()
      for t in cells[key]
  ]


def group_term(group: Group, weight: float = 1.0, base: bool = False) -> Term:
  """A group as a contrast term; `base`: its model before fine-tuning."""
  return Term(weight, group.rows, base and group.setting.finetune)


UNITS = {"ade": " m", "fde": " m"}


def mde_of(check: Check) -> float:
  """The check's minimum detectable effect from its interval (NaN if none)."""
  interval = check.interval
  if interval is None or not interval.bounded:
    return math.nan
  return power.mde_from_half_width(interval.half_width, interval.seeds)


def second_edition(check: Check, av_rows: Sequence[dict]) -> Check:
  """`check` as edition 2 judges it (`EDITION_2_CRITERIA`).

  A closed-loop check that runs (any verdict) becomes `NOT_MEASURABLE` when
  the AV-grade cell (`av_rows`, one row per seed) mostly ends off the
  reference; an inconclusive check that stays so gets its MDE in the reason
  ("no effect larger than X m"). Other checks are as edition 1 judges them.
  """
  if check.verdict is None:
    return check
  if check.metric and intervals.is_rate(check.metric):
    reason = measurability.not_measurable_reason(av_rows)
    if reason is not None:
      return dataclasses.replace(check, verdict=NOT_MEASURABLE, reason=reason)
  check = dataclasses.replace(check, paired=paired_interval(check))
  if check.verdict != INCONCLUSIVE:
    return check
  mde = mde_of(check)
  if not math.isfinite(mde):
    return check
  unit = UNITS.get(check.metric, "")
  return dataclasses.replace(
      check, reason=f"{check.reason}; no effect larger than {fmt(mde)}{unit}"
  )


def paired_interval(check: Check) -> Interval | None:
  """The check's contrast with its seeds paired (`SUPPLEMENTARY`), or None
  where its cells do not share their seeds or it has no bounded interval."""
  if not check.terms:
    return None
  interval = intervals.contrast_interval(
      check.terms, check.metric, pair_seeds=True
  )
  if not interval.paired_seeds or not interval.bounded:
    return None
  return interval


def check_edition(edition: int) -> int:
  """`edition` if it is a known edition of the criteria, else ValueError."""
  if edition not in (FIRST_EDITION, CRITERIA_EDITION):
    raise ValueError(
        f"criteria edition {edition!r}: known {FIRST_EDITION} and "
        f"{CRITERIA_EDITION}"
    )
  return edition


def edition_checks(
    checks: Sequence[Check], av_rows: Sequence[dict], edition: int
) -> list[Check]:
  """The checks under criteria `edition` (edition 1: as they are)."""
  check_edition(edition)
  if edition == FIRST_EDITION:
    return list(checks)
  return [second_edition(c, av_rows) for c in checks]


# The row field naming the criteria edition of the sweep that made the row
# (`sweep.criteria_edition`); rows made before editions existed lack it and
# are edition 1's.
ROW_EDITION_FIELD = "criteria_edition"


def rows_edition(rows: Sequence[dict]) -> int:
  """The criteria edition rows are judged by: the newest their rows name
  (`ROW_EDITION_FIELD`, absent = `FIRST_EDITION`); edition 1 with no row."""
  return max(
      (int(r.get(ROW_EDITION_FIELD, FIRST_EDITION)) for r in rows),
      default=FIRST_EDITION,
  )


def criteria_note(edition: int) -> str:
  """What a report says of where its criteria come from, under `edition`.

  Edition 1's own criteria were fixed before any result was seen; the
  second edition's new ones (`EDITION_2_CRITERIA`) were fixed after the
  first edition's results were seen, before any second-edition row existed,
  so the claim is not made for them.
  """
  if edition == FIRST_EDITION:
    return (
        "Fixed in `avplan_jax/sweeps/findings.py` before any result was seen; "
        "the same for every sweep and scale. Lower is better for every metric."
    )
  return (
      f"Criteria edition {edition} (the rows' `{ROW_EDITION_FIELD}`), fixed "
      "in `avplan_jax/sweeps/findings.py`. The first edition's criteria (the "
      "items up to the combining rule) were fixed before any result was "
      f"seen; those marked *new in edition {CRITERIA_EDITION}* were added "
      "after the first edition's results had been seen and fixed before any "
      'second-edition row existed, so "fixed before any result was seen" '
      "does not hold for them. The same for every sweep and scale. Lower is "
      "better for every metric."
  )


def criteria_items(edition: int) -> list[str]:
  """The verdict criteria of `edition`, one markdown item each: edition 1's
  (`CRITERIA`, `COMBINE_RULE`), then those new in edition 2."""
  items = [f"**{CLAIMS[key][0]}.** {text}" for key, text in CRITERIA.items()]
  items.append(COMBINE_RULE)
  if edition != FIRST_EDITION:
    items += [
        f"*New in edition {CRITERIA_EDITION}:* {text}"
        for text in EDITION_2_CRITERIA.values()
    ]
    items += list(SUPPLEMENTARY.values())
  return items


def av_rows_at(groups: dict[Setting, Group], hours: float) -> tuple:
  """Rows of the AV-grade cell without fine-tuning at `hours` (() if none)."""
  group = run_groups.find_group(groups, hours, AV_GRADE, False)
  return group.rows if group is not None else ()


def _finding(
    key: str,
    lines: list[str],
    checks: list[Check],
    table: str = "",
    edition: int = FIRST_EDITION,
    av_rows: Sequence[dict] = (),
):
  title, claim = CLAIMS[key]
  checks = edition_checks(checks, av_rows, edition)
  lines = lines + [c.line() for c in checks]
  return Finding(
      key,
      title,
      claim,
      combine([c.verdict for c in checks]),
      lines,
      table,
      checks,
      edition,
  )


def _not_testable(key: str, lines: list[str]) -> Finding:
  title, claim = CLAIMS[key]
  return Finding(key, title, claim, None, lines)


# ---- Range and field of view ----------------------------------------------------


def grid_profile(
    slots: dict[tuple[float, float], Group],
    axis: int,
    required: Sequence[float],
    optional: Sequence[float] = (),
):
  """Terms of the means along one grid axis, averaged over the other axis.

  Args:
    slots: {(range_m, fov_deg): Group} from `run_groups.grid_groups`.
    axis: 0 = along range (average over FoVs), 1 = along FoV.
    required: values along `axis` that must all be present.
    optional: further values used where present at every shared value.

  Returns:
    ({value: [Term(1 / n_across, cell rows), ...]}, values across used), or None
    if no value across has every required one.
  """

  def slot(value, across):
    return (value, across) if axis == 0 else (across, value)

  across_all = sorted({key[1 - axis] for key in slots})
  across = [c for c in across_all if all(slot(v, c) in slots for v in required)]
  if not across:
    return None
  used = sorted(
      set(required)
      | {v for v in optional if all(slot(v, c) in slots for c in across)}
  )
  cells = {
      v: [group_term(slots[slot(v, c)], 1.0 / len(across)) for c in across]
      for v in used
  }
  return cells, across


def _profile_line(
    label: str, cells: dict, names: dict, metric: str, over: str
) -> str:
  values = ", ".join(
      f"{names[v]} {fmt_interval(intervals.level_interval(cells[v], metric))}"
      for v in cells
  )
  return f"{label}, {over}: {values}."


def _range_metric(
    slots, metric: str, label: str
) -> tuple[list[str], list[Check]]:
  profile = grid_profile(slots, 0, (20.0, 40.0), (60.0, math.inf))
  if profile is None or len(profile[0]) < 3:
    return [
        f"{label}: no values at 20 m, 40 m and 60 m or full for a shared FoV"
    ], [
        untested(f"{label} (a) 20→40 m gain", "missing grid cells"),
        untested(
            f"{label} (b) 20→40 m gain vs beyond 40 m", "missing grid cells"
        ),
    ]
  cells, fovs = profile
  far = math.inf if math.inf in cells else 60.0
  names = {r: range_label(r) for r in cells}
  line = _profile_line(
      label,
      cells,
      names,
      metric,
      "mean over FoV " + ", ".join(f"{f:g}°" for f in fovs),
  )
  gain = _terms({20.0: 1.0, 40.0: -1.0}, cells)
  beyond = gain + _terms(
      {40.0: -RANGE_FAR_FACTOR, far: RANGE_FAR_FACTOR}, cells
  )
  return [line], [
      contrast_check(f"{label} (a) gain 20→40 m", gain, metric),
      contrast_check(
          f"{label} (b) gain 20→40 m - {RANGE_FAR_FACTOR:g} × gain "
          f"40 m→{range_label(far)}",
          beyond,
          metric,
      ),
  ]


def _fov_metric(
    slots, metric: str, label: str
) -> tuple[list[str], list[Check]]:
  profile = grid_profile(slots, 1, run_groups.FOVS_DEG)
  names = (
      "(a) gain 70→130°",
      "(b) gain - gain 130→270°",
      "(c) gain - gain 270→360°",
      "(d) behind: gain 270→360°",
  )
  if profile is None:
    return [
        f"{label}: no values at FoV 70°, 130°, 270° and 360° for a shared "
        "range"
    ], [untested(f"{label} {n}", "missing grid cells") for n in names]
  cells, ranges = profile
  line = _profile_line(
      label,
      cells,
      {f: f"{f:g}°" for f in cells},
      metric,
      "mean over range " + ", ".join(range_label(r) for r in ranges),
  )
  gain = {70.0: 1.0, 130.0: -1.0}
  contrasts = (
      gain,
      {70.0: 1.0, 130.0: -2.0, 270.0: 1.0},
      {70.0: 1.0, 130.0: -1.0, 270.0: -1.0, 360.0: 1.0},
      {270.0: 1.0, 360.0: -1.0},
  )
  return [line], [
      contrast_check(f"{label} {n}", _terms(w, cells), metric)
      for n, w in zip(names, contrasts)
  ]


def _grid_finding(
    key: str, groups: dict[Setting, Group], metric_check, edition: int
) -> Finding:
  hours = run_groups.grid_hours(groups)
  if hours is None:
    return _not_testable(key, ["no range × FoV grid cells in these rows"])
  lines, checks = [
      f"Grid cells at {hours:g} training hours, no fine-tuning."
  ], []
  for metric, label in METRICS:
    metric_lines, metric_checks = metric_check(
        run_groups.grid_groups(groups, metric, train_hours=hours), metric, label
    )
    lines += metric_lines
    checks += metric_checks
  if all(c.verdict is None for c in checks):
    return _not_testable(key, lines + [c.line() for c in checks])
  return _finding(
      key, lines, checks, edition=edition, av_rows=av_rows_at(groups, hours)
  )


def range_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 1 (`CRITERIA["range"]`) under criteria `edition`."""
  return _grid_finding("range", groups, _range_metric, edition)


def fov_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 2 (`CRITERIA["fov"]`) under criteria `edition`."""
  return _grid_finding("fov", groups, _fov_metric, edition)


# ---- Geometric accuracy ---------------------------------------------------------


def _ade(group: Group) -> str:
  return fmt_interval(intervals.metric_interval(group.rows, "ade"))


def geometry_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 3 (`CRITERIA["geometry"]`), on ADE, under criteria `edition`."""
  noisy = [
      g
      for s, g in groups.items()
      if not s.finetune
      and s.perception.is_geometric_only
      and not s.perception.is_av_grade
      and g.stat("ade").n
  ]
  if not noisy:
    return _not_testable(
        "geometry", ["no cell with positional or rotational noise only"]
    )
  hours = min(g.setting.train_hours for g in noisy)
  noisy = [g for g in noisy if g.setting.train_hours == hours]
  av = run_groups.find_group(groups, hours, AV_GRADE, False)
  if av is None or not av.stat("ade").n:
    return _not_testable(
        "geometry",
        [f"no AV-grade cell at {hours:g} h to compare the noisy cells with"],
    )
  lines = [f"AV-grade ({hours:g} h): ADE {_ade(av)}."]
  for group in sorted(
      noisy,
      key=lambda g: (
          g.setting.perception.iou,
          g.setting.perception.rotation_noise_deg,
      ),
  ):
    delta = intervals.contrast_interval(
        [group_term(group), group_term(av, -1.0)], "ade"
    )
    lines.append(
        f"{group.setting.perception.label()}: ADE {_ade(group)}; Δ vs "
        f"AV-grade {fmt_interval(delta)}"
    )
  noisiest = min(
      noisy,
      key=lambda g: (
          g.setting.perception.iou,
          -g.setting.perception.rotation_noise_deg,
      ),
  )
  geo = noisiest.stat("ade").mean - av.stat("ade").mean
  lines.append(
      f"Noisiest ({noisiest.setting.perception.label()}): ΔADE = "
      f"{fmt(geo)} m = {fmt(100.0 * geo)} cm (study: ~1 cm)."
  )
  range_group = run_groups.find_group(
      groups, hours, Perception(20.0, 360.0, 1.0, 0.0), False
  )
  if range_group is None or not range_group.stat("ade").n:
    lines.append(
        f"No 20 m / 360° cell at {hours:g} h to compare with: run it (e.g. "
        "the quality grid) into the same workdir."
    )
    return _finding(
        "geometry",
        lines,
        [
            untested(n, f"no 20 m / 360° cell at {hours:g} h")
            for n in ("(a) R", "(b) fR - geo", "(c) fR + geo")
        ],
        edition=edition,
        av_rows=av.rows,
    )
  lines.append(f"20 m / 360°: ADE {_ade(range_group)}.")
  f = GEOMETRY_NEGLIGIBLE_FRACTION
  r_terms = [group_term(range_group), group_term(av, -1.0)]
  geo_terms = [group_term(noisiest), group_term(av, -1.0)]
  scaled = [t._replace(weight=f * t.weight) for t in r_terms]
  minus_geo = [t._replace(weight=-t.weight) for t in geo_terms]
  return _finding(
      "geometry",
      lines,
      [
          contrast_check(
              "(a) range effect R = ADE(20 m / 360°) - ADE(AV-grade)",
              r_terms,
              "ade",
          ),
          contrast_check(f"(b) {f:g} R - geo", scaled + minus_geo, "ade"),
          contrast_check(f"(c) {f:g} R + geo", scaled + geo_terms, "ade"),
      ],
      edition=edition,
      av_rows=av.rows,
  )


# ---- Fine-tuning -----------------------------------------------------------------


def _base_term(
    groups,
    hours: float,
    perception: Perception,
    metric: str,
    finetuned: Group | None = None,
) -> Term | None:
  """The model before fine-tuning: the FT runs' own metrics, else the plain cell."""
  if finetuned is not None and finetuned.stat(metric, before_finetune=True).n:
    return group_term(finetuned, base=True)
  for finetune in (False, True):
    group = run_groups.find_group(groups, hours, perception, finetune)
    if group is not None and group.base_stat(metric).n:
      return group_term(group, base=True)
  return None


def _finetune_metric(groups, finetuned: list[Group], metric: str, label: str):
  """(lines, checks, table rows) of one metric."""
  gap_before, gap_after, table_rows = [], [], []
  for group in finetuned:
    setting = group.setting
    before = _base_term(
        groups, setting.train_hours, setting.perception, metric, group
    )
    reference = _base_term(groups, setting.train_hours, AV_GRADE, metric)
    if before is None or reference is None or not group.stat(metric).n:
      continue
    after = group_term(group)
    gap_before += [before, reference._replace(weight=-1.0)]
    gap_after += [after, reference._replace(weight=-1.0)]

    def show(term):
      return fmt_interval(intervals.level_interval([term], metric))

    table_rows.append(
        f"| {setting.perception.label()} | {setting.train_hours:g} | {label} | "
        f"{show(before)} | {show(after)} | {show(reference)} |"
    )
  if not table_rows:
    reason = "no fine-tuned cell with its base model and an AV-grade reference"
    return (
        [],
        [
            untested(f"{label} (a) gap before FT", reason),
            untested(f"{label} (b) gap closed", reason),
        ],
        [],
    )
  n = len(table_rows)
  before_terms = [t._replace(weight=t.weight / n) for t in gap_before]
  after_terms = [t._replace(weight=t.weight / n) for t in gap_after]
  closed = [
      t._replace(weight=FINETUNE_CLOSED_FRACTION * t.weight)
      for t in before_terms
  ] + [t._replace(weight=-t.weight) for t in after_terms]
  gap_after_interval = intervals.contrast_interval(after_terms, metric)
  lines = [
      f"{label}: mean gap to AV-grade over {n} setting(s) after FT = "
      f"{fmt_interval(gap_after_interval)}"
  ]
  return (
      lines,
      [
          contrast_check(f"{label} (a) gap before FT", before_terms, metric),
          contrast_check(
              f"{label} (b) {FINETUNE_CLOSED_FRACTION:g} × gap before - gap "
              "after",
              closed,
              metric,
          ),
      ],
      table_rows,
  )


FINETUNE_TABLE_HEADER = (
    "| setting | hours | metric | before FT | after FT | AV-grade (no FT) |\n"
    "|---|---|---|---|---|---|"
)


def finetune_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 4 (`CRITERIA["finetune"]`), on ADE and collision rate, under
  criteria `edition` (its AV-grade cell: at the fewest fine-tuned hours)."""
  finetuned = [
      g
      for s, g in groups.items()
      if s.finetune and not s.perception.is_av_grade
  ]
  if not finetuned:
    return _not_testable("finetune", ["no degraded cell with fine-tuning"])
  lines, checks, table_rows = [], [], []
  for metric, label in METRICS:
    metric_lines, metric_checks, rows = _finetune_metric(
        groups, finetuned, metric, label
    )
    lines += metric_lines
    checks += metric_checks
    table_rows += rows
  if all(c.verdict is None for c in checks):
    return _not_testable(
        "finetune",
        [
            "no fine-tuned cell has both its base-model metrics and an AV-grade "
            "reference at its training hours"
        ],
    )
  hours = min(g.setting.train_hours for g in finetuned)
  return _finding(
      "finetune",
      lines,
      checks,
      "\n".join([FINETUNE_TABLE_HEADER] + table_rows),
      edition,
      av_rows_at(groups, hours),
  )


# ---- Quantity vs quality -----------------------------------------------------------


def _quantity_metric(
    comparison: run_groups.QuantityComparison, metric: str, label: str
):
  if not comparison.av_1x.stat(metric).n:
    return [], [
        untested(f"{label} 10x degraded vs 1x AV-grade", "no 1x AV-grade value")
    ]
  av_1x = group_term(comparison.av_1x)
  av_10x = (
      group_term(comparison.av_10x)
      if comparison.av_10x and comparison.av_10x.stat(metric).n
      else None
  )

  def show(term):
    return (
        fmt_interval(intervals.level_interval([term], metric))
        if term
        else ("not run")
    )

  lines = [
      f"{label}: AV-grade 1x ({comparison.hours_1x:g} h) {show(av_1x)}; "
      f"AV-grade 10x {show(av_10x)}"
  ]
  checks = []
  gain = [av_1x, av_10x._replace(weight=-1.0)] if av_10x else None
  tested_gain = False
  for perception, plain, finetuned in comparison.degraded:
    name = perception.label()
    if plain is not None and plain.stat(metric).n:
      checks.append(
          contrast_check(
              f"{label} (a) 1x AV-grade - {name} 10x",
              [av_1x, group_term(plain, -1.0)],
              metric,
          )
      )
    if finetuned is None or not finetuned.stat(metric).n:
      continue
    if gain is None:
      checks.append(
          untested(
              f"{label} (c) {name} 10x + FT approaches 10x AV-grade",
              "no 10x AV-grade cell",
          )
      )
      continue
    if not tested_gain:
      checks.append(
          contrast_check(
              f"{label} (b) 1x AV-grade - 10x AV-grade", gain, metric
          )
      )
      tested_gain = True
    approach = [
        t._replace(weight=QUANTITY_APPROACH_FRACTION * t.weight) for t in gain
    ] + [group_term(finetuned, -1.0), av_10x]
    checks.append(
        contrast_check(
            f"{label} (c) {QUANTITY_APPROACH_FRACTION:g} × (1x - 10x AV-grade) - "
            f"({name} 10x + FT - 10x AV-grade)",
            approach,
            metric,
        )
    )
  return lines, checks


def quantity_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 5 (`CRITERIA["quantity"]`), on ADE and collision rate, under
  criteria `edition` (its AV-grade cell: the 1x one)."""
  comparison = run_groups.quantity_comparison(groups)
  if comparison is None:
    return _not_testable(
        "quantity",
        ["no AV-grade cell with a degraded cell at ten times its hours"],
    )
  lines, checks = [], []
  for metric, label in METRICS:
    metric_lines, metric_checks = _quantity_metric(comparison, metric, label)
    lines += metric_lines
    checks += metric_checks
  return _finding(
      "quantity", lines, checks, edition=edition, av_rows=comparison.av_1x.rows
  )


# ---- Agent influence -------------------------------------------------------------


def _influential(histogram: dict) -> np.ndarray:
  return np.asarray(histogram["very"], np.float64) + np.asarray(
      histogram["slightly"], np.float64
  )


def distance_bins_within(edges: Sequence[float], limit_m: float) -> np.ndarray:
  """(D,) bool: distance bins (lower `edges`, last open) that end at <= limit_m."""
  upper = np.append(np.asarray(edges[1:], np.float64), np.inf)
  return upper <= limit_m


def distance_bins_beyond(edges: Sequence[float], limit_m: float) -> np.ndarray:
  """(D,) bool: distance bins starting at >= limit_m."""
  return np.asarray(edges, np.float64) >= limit_m


def bearing_bins_outside(
    edges_deg: Sequence[float], fov_deg: float
) -> np.ndarray:
  """(K,) bool: bearing bins (lower edges [deg]) wholly outside a centred FoV."""
  lower = np.asarray(edges_deg, np.float64)
  width = lower[1] - lower[0] if lower.size > 1 else 360.0
  return (lower >= fov_deg / 2) | (lower + width <= -fov_deg / 2)


def influential_counts(
    histogram: dict, bins: np.ndarray
) -> tuple[float, float]:
  """(influential, all agents) over the selected bins."""
  agents = np.asarray(histogram["agents"], np.float64)[bins].sum()
  return float(_influential(histogram)[bins].sum()), float(agents)


def influential_proportion(histogram: dict, bins: np.ndarray) -> float:
  """Influential / all agents over the selected bins (NaN if none observed)."""
  influential, agents = influential_counts(histogram, bins)
  return influential / agents if agents else math.nan


def per_row_counts(
    rows: Sequence[dict], histogram_name: str, select
) -> list[tuple[float, float]]:
  """(successes, trials) of each row with influence metrics (one per seed).

  Args:
    rows: result rows; those without influence are skipped.
    histogram_name: "by_distance", "by_bearing" or "by_sector".
    select: histogram dict -> (successes, trials), e.g. `influential_counts`
      over some bins.
  """
  return [
      select(row["influence"][histogram_name])
      for row in rows
      if row.get("influence")
  ]


def share_check(
    name: str, counts: Sequence[tuple[float, float]], threshold: float
) -> Check:
  """Check of "successes / trials > threshold", (successes, trials) per seed:
  the Wilson interval of the pooled counts widened by the seeds' spread
  (`intervals.proportion_with_seeds`)."""
  successes = sum(k for k, _ in counts)
  trials = sum(n for _, n in counts)
  if trials <= 0:
    return untested(name, "no influential agent")
  share = intervals.proportion_with_seeds(counts)
  interval = share._replace(
      estimate=share.estimate - threshold,
      low=share.low - threshold,
      high=share.high - threshold,
  )
  verdict, reason = judge(interval)
  return Check(
      f"{name} (share {fmt(successes / trials)} of {int(trials)})",
      interval,
      verdict,
      reason,
  )


def _outside_check(
    av: Group,
    av_pooled: dict,
    model: Group,
    histogram_name: str,
    bins: np.ndarray,
    where: str,
) -> Check:
  pooled = run_groups.pooled_influence(model.rows)
  if pooled[histogram_name]["edges"] != av_pooled[histogram_name]["edges"]:
    raise ValueError(
        f"influence of cell(s) {', '.join(model.cells)}: {histogram_name}.edges "
        f"{pooled[histogram_name]['edges']} differ from the AV-grade cell(s) "
        f"{', '.join(av.cells)}' {av_pooled[histogram_name]['edges']}"
    )
  k_av, n_av = influential_counts(av_pooled[histogram_name], bins)
  k_model, n_model = influential_counts(pooled[histogram_name], bins)
  name = (
      f"{model.setting.perception.label()} model: AV-grade - model proportion "
      f"of influential agents {where}"
  )
  if not (n_av and n_model):
    return untested(name, f"no agent {where}")

  def select(histogram):
    return influential_counts(histogram, bins)

  interval = intervals.proportion_difference_with_seeds(
      per_row_counts(av.rows, histogram_name, select),
      per_row_counts(model.rows, histogram_name, select),
  )
  verdict, reason = judge(interval)
  return Check(
      f"{name} ({fmt(k_av / n_av)} vs {fmt(k_model / n_model)})",
      interval,
      verdict,
      reason,
  )


def influence_finding(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> Finding:
  """Finding 6 (`CRITERIA["influence"]`) under criteria `edition`."""
  with_influence = {
      s: g
      for s, g in groups.items()
      if not s.finetune and any(r.get("influence") for r in g.rows)
  }
  av_hours = sorted(
      s.train_hours for s in with_influence if s.perception.is_av_grade
  )
  if not av_hours:
    return _not_testable(
        "influence", ["no AV-grade cell with influence metrics"]
    )
  av = run_groups.find_group(with_influence, av_hours[0], AV_GRADE, False)
  pooled = run_groups.pooled_influence(av.rows)
  runs = pooled["runs"]
  distance = pooled["by_distance"]
  influential = _influential(distance)
  total = float(influential.sum())
  lines = [
      f"AV-grade model ({av_hours[0]:g} h, {runs} run(s)): "
      f"{int(distance['agents'].sum())} agents observed, {int(total)} "
      f"influential (very {int(distance['very'].sum())}, slightly "
      f"{int(distance['slightly'].sum())})."
  ]
  near_bins = distance_bins_within(distance["edges"], INFLUENCE_NEAR_M)

  def near_share(histogram):
    counts = _influential(histogram)
    return float(counts[near_bins].sum()), float(counts.sum())

  def sector_share(numerator, denominator):
    def select(histogram):
      counts = dict(zip(histogram["edges"], _influential(histogram)))
      return (
          float(sum(counts[k] for k in numerator)),
          float(sum(counts[k] for k in denominator)),
      )

    return per_row_counts(av.rows, "by_sector", select)

  checks = [
      share_check(
          f"(a) within {INFLUENCE_NEAR_M:g} m - {INFLUENCE_MAJORITY:g}",
          per_row_counts(av.rows, "by_distance", near_share),
          INFLUENCE_MAJORITY,
      ),
      share_check(
          "(b) front / (front + side) - 0.5",
          sector_share(("front",), ("front", "side")),
          0.5,
      ),
      share_check(
          "(c) front / (front + back) - 0.5",
          sector_share(("front",), ("front", "back")),
          0.5,
      ),
      share_check(
          f"(d) back share - {INFLUENCE_BEHIND_MIN_SHARE:g}",
          sector_share(("back",), ("front", "side", "back")),
          INFLUENCE_BEHIND_MIN_SHARE,
      ),
  ]
  ran = {"range": False, "fov": False}
  for setting, model in with_influence.items():
    perception = setting.perception
    if (
        perception.is_av_grade
        or perception.iou != 1.0
        or perception.rotation_noise_deg != 0.0
        or not math.isclose(setting.train_hours, av_hours[0], rel_tol=1e-6)
    ):
      continue
    if perception.range_m < math.inf:
      ran["range"] = True
      checks.append(
          _outside_check(
              av,
              pooled,
              model,
              "by_distance",
              distance_bins_beyond(distance["edges"], perception.range_m),
              f"beyond {perception.range_m:g} m",
          )
      )
    if perception.fov_deg < 360.0:
      ran["fov"] = True
      checks.append(
          _outside_check(
              av,
              pooled,
              model,
              "by_bearing",
              bearing_bins_outside(
                  pooled["by_bearing"]["edges"], perception.fov_deg
              ),
              f"outside {perception.fov_deg:g}°",
          )
      )
  checks += [
      untested(
          f"{kind}-limited model vs AV-grade",
          f"no {kind}-limited model with influence metrics",
      )
      for kind, done in ran.items()
      if not done
  ]
  return _finding("influence", lines, checks, edition=edition, av_rows=av.rows)


FINDINGS = (
    range_finding,
    fov_finding,
    geometry_finding,
    finetune_finding,
    quantity_finding,
    influence_finding,
)


def all_findings(
    groups: dict[Setting, Group], edition: int = FIRST_EDITION
) -> list[Finding]:
  """Every finding, in the study's order (1-6), under criteria `edition`."""
  return [check(groups, edition) for check in FINDINGS]
