"""Sweep result rows grouped by what their model was trained on.

The figures and the findings report compare runs by their *training setting*
(training hours, perception degradation, fine-tuning), read from each row's
resolved config, never from the cell's name: `av_grade_1x` (quantity sweep) and
`range_full_fov_360` (quality grid) are the same experiment and form one group,
which counts each seed once. Statistics are over seeds: mean and sample std
(ddof = 1, as `results.summarise`) of the finite values only; NaN, None or a
missing metric (e.g. a cell that skipped closed loop) counts as "n/a".

The study's range x FoV buckets are fixed here (they match
configs/sweeps/quality_grid.py): ranges 20, 40, 60 m and full; FoV 70, 130, 270,
360 deg.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from avplan_jax import config_identity

RANGES_M = (20.0, 40.0, 60.0, math.inf)
FOVS_DEG = (70.0, 130.0, 270.0, 360.0)


def range_label(range_m: float) -> str:
  """ "20 m", ..., "full" (unlimited range)."""
  return "full" if range_m == math.inf else f"{range_m:g} m"


class Perception(NamedTuple):
  """The degradation applied to the training tracks (AV-grade: inf, 360, 1, 0).

  `fleet` holds the (profile, share) pairs of `config.degrade.fleet`
  (pipeline/sensors/fleet_mix.py), () when no sensor model ran (rows made
  before it existed included): cells of different fleets are different
  settings.
  """

  range_m: float
  fov_deg: float
  iou: float
  rotation_noise_deg: float
  fleet: tuple = ()

  @property
  def is_av_grade(self) -> bool:
    return self == AV_GRADE

  @property
  def is_geometric_only(self) -> bool:
    """Full range and FoV; only positional / rotational noise (if any)."""
    return self.range_m == math.inf and self.fov_deg == 360.0

  def label(self) -> str:
    """E.g. "AV-grade", "20 m / 270°", "IoU 0.1 / rot 30°"."""
    if self.is_av_grade:
      return "AV-grade"
    parts = []
    if not self.is_geometric_only:
      parts.append(f"{range_label(self.range_m)} / {self.fov_deg:g}°")
    if self.iou != 1.0:
      parts.append(f"IoU {self.iou:g}")
    if self.rotation_noise_deg != 0.0:
      parts.append(f"rot {self.rotation_noise_deg:g}°")
    if self.fleet:
      parts.append(
          " + ".join(f"{100 * share:g} % {name}" for name, share in self.fleet)
      )
    return " / ".join(parts)


AV_GRADE = Perception(math.inf, 360.0, 1.0, 0.0)


@dataclasses.dataclass(frozen=True, order=True)
class Setting:
  """What a run's final model was trained on.

  `max_steps` is config train.max_steps (-1: the epochs alone set the steps):
  the quantity sweep's equal-steps arm trains 10x the hours in the 1x cell's
  steps, a different experiment from the paper's 10x cell of the same hours
  and perception.
  """

  train_hours: float
  perception: Perception
  finetune: bool
  max_steps: int = -1

  def label(self) -> str:
    """E.g. "20 m / 270° · 10 h + FT", "AV-grade · 2.5 h · 279 steps"."""
    steps = f" · {self.max_steps} steps" if self.max_steps > 0 else ""
    return f"{self.perception.label()} · {self.train_hours:g} h{steps}" + (
        " + FT" if self.finetune else ""
    )

  @property
  def trained_steps_order(self) -> float:
    """Orders settings by how long they train at equal hours (uncapped
    longest)."""
    return math.inf if self.max_steps <= 0 else float(self.max_steps)


class Stat(NamedTuple):
  """Mean and sample std (ddof 1) over the n finite per-seed values (mean NaN
  if n = 0, std NaN if n < 2)."""

  mean: float
  std: float
  n: int


def _run_name(row: dict) -> str:
  return str(row.get("run") or f"{row.get('cell')}__seed{row.get('seed')}")


_ABSENT = object()


def config_value(row: dict, dotted: str, default=None):
  """The row's recorded config at a dotted path ("train.max_steps"), or
  `default` where a part of the path is absent."""
  node = row.get("config")
  for part in dotted.split("."):
    if not isinstance(node, dict) or part not in node:
      return default
    node = node[part]
  return node


def _config_field(row: dict, dotted: str):
  value = config_value(row, dotted, _ABSENT)
  if value is _ABSENT:
    raise ValueError(
        f"result row {_run_name(row)!r}: config has no field " f"{dotted!r}"
    )
  return value


def _fleet_of(row: dict) -> tuple:
  """((profile, share), ...) of the row's sensor fleet; () without one."""
  fleet = ((row.get("config") or {}).get("degrade") or {}).get("fleet") or {}
  return tuple(
      zip(
          fleet.get("names") or (),
          (float(p) for p in fleet.get("proportions") or ()),
      )
  )


def _config_float(row: dict, dotted: str) -> float:
  value = _config_field(row, dotted)
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    raise ValueError(
        f"result row {_run_name(row)!r}: config.{dotted} must be a "
        f"number, got {value!r}"
    )
  return float(value)


def setting_of(row: dict) -> Setting:
  """The `Setting` of one result row, from its resolved config.

  Raises:
    ValueError: a field is missing or has the wrong type (names run and field).
  """
  finetune = _config_field(row, "finetune.enabled")
  if not isinstance(finetune, bool):
    raise ValueError(
        f"result row {_run_name(row)!r}: config.finetune.enabled "
        f"must be true/false, got {finetune!r}"
    )
  perception = Perception(
      range_m=_config_float(row, "degrade.range_m"),
      fov_deg=_config_float(row, "degrade.fov_deg"),
      iou=_config_float(row, "degrade.iou"),
      rotation_noise_deg=_config_float(row, "degrade.rotation_noise_deg"),
      fleet=_fleet_of(row),
  )
  max_steps = config_value(row, "train.max_steps", -1)
  if isinstance(max_steps, bool) or not isinstance(max_steps, int):
    raise ValueError(
        f"result row {_run_name(row)!r}: config.train.max_steps must be "
        f"an integer, got {max_steps!r}"
    )
  return Setting(
      _config_float(row, "data.train_hours"),
      perception,
      finetune,
      max_steps if max_steps > 0 else -1,
  )


def metric_value(row: dict, metric: str, section: str = "metrics") -> float:
  """`row[section][metric]` as a float; NaN if the section or metric is absent.

  Raises:
    ValueError: the value is not a number (names the run and the metric).
  """
  values = row.get(section) or {}
  value = values.get(metric)
  if value is None:
    return math.nan
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    raise ValueError(
        f"result row {_run_name(row)!r}: {section}.{metric} must be "
        f"a number, got {value!r}"
    )
  return float(value)


def metric_stat(values: Iterable[float]) -> Stat:
  """Mean / sample std (ddof 1) of the finite `values`, the one rule of every
  per-seed spread (`results.summarise` too). The std is NaN with fewer than 2
  values: one seed measures no spread."""
  finite = [float(v) for v in values if math.isfinite(v)]
  if not finite:
    return Stat(math.nan, math.nan, 0)
  std = float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan
  return Stat(float(np.mean(finite)), std, len(finite))


@dataclasses.dataclass(frozen=True)
class Group:
  """The runs (of any cells) that share one `Setting`, one row per seed."""

  setting: Setting
  cells: tuple[str, ...]
  rows: tuple[dict, ...]

  def stat(self, metric: str, before_finetune: bool = False) -> Stat:
    """Over seeds: `metrics` (final model) or `metrics_before_finetune`."""
    section = "metrics_before_finetune" if before_finetune else "metrics"
    return metric_stat(metric_value(r, metric, section) for r in self.rows)

  def base_stat(self, metric: str) -> Stat:
    """The model before fine-tuning: `metrics` if it does not fine-tune."""
    return self.stat(metric, before_finetune=self.setting.finetune)

  @property
  def label(self) -> str:
    return self.setting.label()


# Config sections every run of a group must share: a group compares seeds of one
# experiment, never models of different sizes or rasters (e.g. two presets).
SHARED_SECTIONS = ("model", "raster", "train")


def world_generator(row: dict):
  """The synthetic generator version of a row's worlds (a row made before
  rows recorded it: its neutral value, `config_identity.NEUTRAL_FIELDS`);
  None for a row on L5 scenes."""
  data = (row.get("config") or {}).get("data") or {}
  if data.get("source", "synthetic") != "synthetic":
    return None
  field = config_identity.GENERATOR_FIELD
  return data.get(field.split(".")[-1], config_identity.NEUTRAL_FIELDS[field])


def _one_row_per_seed(
    setting: Setting, members: list[dict]
) -> tuple[dict, ...]:
  """Runs of one setting and seed train the same model (`plan.training_key` covers
  the seed), e.g. `av_grade_1x` and `range_full_fov_360`: counting both would
  count one model twice, so the first by run name is kept (one with influence
  metrics, if any)."""
  by_seed: dict = {}
  for row in members:
    kept = by_seed.get(row.get("seed"))
    if kept is None or (row.get("influence") and not kept.get("influence")):
      by_seed[row.get("seed")] = row
  first = members[0]
  for row in members[1:]:
    if world_generator(row) != world_generator(first):
      raise ValueError(
          f"result rows {_run_name(first)!r} and {_run_name(row)!r} share the "
          f"setting {setting.label()} but were made on synthetic worlds of "
          f"generator versions {world_generator(first)} and "
          f"{world_generator(row)} ({config_identity.GENERATOR_FIELD}); put "
          "rows of different worlds in different workdirs"
      )
    for section in SHARED_SECTIONS:
      if row.get("config", {}).get(section) != first.get("config", {}).get(
          section
      ):
        raise ValueError(
            f"result rows {_run_name(first)!r} and {_run_name(row)!r} share the "
            f"setting {setting.label()} but differ in config.{section}; put runs "
            "of different models or presets in different workdirs"
        )
  return tuple(by_seed.values())  # in run-name order of each seed's first run


def group_by_setting(rows: Sequence[dict]) -> dict[Setting, Group]:
  """Rows grouped by `setting_of`, sorted by setting; one row per seed.

  Raises:
    ValueError: rows of one setting differ in `SHARED_SECTIONS` or in the
      generator version of their synthetic worlds (names both).
  """
  grouped: dict[Setting, list[dict]] = {}
  for row in rows:
    grouped.setdefault(setting_of(row), []).append(row)
  groups = {}
  for setting in sorted(grouped):
    members = sorted(grouped[setting], key=_run_name)
    cells = tuple(sorted({str(r["cell"]) for r in members}))
    groups[setting] = Group(setting, cells, _one_row_per_seed(setting, members))
  return groups


def _matching(groups, train_hours, perception, finetune) -> list[Setting]:
  return [
      setting
      for setting in groups
      if setting.perception == perception
      and setting.finetune == finetune
      and math.isclose(setting.train_hours, train_hours, rel_tol=1e-6)
  ]


def find_group(
    groups: dict[Setting, Group],
    train_hours: float,
    perception: Perception,
    finetune: bool,
    max_steps: int | None = None,
) -> Group | None:
  """The group of a setting; hours are matched with a relative tolerance of 1e-6.

  `max_steps`: the step cap the group must have (-1: uncapped); None takes
  any, and where groups of one hours, perception and fine-tuning differ only
  in their cap (the quantity sweep's equal-steps arm beside the paper's
  cell), the longest-trained (uncapped first).
  """
  matches = _matching(groups, train_hours, perception, finetune)
  if max_steps is not None:
    matches = [s for s in matches if s.max_steps == max(max_steps, -1)]
  if not matches:
    return None
  return groups[max(matches, key=lambda s: s.trained_steps_order)]


def equal_steps_group(
    groups: dict[Setting, Group],
    train_hours: float,
    perception: Perception,
    finetune: bool,
    paper_max_steps: int,
) -> Group | None:
  """The equal-steps arm's group of a setting: the shortest-trained of its
  groups with a step cap other than the paper protocol's `paper_max_steps`
  (-1: uncapped); None where there is none."""
  matches = [
      s
      for s in _matching(groups, train_hours, perception, finetune)
      if s.max_steps != max(paper_max_steps, -1)
  ]
  if not matches:
    return None
  return groups[min(matches, key=lambda s: s.trained_steps_order)]


def _is_grid_perception(perception: Perception) -> bool:
  return (
      perception.iou == 1.0
      and perception.rotation_noise_deg == 0.0
      and perception.range_m in RANGES_M
      and perception.fov_deg in FOVS_DEG
  )


def grid_hours(
    groups: dict[Setting, Group], finetune: bool = False
) -> float | None:
  """Training hours of the range x FoV grid: the fewest hours any grid cell has."""
  hours = [
      s.train_hours
      for s in groups
      if s.finetune == finetune and _is_grid_perception(s.perception)
  ]
  return min(hours) if hours else None


def grid_stats(
    groups: dict[Setting, Group],
    metric: str,
    finetune: bool = False,
    train_hours: float | None = None,
) -> dict[tuple[float, float], Stat]:
  """{(range_m, fov_deg): Stat} of the grid cells with at least one finite value.

  Args:
    groups: from `group_by_setting`.
    metric: a `metrics` key, e.g. "ade".
    finetune: the fine-tuned grid (final models of cells with fine-tuning).
    train_hours: the grid's training hours (default: `grid_hours`).
  """
  hours = grid_hours(groups, finetune) if train_hours is None else train_hours
  if hours is None:
    return {}
  table = {}
  for range_m in RANGES_M:
    for fov_deg in FOVS_DEG:
      group = find_group(
          groups, hours, Perception(range_m, fov_deg, 1.0, 0.0), finetune
      )
      stat = group.stat(metric) if group else None
      if stat is not None and stat.n:
        table[(range_m, fov_deg)] = stat
  return table


def grid_groups(
    groups: dict[Setting, Group],
    metric: str,
    finetune: bool = False,
    train_hours: float | None = None,
) -> dict[tuple[float, float], Group]:
  """{(range_m, fov_deg): Group} of the grid cells `grid_stats` lists."""
  hours = grid_hours(groups, finetune) if train_hours is None else train_hours
  if hours is None:
    return {}
  return {
      key: find_group(groups, hours, Perception(*key, 1.0, 0.0), finetune)
      for key in grid_stats(groups, metric, finetune, hours)
  }


def grid_table(
    groups: dict[Setting, Group],
    metric: str,
    finetune: bool = False,
    train_hours: float | None = None,
) -> np.ndarray:
  """(4, 4) mean over seeds, rows `RANGES_M`, columns `FOVS_DEG`; NaN if missing."""
  table = np.full((len(RANGES_M), len(FOVS_DEG)), np.nan)
  for (range_m, fov_deg), stat in grid_stats(
      groups, metric, finetune, train_hours
  ).items():
    table[RANGES_M.index(range_m), FOVS_DEG.index(fov_deg)] = stat.mean
  return table


class QuantityComparison(NamedTuple):
  """The cells of the quantity-vs-quality comparison (the study's Fig. 1).

  Attributes:
    hours_1x: training hours of the 1x AV-grade cell.
    av_1x: AV-grade, 1x hours, no fine-tuning.
    av_10x: AV-grade at 10x hours (None if not run).
    degraded: per degraded perception at 10x hours, (perception, plain group or
      None, fine-tuned group or None), in perception order.
    av_10x_equal_steps, degraded_equal_steps: the same cells of the
      equal-steps arm (10x hours trained for fewer steps than the paper's
      cell: `equal_steps_group`), None / () where it was not run.
  """

  hours_1x: float
  av_1x: Group
  av_10x: Group | None
  degraded: tuple[tuple[Perception, Group | None, Group | None], ...]
  av_10x_equal_steps: Group | None = None
  degraded_equal_steps: tuple[
      tuple[Perception, Group | None, Group | None], ...
  ] = ()


def _arm(groups, hours, perceptions, find) -> tuple:
  """(perception, plain group, fine-tuned group) of each perception with
  either, `find(groups, hours, perception, finetune)` picking the group."""
  entries = (
      (p, find(groups, hours, p, False), find(groups, hours, p, True))
      for p in perceptions
  )
  return tuple(e for e in entries if e[1] is not None or e[2] is not None)


def _comparison(groups, hours, perceptions) -> QuantityComparison:
  """The comparison of the 1x cell at `hours` with the degraded
  `perceptions` at ten times them, in both arms."""
  tenfold = 10.0 * hours
  av_1x = find_group(groups, hours, AV_GRADE, False)
  # The paper's protocol scales the steps with the data: an uncapped 1x
  # cell's 10x cells are uncapped, a capped one's have ten times its cap.
  cap = av_1x.setting.max_steps
  paper_cap = 10 * cap if cap > 0 else -1

  def paper(groups, hours, p, finetune):
    return find_group(groups, hours, p, finetune, paper_cap)

  def equal_steps(groups, hours, p, finetune):
    return equal_steps_group(groups, hours, p, finetune, paper_cap)

  return QuantityComparison(
      hours_1x=hours,
      av_1x=av_1x,
      av_10x=paper(groups, tenfold, AV_GRADE, False),
      degraded=_arm(groups, tenfold, perceptions, paper),
      av_10x_equal_steps=equal_steps(groups, tenfold, AV_GRADE, False),
      degraded_equal_steps=_arm(groups, tenfold, perceptions, equal_steps),
  )


def quantity_comparison(
    groups: dict[Setting, Group],
) -> QuantityComparison | None:
  """The 1x / 10x cells, or None if no degraded cell has 10x an AV-grade cell's hours.

  The 1x cell is the AV-grade, not fine-tuned group with the fewest hours for
  which some degraded group has ten times as many.
  """
  av_hours = sorted(
      s.train_hours
      for s in groups
      if s.perception.is_av_grade and not s.finetune
  )
  for hours in av_hours:
    tenfold = 10.0 * hours
    perceptions = sorted(
        {
            s.perception
            for s in groups
            if not s.perception.is_av_grade
            and math.isclose(s.train_hours, tenfold, rel_tol=1e-6)
        }
    )
    if perceptions:
      return _comparison(groups, hours, perceptions)
  return None


HISTOGRAMS = ("by_distance", "by_bearing", "by_sector")


def pooled_influence(rows: Iterable[dict]) -> dict | None:
  """Influence histograms summed over the rows that have one (None if none do).

  Returns:
    {"runs": int, "by_distance" | "by_bearing" | "by_sector": {"edges",
    "agents", "very", "slightly" (float64 count arrays (K,)), "very_fraction",
    "slightly_fraction" ((K,) arrays; NaN where a bin has no agent)}}.

  Raises:
    ValueError: two rows have different bin edges (names the run).
  """
  pooled = None
  runs = 0
  for row in rows:
    influence = row.get("influence")
    if not influence:
      continue
    runs += 1
    if pooled is None:
      pooled = {
          name: {
              "edges": list(influence[name]["edges"]),
              **{
                  k: np.zeros(len(influence[name]["edges"]))
                  for k in ("agents", "very", "slightly")
              },
          }
          for name in HISTOGRAMS
      }
    for name in HISTOGRAMS:
      if list(influence[name]["edges"]) != pooled[name]["edges"]:
        raise ValueError(
            f"result row {_run_name(row)!r}: influence.{name}.edges "
            f"{influence[name]['edges']} differ from the other runs' "
            f"{pooled[name]['edges']}"
        )
      for key in ("agents", "very", "slightly"):
        pooled[name][key] = pooled[name][key] + np.asarray(
            influence[name][key], np.float64
        )
  if pooled is None:
    return None
  for histogram in pooled.values():
    agents = histogram["agents"]
    with np.errstate(invalid="ignore", divide="ignore"):
      for key in ("very", "slightly"):
        histogram[f"{key}_fraction"] = np.where(
            agents > 0, histogram[key] / agents, np.nan
        )
  return {"runs": runs, **pooled}


def model_key(row: dict) -> str | None:
  """The trained model a row evaluates: its `model_dir` from the last
  "train_<key>" part on ("train_<key>" or "train_<key>/finetune_<key>"), the
  same in every sweep that trains or reuses that model (the keys hash the
  model's training fields); None without a model dir."""
  parts = str(row.get("model_dir") or "").replace("\\", "/").split("/")
  starts = [i for i, part in enumerate(parts) if part.startswith("train_")]
  return "/".join(parts[starts[-1] :]) if starts else None


def distinct_models(rows: Sequence[dict]) -> tuple[int, int, int]:
  """(distinct trained models, rows copied from another sweep, rows that
  re-evaluate a model another row evaluates) over `rows`.

  A row copied from another sweep (`copied_from`) or sharing its model key
  with an earlier row (the influence sweep re-evaluating grid models) is no
  new model; a row without a model dir counts as one model of its own.
  """
  seen, models, copied, again = set(), 0, 0, 0
  for row in rows:
    key = model_key(row)
    copied += bool(row.get("copied_from"))
    if key is None:
      models += 1
    elif key in seen:
      again += 1
    else:
      seen.add(key)
      models += 1
  return models, copied, again
