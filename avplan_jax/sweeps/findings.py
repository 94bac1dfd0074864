"""The study's findings as fixed criteria over sweep results, and their verdicts.

Each finding of Chen et al. (ICRA 2021) that a sweep's rows can test is checked
against a criterion written down here before any result was seen, the same for
every sweep and scale (the constants below are never tuned). A verdict is one of
`VERDICTS`; a finding the rows cannot test gets `None` and says what it needs.

Shared definitions (lower is better for every metric):
* A cell's value is its mean over seeds (`run_groups.Stat`); where a finding
  averages over a grid axis, it averages those means.
* The seed spread of a comparison is the largest std over seeds among the cells
  it uses (population std, ddof = 0; 0 with a single seed, so a single-seed sweep
  never reads "inconclusive" and its differences are not tested against noise).
* "A beats B" means mean(B) - mean(A) > spread; "inconclusive" means the spread
  is larger than the effect the finding is about.
* Findings checked on ADE and on collision rate get one verdict per metric
  (a metric that is n/a everywhere is skipped), combined by `combine`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.run_groups import AV_GRADE, Group, Perception, Setting, Stat

REPRODUCED = "reproduced"
PARTLY = "partly"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive (spread larger than the effect)"
VERDICTS = (REPRODUCED, PARTLY, NOT_REPRODUCED, INCONCLUSIVE)

# --- Criteria constants: fixed before any result was seen, never tuned. ---
# Range: the 20 -> 40 m gain must exceed this multiple of any step beyond 40 m.
RANGE_FAR_FACTOR = 2.0
# Fine-tuning "closes most of the gap": the gap after is below this fraction of before.
FINETUNE_CLOSED_FRACTION = 0.5
# Geometric noise "barely matters": its ADE change is below this fraction of the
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

METRICS = (("ade", "ADE [m]"), ("collision_rate", "collision rate [per scene step]"))

CRITERIA = {
    "range": (
        "Grid cells (IoU 1, no rotation noise, no fine-tuning, the grid's training "
        "hours), mean over the FoVs present at every range used. gain = M(20 m) - "
        f"M(40 m); far = largest |M(a) - M(b)| between consecutive ranges >= 40 m. "
        f"reproduced: gain > spread and gain > {RANGE_FAR_FACTOR:g} x far; partly: "
        "gain > spread only; inconclusive: spread > |gain|; otherwise not "
        "reproduced. Needs 20 m, 40 m and 60 m or full at a shared FoV."),
    "fov": (
        "Grid cells, mean over the ranges present at every FoV. gain = M(70°) - "
        "M(130°); wider = M(130°) - M(270°) and M(270°) - M(360°); behind = M(270°) "
        "- M(360°). reproduced: gain > spread, gain > every |wider| and behind > "
        "spread; partly: gain > spread only; inconclusive: spread > |gain|; "
        "otherwise not reproduced. Needs all four FoVs at a shared range."),
    "geometry": (
        "Full range and FoV, no fine-tuning. geo = |ADE(lowest IoU with the highest "
        "rotation noise) - ADE(AV-grade)|; range effect = ADE(20 m, 360°) - "
        "ADE(AV-grade), same training hours. inconclusive: spread > |range effect|; "
        f"reproduced: geo < {GEOMETRY_NEGLIGIBLE_FRACTION:g} x range effect; partly: "
        "geo < range effect; otherwise not reproduced."),
    "finetune": (
        "Per degraded setting with fine-tuning: gap before = M(base model) - "
        "M(AV-grade, same hours, no fine-tuning), gap after = M(fine-tuned) - "
        "M(AV-grade); both averaged over the settings. inconclusive: spread > "
        f"|gap before|; reproduced: gap before > 0 and gap after < "
        f"{FINETUNE_CLOSED_FRACTION:g} x gap before; partly: gap after < gap before; "
        "otherwise not reproduced."),
    "quantity": (
        "Cells found by config: 1x = AV-grade without fine-tuning; 10x = ten times "
        "its training hours. Per degraded setting: (a) 10x degraded beats 1x "
        "AV-grade; (b) 10x degraded + FT has a gap to 10x AV-grade below "
        f"{QUANTITY_APPROACH_FRACTION:g} x (M(1x AV-grade) - M(10x AV-grade)) "
        "(inconclusive if the spread is larger than that gain). Each check is "
        "reproduced / not reproduced / inconclusive; combined by the rule below."),
    "influence": (
        "Influential = very + slightly influential, summed over seeds. AV-grade "
        f"model: share within {INFLUENCE_NEAR_M:g} m (bins ending at <= "
        f"{INFLUENCE_NEAR_M:g} m) > {INFLUENCE_MAJORITY:g}; the front sector holds "
        f"the largest share; the back sector holds >= {INFLUENCE_BEHIND_MIN_SHARE:g}. "
        "Each range-limited model: its proportion of influential agents beyond "
        "its range is below the AV-grade model's by > spread (spread over seeds of "
        "the per-run proportions); each FoV-limited model: the same for bearing "
        "bins wholly outside its FoV. reproduced: every check holds and the 20 m "
        "and 270° style comparisons both ran; otherwise combined by the rule below."),
}
COMBINE_RULE = (
    "Combining checks (or metrics): all reproduced -> reproduced; any reproduced "
    "or partly -> partly; all inconclusive -> inconclusive; otherwise not "
    "reproduced. Metrics that are n/a (e.g. closed loop skipped) are left out.")


@dataclasses.dataclass
class Finding:
  """One finding of the study and what these rows say about it.

  Attributes:
    key: "range", "fov", "geometry", "finetune", "quantity" or "influence".
    title: short heading.
    claim: what the study found.
    verdict: one of `VERDICTS`, or None if the rows cannot test it.
    lines: the measured numbers (markdown, one bullet each).
    table: an optional markdown table of per-setting numbers.
  """

  key: str
  title: str
  claim: str
  verdict: str | None
  lines: list[str]
  table: str = ""


CLAIMS = {
    "range": ("Range", "Performance improves significantly from 20 m to 40 m; "
              "beyond 40 m the gains are small."),
    "fov": ("Field of view", "70° -> 130° improves significantly; wider FoVs give "
            "smaller gains, with some value behind (360° vs 270° noticeable)."),
    "geometry": ("Geometric noise", "Positional (IoU 0.1) and rotational (30°) "
                 "noise barely matter (~1 cm ADE), negligible next to range."),
    "finetune": ("Fine-tuning", "Fine-tuning on a small AV-grade set closes most "
                 "of the domain gap to training on AV-grade data."),
    "quantity": ("Quantity vs quality", "10x lower-quality data beats 1x AV-grade; "
                 "with fine-tuning it approaches 10x AV-grade."),
    "influence": ("Agent influence", "Most influential agents lie within 40 m and "
                  "in front of the ego, with a non-negligible share behind; the 20 m "
                  "model is less influenced by far agents, the 270° model by agents "
                  "behind."),
}


def fmt(value: float) -> str:
  """4 significant digits, "n/a" for NaN / None."""
  if value is None or not math.isfinite(value):
    return "n/a"
  return f"{(value if value != 0 else 0.0):.4g}"


def fmt_stat(stat: Stat) -> str:
  """"mean ± std (n=k)" or "n/a"."""
  if not stat.n:
    return "n/a"
  return f"{fmt(stat.mean)} ± {fmt(stat.std)} (n={stat.n})"


def range_label(range_m: float) -> str:
  return "full" if range_m == math.inf else f"{range_m:g} m"


def combine(verdicts: Sequence[str | None]) -> str | None:
  """`COMBINE_RULE` over verdicts; None entries (untested) are left out."""
  tested = [v for v in verdicts if v is not None]
  if not tested:
    return None
  if all(v == REPRODUCED for v in tested):
    return REPRODUCED
  if any(v in (REPRODUCED, PARTLY) for v in tested):
    return PARTLY
  if all(v == INCONCLUSIVE for v in tested):
    return INCONCLUSIVE
  return NOT_REPRODUCED


def beats(effect: float, spread: float) -> str:
  """Verdict of "better by `effect` (> 0 = better)" against the seed spread."""
  if effect > spread:
    return REPRODUCED
  if spread > abs(effect):
    return INCONCLUSIVE
  return NOT_REPRODUCED


def _seed_range(stats: Sequence[Stat]) -> str:
  counts = sorted({s.n for s in stats})
  return (f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}")


# ---- Range and field of view ----------------------------------------------------

def grid_profile(slots: dict[tuple[float, float], Stat], axis: int,
                 required: Sequence[float], optional: Sequence[float] = ()):
  """Means along one grid axis, averaged over the other axis' shared values.

  Args:
    slots: {(range_m, fov_deg): Stat} from `run_groups.grid_stats`.
    axis: 0 = along range (average over FoVs), 1 = along FoV.
    required: values along `axis` that must all be present.
    optional: further values used where present at every shared value.

  Returns:
    (means {value: mean of cell means}, across values used, stats of the cells
    used), or None if no value across has every required one.
  """
  def slot(value, across):
    return (value, across) if axis == 0 else (across, value)

  across_all = sorted({key[1 - axis] for key in slots})
  across = [c for c in across_all if all(slot(v, c) in slots for v in required)]
  if not across:
    return None
  used = sorted(set(required) | {v for v in optional
                                 if all(slot(v, c) in slots for c in across)})
  means = {v: float(np.mean([slots[slot(v, c)].mean for c in across])) for v in used}
  stats = [slots[slot(v, c)] for v in used for c in across]
  return means, across, stats


def _grid_verdict(all_checks_hold: bool, gain: float, spread: float) -> str:
  """The range and FoV findings' ladder: every check holds -> reproduced; the
  main gain beats the seed spread -> partly; the spread exceeds the gain ->
  inconclusive; otherwise not reproduced."""
  if all_checks_hold:
    return REPRODUCED
  if gain > spread:
    return PARTLY
  if spread > abs(gain):
    return INCONCLUSIVE
  return NOT_REPRODUCED


def _range_metric(slots, label: str) -> tuple[str | None, str]:
  profile = grid_profile(slots, 0, (20.0, 40.0), (60.0, math.inf))
  if profile is None or len(profile[0]) < 3:
    return None, (f"{label}: n/a (no values at 20 m, 40 m and 60 m or full for a "
                  "shared FoV)")
  means, fovs, stats = profile
  spread = max(s.std for s in stats)
  gain = means[20.0] - means[40.0]
  beyond = [r for r in sorted(means) if r >= 40.0]
  far = max(abs(means[a] - means[b]) for a, b in zip(beyond, beyond[1:]))
  verdict = _grid_verdict(gain > spread and gain > RANGE_FAR_FACTOR * far,
                          gain, spread)
  values = ", ".join(f"{range_label(r)} {fmt(m)}" for r, m in means.items())
  line = (f"{label}, mean over FoV {', '.join(f'{f:g}°' for f in fovs)} "
          f"(seeds per cell: {_seed_range(stats)}): {values}. Gain 20→40 m = "
          f"{fmt(gain)}; largest change beyond 40 m = {fmt(far)}; seed spread = "
          f"{fmt(spread)} → {verdict}.")
  return verdict, line


def _fov_metric(slots, label: str) -> tuple[str | None, str]:
  profile = grid_profile(slots, 1, run_groups.FOVS_DEG)
  if profile is None:
    return None, (f"{label}: n/a (no values at FoV 70°, 130°, 270° and 360° for a "
                  "shared range)")
  means, ranges, stats = profile
  spread = max(s.std for s in stats)
  gain = means[70.0] - means[130.0]
  wider = (means[130.0] - means[270.0], means[270.0] - means[360.0])
  behind = wider[1]
  verdict = _grid_verdict(
      gain > spread and gain > max(abs(w) for w in wider) and behind > spread,
      gain, spread)
  values = ", ".join(f"{f:g}° {fmt(m)}" for f, m in means.items())
  line = (f"{label}, mean over range {', '.join(range_label(r) for r in ranges)} "
          f"(seeds per cell: {_seed_range(stats)}): {values}. Gain 70→130° = "
          f"{fmt(gain)}; 130→270° = {fmt(wider[0])}; 270→360° (behind) = "
          f"{fmt(behind)}; seed spread = {fmt(spread)} → {verdict}.")
  return verdict, line


def _grid_finding(key: str, groups: dict[Setting, Group], metric_check) -> Finding:
  title, claim = CLAIMS[key]
  hours = run_groups.grid_hours(groups)
  if hours is None:
    return Finding(key, title, claim, None, ["no range × FoV grid cells in these rows"])
  verdicts, lines = [], [f"Grid cells at {hours:g} training hours, no fine-tuning."]
  for metric, label in METRICS:
    verdict, line = metric_check(
        run_groups.grid_stats(groups, metric, train_hours=hours), label)
    verdicts.append(verdict)
    lines.append(line)
  return Finding(key, title, claim, combine(verdicts), lines)


def range_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 1 (`CRITERIA["range"]`)."""
  return _grid_finding("range", groups, _range_metric)


def fov_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 2 (`CRITERIA["fov"]`)."""
  return _grid_finding("fov", groups, _fov_metric)


# ---- Geometric accuracy ---------------------------------------------------------

def geometry_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 3 (`CRITERIA["geometry"]`), on ADE."""
  title, claim = CLAIMS["geometry"]
  noisy = [g for s, g in groups.items()
           if not s.finetune and s.perception.is_geometric_only
           and not s.perception.is_av_grade and g.stat("ade").n]
  if not noisy:
    return Finding("geometry", title, claim, None,
                   ["no cell with positional or rotational noise only"])
  hours = min(g.setting.train_hours for g in noisy)
  noisy = [g for g in noisy if g.setting.train_hours == hours]
  av = run_groups.find_group(groups, hours, AV_GRADE, False)
  if av is None or not av.stat("ade").n:
    return Finding("geometry", title, claim, None,
                   [f"no AV-grade cell at {hours:g} h to compare the noisy cells with"])
  av_stat = av.stat("ade")
  lines = [f"AV-grade ({hours:g} h): ADE {fmt_stat(av_stat)}."]
  for group in sorted(noisy, key=lambda g: (g.setting.perception.iou,
                                            g.setting.perception.rotation_noise_deg)):
    stat = group.stat("ade")
    lines.append(f"{group.setting.perception.label()}: ADE {fmt_stat(stat)} "
                 f"(Δ vs AV-grade {fmt(stat.mean - av_stat.mean)})")
  noisiest = min(noisy, key=lambda g: (g.setting.perception.iou,
                                       -g.setting.perception.rotation_noise_deg))
  noisiest_stat = noisiest.stat("ade")
  geo = abs(noisiest_stat.mean - av_stat.mean)
  lines.append(f"Noisiest ({noisiest.setting.perception.label()}): |ΔADE| = "
               f"{fmt(geo)} m = {fmt(100.0 * geo)} cm (study: ~1 cm).")
  range_group = run_groups.find_group(groups, hours, Perception(20.0, 360.0, 1.0, 0.0),
                                      False)
  range_stat = range_group.stat("ade") if range_group else Stat(math.nan, math.nan, 0)
  if not range_stat.n:
    lines.append(f"No 20 m / 360° cell at {hours:g} h to compare with: run it (e.g. "
                 "the quality grid) into the same workdir.")
    return Finding("geometry", title, claim, None, lines)
  range_effect = range_stat.mean - av_stat.mean
  spread = max(av_stat.std, noisiest_stat.std, range_stat.std)
  if spread > abs(range_effect):
    verdict = INCONCLUSIVE
  elif geo < GEOMETRY_NEGLIGIBLE_FRACTION * range_effect:
    verdict = REPRODUCED
  elif geo < range_effect:
    verdict = PARTLY
  else:
    verdict = NOT_REPRODUCED
  lines.append(f"Range effect ADE(20 m / 360°) - ADE(AV-grade) = {fmt(range_effect)} "
               f"(20 m: {fmt_stat(range_stat)}); geo / range effect = "
               f"{fmt(geo / range_effect if range_effect else math.nan)}; seed "
               f"spread = {fmt(spread)} → {verdict}.")
  return Finding("geometry", title, claim, verdict, lines)


# ---- Fine-tuning -----------------------------------------------------------------

def _base_stat(groups, hours: float, perception: Perception, metric: str,
               finetuned: Group | None = None) -> Stat:
  """Metric of the model before fine-tuning: the FT runs' own, else the plain cell."""
  if finetuned is not None:
    stat = finetuned.stat(metric, before_finetune=True)
    if stat.n:
      return stat
  for finetune in (False, True):
    group = run_groups.find_group(groups, hours, perception, finetune)
    if group is not None:
      stat = group.base_stat(metric)
      if stat.n:
        return stat
  return Stat(math.nan, math.nan, 0)


def _finetune_metric(groups, finetuned: list[Group], metric: str, label: str):
  """(verdict, summary line, table rows) of one metric."""
  gaps_before, gaps_after, stds, table_rows = [], [], [], []
  for group in finetuned:
    setting = group.setting
    before = _base_stat(groups, setting.train_hours, setting.perception, metric, group)
    after = group.stat(metric)
    reference = _base_stat(groups, setting.train_hours, AV_GRADE, metric)
    if not (before.n and after.n and reference.n):
      continue
    gaps_before.append(before.mean - reference.mean)
    gaps_after.append(after.mean - reference.mean)
    stds += [before.std, after.std, reference.std]
    table_rows.append(
        f"| {setting.perception.label()} | {setting.train_hours:g} | {label} | "
        f"{fmt_stat(before)} | {fmt_stat(after)} | {fmt_stat(reference)} | "
        f"{fmt(gaps_before[-1])} → {fmt(gaps_after[-1])} |")
  if not gaps_before:
    return None, f"{label}: n/a", []
  gap_before, gap_after = float(np.mean(gaps_before)), float(np.mean(gaps_after))
  spread = max(stds)
  if spread > abs(gap_before):
    verdict = INCONCLUSIVE
  elif gap_before > 0 and gap_after < FINETUNE_CLOSED_FRACTION * gap_before:
    verdict = REPRODUCED
  elif gap_before > 0 and gap_after < gap_before:
    verdict = PARTLY
  else:
    verdict = NOT_REPRODUCED
  line = (f"{label}: mean gap to AV-grade over {len(gaps_before)} setting(s) "
          f"{fmt(gap_before)} before FT → {fmt(gap_after)} after (ratio "
          f"{fmt(gap_after / gap_before if gap_before else math.nan)}); seed "
          f"spread = {fmt(spread)} → {verdict}.")
  return verdict, line, table_rows


FINETUNE_TABLE_HEADER = (
    "| setting | hours | metric | before FT | after FT | AV-grade (no FT) | "
    "gap before → after |\n|---|---|---|---|---|---|---|")


def finetune_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 4 (`CRITERIA["finetune"]`), on ADE and collision rate."""
  title, claim = CLAIMS["finetune"]
  finetuned = [g for s, g in groups.items()
               if s.finetune and not s.perception.is_av_grade]
  if not finetuned:
    return Finding("finetune", title, claim, None,
                   ["no degraded cell with fine-tuning"])
  verdicts, lines, table_rows = [], [], []
  for metric, label in METRICS:
    verdict, line, rows = _finetune_metric(groups, finetuned, metric, label)
    verdicts.append(verdict)
    lines.append(line)
    table_rows += rows
  verdict = combine(verdicts)
  if verdict is None:
    return Finding("finetune", title, claim, None, [
        "no fine-tuned cell has both its base-model metrics and an AV-grade "
        "reference at its training hours"])
  table = "\n".join([FINETUNE_TABLE_HEADER] + table_rows)
  return Finding("finetune", title, claim, verdict, lines, table)


# ---- Quantity vs quality -----------------------------------------------------------

def _quantity_metric(comparison: run_groups.QuantityComparison, metric: str,
                     label: str):
  av_1x = comparison.av_1x.stat(metric)
  if not av_1x.n:
    return None, [f"{label}: n/a"]
  av_10x = comparison.av_10x.stat(metric) if comparison.av_10x else None
  lines = [f"{label}: AV-grade 1x ({comparison.hours_1x:g} h) {fmt_stat(av_1x)}; "
           f"AV-grade 10x {fmt_stat(av_10x) if av_10x else 'not run'}"]
  checks = []
  for perception, plain, finetuned in comparison.degraded:
    name = perception.label()
    stat = plain.stat(metric) if plain else None
    if stat is not None and stat.n:
      spread = max(av_1x.std, stat.std)
      checks.append(beats(av_1x.mean - stat.mean, spread))
      lines.append(f"{label}, {name} 10x {fmt_stat(stat)}: beats 1x AV-grade by "
                   f"{fmt(av_1x.mean - stat.mean)} (spread {fmt(spread)}) → "
                   f"{checks[-1]}")
    stat = finetuned.stat(metric) if finetuned else None
    if stat is None or not stat.n:
      continue
    if av_10x is None or not av_10x.n:
      lines.append(f"{label}, {name} 10x + FT {fmt_stat(stat)}: no 10x AV-grade "
                   "cell to compare with")
      continue
    gain = av_1x.mean - av_10x.mean
    gap = stat.mean - av_10x.mean
    spread = max(av_1x.std, av_10x.std, stat.std)
    if spread > abs(gain):
      checks.append(INCONCLUSIVE)
    elif gain > 0 and gap < QUANTITY_APPROACH_FRACTION * gain:
      checks.append(REPRODUCED)
    else:
      checks.append(NOT_REPRODUCED)
    lines.append(f"{label}, {name} 10x + FT {fmt_stat(stat)}: gap to 10x AV-grade "
                 f"{fmt(gap)} vs 1x→10x AV-grade gain {fmt(gain)} (spread "
                 f"{fmt(spread)}) → {checks[-1]}")
  verdict = combine(checks)
  lines.append(f"{label}: {verdict if verdict else 'n/a'}.")
  return verdict, lines


def quantity_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 5 (`CRITERIA["quantity"]`), on ADE and collision rate."""
  title, claim = CLAIMS["quantity"]
  comparison = run_groups.quantity_comparison(groups)
  if comparison is None:
    return Finding("quantity", title, claim, None,
                   ["no AV-grade cell with a degraded cell at ten times its hours"])
  verdicts, lines = [], []
  for metric, label in METRICS:
    verdict, metric_lines = _quantity_metric(comparison, metric, label)
    verdicts.append(verdict)
    lines += metric_lines
  return Finding("quantity", title, claim, combine(verdicts), lines)


# ---- Agent influence -------------------------------------------------------------

def _influential(histogram: dict) -> np.ndarray:
  return np.asarray(histogram["very"], np.float64) + np.asarray(
      histogram["slightly"], np.float64)


def distance_bins_within(edges: Sequence[float], limit_m: float) -> np.ndarray:
  """(D,) bool: distance bins (lower `edges`, last open) that end at <= limit_m."""
  upper = np.append(np.asarray(edges[1:], np.float64), np.inf)
  return upper <= limit_m


def distance_bins_beyond(edges: Sequence[float], limit_m: float) -> np.ndarray:
  """(D,) bool: distance bins starting at >= limit_m."""
  return np.asarray(edges, np.float64) >= limit_m


def bearing_bins_outside(edges_deg: Sequence[float], fov_deg: float) -> np.ndarray:
  """(K,) bool: bearing bins (lower edges [deg]) wholly outside a centred FoV."""
  lower = np.asarray(edges_deg, np.float64)
  width = lower[1] - lower[0] if lower.size > 1 else 360.0
  return (lower >= fov_deg / 2) | (lower + width <= -fov_deg / 2)


def influential_proportion(histogram: dict, bins: np.ndarray) -> float:
  """Influential / all agents over the selected bins (NaN if none observed)."""
  agents = np.asarray(histogram["agents"], np.float64)[bins].sum()
  return float(_influential(histogram)[bins].sum() / agents) if agents else math.nan


def _outside_check(av: Group, av_pooled: dict, model: Group, histogram_name: str,
                   bins: np.ndarray, where: str):
  pooled = run_groups.pooled_influence(model.rows)
  if pooled[histogram_name]["edges"] != av_pooled[histogram_name]["edges"]:
    raise ValueError(
        f"influence of cell(s) {', '.join(model.cells)}: {histogram_name}.edges "
        f"{pooled[histogram_name]['edges']} differ from the AV-grade cell(s) "
        f"{', '.join(av.cells)}' {av_pooled[histogram_name]['edges']}")
  p_av = influential_proportion(av_pooled[histogram_name], bins)
  p_model = influential_proportion(pooled[histogram_name], bins)
  per_run = [run_groups.metric_stat(
      influential_proportion(r["influence"][histogram_name], bins)
      for r in g.rows if r.get("influence")) for g in (av, model)]
  spread = max(s.std for s in per_run)
  name = model.setting.perception.label()
  if not (math.isfinite(p_av) and math.isfinite(p_model)):
    return None, f"{name} model: no agent {where}; n/a"
  verdict = beats(p_av - p_model, spread)
  return verdict, (f"{name} model: proportion of influential agents {where} "
                   f"{fmt(p_model)} vs AV-grade {fmt(p_av)} (spread {fmt(spread)}) "
                   f"→ {verdict}")


def influence_finding(groups: dict[Setting, Group]) -> Finding:
  """Finding 6 (`CRITERIA["influence"]`)."""
  title, claim = CLAIMS["influence"]
  with_influence = {s: g for s, g in groups.items()
                    if not s.finetune and any(r.get("influence") for r in g.rows)}
  av_hours = sorted(s.train_hours for s in with_influence if s.perception.is_av_grade)
  if not av_hours:
    return Finding("influence", title, claim, None,
                   ["no AV-grade cell with influence metrics"])
  av = run_groups.find_group(with_influence, av_hours[0], AV_GRADE, False)
  pooled = run_groups.pooled_influence(av.rows)
  distance, sector = pooled["by_distance"], pooled["by_sector"]
  influential = _influential(distance)
  total = influential.sum()
  lines = [f"AV-grade model ({av_hours[0]:g} h, {pooled['runs']} run(s)): "
           f"{int(distance['agents'].sum())} agents observed, {int(total)} "
           f"influential (very {int(distance['very'].sum())}, slightly "
           f"{int(distance['slightly'].sum())})."]
  checks = []
  if total:
    near_share = influential[distance_bins_within(distance["edges"],
                                                  INFLUENCE_NEAR_M)].sum() / total
    sector_counts = dict(zip(sector["edges"], _influential(sector)))
    sector_total = sum(sector_counts.values())
    shares = {k: (v / sector_total if sector_total else math.nan)
              for k, v in sector_counts.items()}
    checks += [
        REPRODUCED if near_share > INFLUENCE_MAJORITY else NOT_REPRODUCED,
        REPRODUCED if shares["front"] > max(shares["side"], shares["back"])
        else NOT_REPRODUCED,
        REPRODUCED if shares["back"] >= INFLUENCE_BEHIND_MIN_SHARE else NOT_REPRODUCED]
    lines.append(f"Share within {INFLUENCE_NEAR_M:g} m = {fmt(near_share)} (> "
                 f"{INFLUENCE_MAJORITY:g}?) → {checks[0]}")
    lines.append(f"Sector shares front / side / back = {fmt(shares['front'])} / "
                 f"{fmt(shares['side'])} / {fmt(shares['back'])}; front largest → "
                 f"{checks[1]}; back >= {INFLUENCE_BEHIND_MIN_SHARE:g} → {checks[2]}")
  else:
    checks += [NOT_REPRODUCED] * 3
    lines.append("No agent is influential: the AV-grade parts do not hold.")
  ran = {"range": False, "fov": False}
  for setting, model in with_influence.items():
    perception = setting.perception
    if (perception.is_av_grade or perception.iou != 1.0
        or perception.rotation_noise_deg != 0.0
        or not math.isclose(setting.train_hours, av_hours[0], rel_tol=1e-6)):
      continue
    if perception.range_m < math.inf:
      ran["range"] = True
      verdict, line = _outside_check(
          av, pooled, model, "by_distance",
          distance_bins_beyond(distance["edges"], perception.range_m),
          f"beyond {perception.range_m:g} m")
      checks.append(verdict)
      lines.append(line)
    if perception.fov_deg < 360.0:
      ran["fov"] = True
      verdict, line = _outside_check(
          av, pooled, model, "by_bearing",
          bearing_bins_outside(pooled["by_bearing"]["edges"], perception.fov_deg),
          f"outside {perception.fov_deg:g}°")
      checks.append(verdict)
      lines.append(line)
  untested = [f"no {kind}-limited model with influence metrics"
              for kind, done in ran.items() if not done]
  verdict = combine(checks)
  if untested:
    lines.append("Not tested: " + "; ".join(untested) + ".")
    if verdict == REPRODUCED:
      verdict = PARTLY
  return Finding("influence", title, claim, verdict, lines)


FINDINGS = (range_finding, fov_finding, geometry_finding, finetune_finding,
            quantity_finding, influence_finding)


def all_findings(groups: dict[Setting, Group]) -> list[Finding]:
  """Every finding, in the study's order (1-6)."""
  return [check(groups) for check in FINDINGS]
