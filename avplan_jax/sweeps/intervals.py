"""95 % confidence intervals of sweep metrics: over scenes, over seeds, on counts.

A sweep's numbers carry two kinds of noise: which validation scenes were drawn
(evaluation noise) and which seed trained the model (training noise). The frames
of one scene are not independent, so the evaluation noise is measured by
resampling *scenes*, never frames.

* Metrics and contrasts of cells (`contrast_interval`): a paired bootstrap
  over scenes and a t interval over seeds (cells as independent trainings,
  or with `pair_seeds` over the per-seed contrasts), added in quadrature; a
  level of cells (`level_interval`) is held at >= 0.
* Event rates of one cell (`rate_interval`): exact Poisson (Garwood).
* Proportions (`wilson_interval`, `proportion_difference_interval`): Wilson
  and Newcombe score intervals; pooled over seeds (`proportion_with_seeds`,
  `proportion_difference_with_seeds`) widened by the seeds' spread.

Each function's docstring gives the details.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from avplan_jax.sweeps import run_groups

# scipy.stats is imported inside the three functions that use it (_z,
# poisson_interval, t_quantile): it costs ~1 s of CPU, which every command
# importing the sweep runner (sweep, study, rerun_row) would pay at start-up,
# most of them without computing an interval.

LEVEL = 0.95
BOOTSTRAP_DRAWS = 2000
BOOTSTRAP_SEED = 0  # fixed: a report is the same every time it is written

# metric -> (evaluation part, numerator key, denominator keys in order of
# preference) in a row's per-scene sums; "reactive_" variants read the
# "reactive_closed_loop" part with the same keys.
PER_SCENE_SOURCES = {
    "ade": ("open_loop", "ade_sum", ("num_samples",)),
    "fde": ("open_loop", "fde_sum", ("num_samples",)),
    "collision_rate": (
        "closed_loop",
        "collisions",
        ("scene_steps", "simulated_steps"),
    ),
    "off_reference_rate": (
        "closed_loop",
        "off_reference",
        ("scene_steps", "simulated_steps"),
    ),
    "collision_rate_per_simulated_step": (
        "closed_loop",
        "collisions",
        ("simulated_steps",),
    ),
}
# rate metric -> (event count, denominators in order of preference) in a row's
# flat `metrics` ("steps" is the simulated-step count of older rows).
RATE_COUNTS = {
    "collision_rate": (
        "collisions",
        ("scene_steps", "simulated_steps", "steps"),
    ),
    "off_reference_rate": (
        "off_reference",
        ("scene_steps", "simulated_steps", "steps"),
    ),
    "collision_rate_per_simulated_step": (
        "collisions",
        ("simulated_steps", "steps"),
    ),
}
REACTIVE = "reactive_"


class Interval(NamedTuple):
  """An estimate with its 95 % interval.

  Attributes:
    estimate: the value (NaN if there is none).
    low, high: interval bounds (NaN if no part of the noise could be measured).
    seeds: fewest seeds of the cells it averages (0 = no value).
    scenes: validation scenes resampled (0 = scene noise not included).
    seed_noise: whether training (seed) noise is included (>= 2 seeds per cell).
    events: event count of a rate (-1 where not a count).
    paired_seeds: whether the seed part is over the per-seed contrasts
      (`contrast_interval(pair_seeds=True)`) rather than independent cells.
  """

  estimate: float
  low: float
  high: float
  seeds: int
  scenes: int = 0
  seed_noise: bool = False
  events: int = -1
  paired_seeds: bool = False

  @property
  def half_width(self) -> float:
    return (self.high - self.low) / 2.0

  @property
  def bounded(self) -> bool:
    return math.isfinite(self.low) and math.isfinite(self.high)

  def sign(self) -> int:
    """+1 if the interval lies above 0, -1 if below, 0 if it holds 0 (or NaN)."""
    if not self.bounded:
      return 0
    return 1 if self.low > 0 else (-1 if self.high < 0 else 0)


NO_VALUE = Interval(math.nan, math.nan, math.nan, 0)


def _z(level: float) -> float:
  from scipy import stats  # pylint: disable=import-outside-toplevel

  return float(stats.norm.ppf(0.5 + level / 2.0))


def wilson_interval(
    successes: float, trials: float, level: float = LEVEL
) -> tuple[float, float]:
  """Wilson score interval of a proportion; (NaN, NaN) with no trial.

  Proportions (influence fractions, `wilson_interval`) with the Wilson score
  interval, and differences of two proportions with Newcombe's hybrid score
  interval (`proportion_difference_interval`). Agents are counted as
  independent trials (agents of one sample are not; the intervals are the
  usual approximation).
  """
  if trials <= 0:
    return math.nan, math.nan
  z = _z(level)
  p = successes / trials
  centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
  half = (z / (1 + z * z / trials)) * math.sqrt(
      p * (1 - p) / trials + z * z / (4 * trials * trials)
  )
  return max(0.0, centre - half), min(1.0, centre + half)


def proportion_difference_interval(
    k1: float, n1: float, k2: float, n2: float, level: float = LEVEL
) -> Interval:
  """p1 - p2 (p = k / n) with Newcombe's hybrid score interval (his method 10)."""
  if n1 <= 0 or n2 <= 0:
    return NO_VALUE
  p1, p2 = k1 / n1, k2 / n2
  l1, u1 = wilson_interval(k1, n1, level)
  l2, u2 = wilson_interval(k2, n2, level)
  difference = p1 - p2
  low = difference - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
  high = difference + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
  return Interval(difference, low, high, seeds=1)


def seed_half_width(
    groups: Sequence[Sequence[float]],
    weights: Sequence[float],
    level: float = LEVEL,
) -> float:
  """Student-t half-width over seeds of sum_g w_g mean(groups[g]).

  Each group holds one value per seed of an independent cell (different
  trainings, not paired by seed): standard error sqrt(sum_g w_g^2 s_g^2 / n_g)
  with the per-group sample std s_g (ddof 1), times the t quantile with
  min(n_g) - 1 degrees of freedom. NaN if a group has fewer than 2 values.
  """
  counts = [len(g) for g in groups]
  if not counts or min(counts) < 2:
    return math.nan
  variance = sum(
      w**2 * float(np.var(g, ddof=1)) / len(g) for g, w in zip(groups, weights)
  )
  return t_quantile(min(counts) - 1, level) * math.sqrt(variance)


def shared_seeds(rows_of_terms: Sequence[Sequence[dict]]) -> list | None:
  """The seeds every term has exactly one row of, sorted; None unless every
  term's rows name distinct seeds (`seed`) and all terms name the same >= 2.
  """
  seed_sets = []
  for rows in rows_of_terms:
    seeds = [r.get("seed") for r in rows]
    if None in seeds or len(set(seeds)) != len(seeds):
      return None
    seed_sets.append(set(seeds))
  if not seed_sets or any(s != seed_sets[0] for s in seed_sets):
    return None
  return sorted(seed_sets[0]) if len(seed_sets[0]) >= 2 else None


def paired_seed_half_width(
    values_by_seed: Sequence[dict],
    weights: Sequence[float],
    seeds: Sequence,
    level: float = LEVEL,
) -> float:
  """Student-t half-width over seeds of the per-seed contrasts D_s.

  D_s = sum_g w_g values_by_seed[g][s]: the cells of one seed share its
  training world, initialisation, data order and draws, so what they share
  cancels in D_s. Half-width t_{n-1} sd(D_s) / sqrt(n) over the n seeds
  (sample std, ddof 1).
  """
  contrasts = [
      sum(w * values[s] for values, w in zip(values_by_seed, weights))
      for s in seeds
  ]
  n = len(contrasts)
  return (
      t_quantile(n - 1, level) * float(np.std(contrasts, ddof=1)) / math.sqrt(n)
  )


def _share_groups(counts: Sequence[Sequence[tuple[float, float]]]):
  """Per-seed shares k / n of each group (seeds without a trial left out)."""
  return [[k / n for k, n in group if n > 0] for group in counts]


def proportion_with_seeds(
    counts: Sequence[tuple[float, float]], level: float = LEVEL
) -> Interval:
  """A share pooled over seeds, (successes, trials) per seed: Wilson interval
  of the pooled counts (the sampling of agents) widened by the seed spread of
  the per-seed shares (`seed_half_width`), the two in quadrature on each side.

  One seed: the Wilson interval alone, `seed_noise` False.
  """
  successes = sum(k for k, _ in counts)
  trials = sum(n for _, n in counts)
  if trials <= 0:
    return NO_VALUE
  share = successes / trials
  low, high = wilson_interval(successes, trials, level)
  shares = _share_groups([counts])
  seed_part = seed_half_width(shares, [1.0], level)
  return _widened(
      Interval(share, low, high, len(shares[0])), seed_part, low=0.0, high=1.0
  )


def proportion_difference_with_seeds(
    first: Sequence[tuple[float, float]],
    second: Sequence[tuple[float, float]],
    level: float = LEVEL,
) -> Interval:
  """p1 - p2 of shares pooled over seeds ((successes, trials) per seed of two
  independent cells): Newcombe's interval of the pooled counts widened in
  quadrature by the seed spread of the per-seed shares (`seed_half_width`)."""
  k1, n1 = (sum(c[i] for c in first) for i in (0, 1))
  k2, n2 = (sum(c[i] for c in second) for i in (0, 1))
  pooled = proportion_difference_interval(k1, n1, k2, n2, level)
  if not math.isfinite(pooled.estimate):
    return pooled
  shares = _share_groups([first, second])
  seed_part = seed_half_width(shares, [1.0, -1.0], level)
  return _widened(pooled._replace(seeds=min(len(g) for g in shares)), seed_part)


def _widened(
    interval: Interval,
    seed_part: float,
    low: float = -math.inf,
    high: float = math.inf,
) -> Interval:
  """`interval` with a seed half-width added in quadrature on each side, held
  within [low, high]; unchanged (seed_noise False) if `seed_part` is NaN."""
  if not math.isfinite(seed_part):
    return interval
  e = interval.estimate
  return interval._replace(
      low=max(low, e - math.hypot(e - interval.low, seed_part)),
      high=min(high, e + math.hypot(interval.high - e, seed_part)),
      seed_noise=True,
  )


def poisson_interval(events: int, level: float = LEVEL) -> tuple[float, float]:
  """Exact (Garwood) interval of a Poisson mean from an observed count."""
  from scipy import stats  # pylint: disable=import-outside-toplevel

  alpha = 1.0 - level
  low = 0.0 if events == 0 else float(stats.chi2.ppf(alpha / 2, 2 * events)) / 2
  high = float(stats.chi2.ppf(1 - alpha / 2, 2 * events + 2)) / 2
  return low, high


def t_quantile(dof: int, level: float = LEVEL) -> float:
  from scipy import stats  # pylint: disable=import-outside-toplevel

  return float(stats.t.ppf(0.5 + level / 2.0, dof))


def _split_reactive(metric: str) -> tuple[str, str]:
  if metric.startswith(REACTIVE):
    return REACTIVE, metric[len(REACTIVE) :]
  return "", metric


def _first_present(values: dict, keys: Sequence[str]):
  for key in keys:
    if values.get(key) is not None:
      return values[key]
  return None


def is_rate(metric: str) -> bool:
  """Whether `metric` is an event rate (collisions, off-reference) per step."""
  return _split_reactive(metric)[1] in RATE_COUNTS


def rate_counts(
    row: dict, metric: str, section: str = "metrics"
) -> tuple[float, float] | None:
  """(events, denominator) of a rate metric in one row's `section`, or None."""
  prefix, base = _split_reactive(metric)
  if base not in RATE_COUNTS:
    raise ValueError(
        f"rate_counts: {metric!r} is not a rate metric; known: "
        f"{sorted(RATE_COUNTS)}"
    )
  event_key, denominators = RATE_COUNTS[base]
  values = row.get(section) or {}
  events = values.get(prefix + event_key)
  exposure = _first_present(values, [prefix + k for k in denominators])
  if events is None or exposure is None:
    return None
  return float(events), float(exposure)


def rate_interval(
    rows: Sequence[dict],
    metric: str,
    level: float = LEVEL,
    before_finetune: bool = False,
) -> Interval:
  """Events / denominator summed over `rows` (seeds), Garwood interval.

  * Event rates of one cell: collisions and off-reference
    events summed over seeds, over the summed denominator (all steps of the
    evaluated scenes, "scene_steps", or the simulated steps where rows predate
    it), with the exact Poisson (Garwood) interval of the count.
    `before_finetune`: the counts of the model before fine-tuning
    (`metrics_before_finetune`).
  """
  section = _section(before_finetune)
  counts = [
      c
      for c in (rate_counts(r, metric, section) for r in rows)
      if c is not None
  ]
  if not counts:
    return NO_VALUE
  events = int(round(sum(c[0] for c in counts)))
  exposure = sum(c[1] for c in counts)
  if exposure <= 0:
    return NO_VALUE
  low, high = poisson_interval(events, level)
  return Interval(
      events / exposure,
      low / exposure,
      high / exposure,
      seeds=len(counts),
      events=events,
  )


def per_scene_arrays(row: dict, metric: str, before_finetune: bool = False):
  """(scene ids (S,), numerators (S,), denominators (S,)) of a row, or None.

  Raises:
    ValueError: the arrays have different lengths (names the run).
  """
  prefix, base = _split_reactive(metric)
  if base not in PER_SCENE_SOURCES:
    return None
  part, numerator, denominators = PER_SCENE_SOURCES[base]
  section = row.get(
      "per_scene_before_finetune" if before_finetune else "per_scene"
  )
  section = section or {}
  # A reactive variant is either its own part ("reactive_closed_loop") with the
  # plain keys, or prefixed keys ("reactive_collisions") in the plain part.
  sums = section.get(prefix + part)
  if not sums and prefix:
    sums = section.get(part)
    numerator = prefix + numerator
    denominators = tuple(prefix + d for d in denominators)
  if not sums:
    return None
  denominator = _first_present(sums, denominators)
  if denominator is None or sums.get(numerator) is None:
    return None
  arrays = (
      np.asarray(sums["scene_index"], np.int64),
      np.asarray(sums[numerator], np.float64),
      np.asarray(denominator, np.float64),
  )
  if len({a.shape for a in arrays}) != 1:
    raise ValueError(
        f"result row {row.get('run')!r}: per-scene {prefix + part} "
        f"arrays differ in length {[a.shape for a in arrays]}"
    )
  return arrays


class Term(NamedTuple):
  """One cell of a contrast: weight x (mean over its rows' metric)."""

  weight: float
  rows: tuple[dict, ...]
  before_finetune: bool = False


def merge_terms(terms: Sequence[Term]) -> list[Term]:
  """Terms of the same cell (same rows, same model) summed into one, so a cell
  that enters a contrast twice is not counted as two independent trainings."""
  merged: dict = {}
  for term in terms:
    key = (tuple(id(r) for r in term.rows), term.before_finetune)
    if key in merged:
      merged[key] = merged[key]._replace(
          weight=merged[key].weight + term.weight
      )
    else:
      merged[key] = term
  return list(merged.values())


def events_of(terms: Sequence[Term], metric: str) -> int:
  """Events (e.g. collisions) summed over the rows of the terms (each cell once)."""
  total = 0.0
  for term in merge_terms(terms):
    for row in term.rows:
      counts = rate_counts(row, metric, _section(term.before_finetune))
      total += counts[0] if counts else 0.0
  return int(round(total))


def _section(before_finetune: bool) -> str:
  return "metrics_before_finetune" if before_finetune else "metrics"


def _term_values(term: Term, metric: str) -> list[tuple[dict, float]]:
  section = _section(term.before_finetune)
  pairs = [(r, run_groups.metric_value(r, metric, section)) for r in term.rows]
  return [(r, v) for r, v in pairs if math.isfinite(v)]


def _scene_offsets(
    terms: Sequence[Term],
    used: list[list[dict]],
    metric: str,
    draws: int,
    level: float,
):
  """(d_low, d_high, scenes) of the paired scene bootstrap, or None."""
  arrays = []
  for term, rows in zip(terms, used):
    term_arrays = [
        per_scene_arrays(r, metric, term.before_finetune) for r in rows
    ]
    if any(a is None for a in term_arrays):
      return None
    arrays.append(term_arrays)
  scene_ids = np.unique(np.concatenate([a[0] for t in arrays for a in t]))
  num_scenes = scene_ids.size
  if num_scenes < 2:
    return None
  rng = np.random.default_rng(BOOTSTRAP_SEED)
  weights = rng.multinomial(
      num_scenes, np.full(num_scenes, 1.0 / num_scenes), size=draws
  ).astype(
      np.float64
  )  # (B, S)
  weights = np.concatenate(
      [np.ones((1, num_scenes)), weights]
  )  # draw 0 = as is
  contrast = np.zeros(draws + 1)
  for term, term_arrays in zip(terms, arrays):
    ratios = []
    for ids, numerator, denominator in term_arrays:
      columns = np.searchsorted(scene_ids, ids)
      num = weights[:, columns] @ numerator
      den = weights[:, columns] @ denominator
      with np.errstate(invalid="ignore", divide="ignore"):
        ratios.append(np.where(den > 0, num / den, np.nan))
    contrast += term.weight * np.mean(ratios, axis=0)
  full, drawn = contrast[0], contrast[1:]
  drawn = drawn[np.isfinite(drawn)]
  if not math.isfinite(full) or drawn.size < draws // 2:
    return None
  tail = 100.0 * (1.0 - level) / 2.0
  low, high = np.percentile(drawn, [tail, 100.0 - tail])
  return max(full - low, 0.0), max(high - full, 0.0), num_scenes


def _poisson_offsets(
    terms: Sequence[Term], used: list[list[dict]], metric: str, level: float
):
  """(h, h, 0): the Poisson (normal approximation) half-width of a rate contrast,
  the evaluation part where rows have no per-scene counts; None without counts.
  Var(mean rate of a cell) = sum_s k_s / E_s^2 / n^2 over its n seeds."""
  variance = 0.0
  for term, rows in zip(terms, used):
    counts = [
        rate_counts(r, metric, _section(term.before_finetune)) for r in rows
    ]
    if any(c is None or c[1] <= 0 for c in counts):
      return None
    variance += (
        term.weight**2 * sum(k / e**2 for k, e in counts) / len(rows) ** 2
    )
  half = _z(level) * math.sqrt(variance)
  return half, half, 0


def contrast_interval(
    terms: Sequence[Term],
    metric: str,
    level: float = LEVEL,
    draws: int = BOOTSTRAP_DRAWS,
    pair_seeds: bool = False,
) -> Interval:
  """Interval of sum_c w_c M_c (M_c: cell c's mean over its seeds of `metric`).

  Scenes (paired bootstrap) and seeds (t interval) as below.
  NaN estimate if a cell has no finite value; NaN bounds if neither scenes nor
  seeds can be measured.

  Open-loop metrics and contrasts: a metric of a result row is a ratio of
  per-scene sums (ADE = sum of sample ADEs / samples, summed over scenes;
  collision rate = collisions / scene steps), stored in the row's `per_scene`
  (see `workflows.sweep_runner.per_scene_sums`). A *contrast* is a weighted sum
  of cells, sum_c w_c M_c, where M_c is cell c's mean over its seeds (one cell
  with weight 1 is the cell's own interval; the findings test differences).

  - Scenes: a paired bootstrap. Every cell of every seed was evaluated on the
    same validation scenes, so each of `BOOTSTRAP_DRAWS` draws resamples the
    scenes once (with replacement, multinomial weights) and applies the same
    weights to every row: shared scene difficulty cancels in a difference. The
    draws' 2.5 / 97.5 percentiles give the scene part (offsets from the
    full-sample value, so the row's own metric stays the centre).
  - Seeds: cells are different trainings, treated as independent (not paired
    by seed; conservative when same-seed models are alike): standard error
    sqrt(sum_c w_c^2 s_c^2 / n_c) with the per-seed sample std s_c (ddof 1),
    times Student's t quantile with min(n_c) - 1 degrees of freedom. It needs
    n_c >= 2 for every cell; with one seed it is unmeasured (`seed_noise`
    False). With `pair_seeds`, where every cell has one row for each of the
    same seeds (`shared_seeds`), the seed part is instead the t interval of
    the per-seed contrasts (`paired_seed_half_width`, n - 1 degrees of
    freedom), and the interval says so (`paired_seeds`); otherwise it stays
    as above.
  - The two are independent sources, so their half-widths add in quadrature
    on each side: low = e - sqrt(d_low^2 + h_seed^2),
    high = e + sqrt(d_high^2 + h_seed^2). A part that cannot be measured (no
    per-scene data in old rows, one seed) is left out and the interval says so
    (`scenes` = 0, `seed_noise`); for event rates without per-scene counts the
    scene part is replaced by the Poisson variance of the summed counts (normal
    approximation).
  """
  terms = merge_terms(terms)
  used = [_term_values(t, metric) for t in terms]
  if not terms or any(not u for u in used):
    return NO_VALUE
  estimate = sum(
      t.weight * float(np.mean([v for _, v in u])) for t, u in zip(terms, used)
  )
  counts = [len(u) for u in used]
  seed_noise = min(counts) >= 2
  h_seed = 0.0
  seeds = (
      shared_seeds([[r for r, _ in u] for u in used]) if pair_seeds else None
  )
  if seeds is not None:
    h_seed = paired_seed_half_width(
        [{r["seed"]: v for r, v in u} for u in used],
        [t.weight for t in terms],
        seeds,
        level,
    )
  elif seed_noise:
    h_seed = seed_half_width(
        [[v for _, v in u] for u in used], [t.weight for t in terms], level
    )
  scene_part = _scene_offsets(
      terms, [[r for r, _ in u] for u in used], metric, draws, level
  )
  if scene_part is None and is_rate(metric):
    scene_part = _poisson_offsets(
        terms, [[r for r, _ in u] for u in used], metric, level
    )
  if scene_part is None and not seed_noise:
    return Interval(estimate, math.nan, math.nan, min(counts))
  d_low, d_high, scenes = scene_part if scene_part else (0.0, 0.0, 0)
  return Interval(
      estimate,
      estimate - math.hypot(d_low, h_seed),
      estimate + math.hypot(d_high, h_seed),
      min(counts),
      scenes,
      seed_noise,
      paired_seeds=seeds is not None,
  )


def level_interval(terms: Sequence[Term], metric: str) -> Interval:
  """The interval of a level (a mean of cells, every weight > 0), its low
  bound held at 0.

  One cell (its terms merge into one of weight 1) gets the cell's own interval,
  `metric_interval`, so a number has one interval wherever it is shown (an
  event rate: Garwood on its counts). A mean of several cells gets
  `contrast_interval`. Every sweep metric (ADE, FDE, event rates, shares) is
  >= 0, so a level is too; the symmetric seed term can still reach below 0
  when the seeds spread widely against a small mean (a collision rate over 3
  seeds), and a bound no model can have says nothing. Contrasts (any weight <
  0) are not levels: they are refused here, as their sign is the finding.
  """
  if any(t.weight <= 0 for t in terms):
    raise ValueError(
        "level_interval: weights must be > 0 (a level), got "
        f"{[t.weight for t in terms]}; use contrast_interval for contrasts"
    )
  merged = merge_terms(terms)
  if len(merged) == 1 and math.isclose(merged[0].weight, 1.0):
    return metric_interval(merged[0].rows, metric, merged[0].before_finetune)
  return _held_at_zero(contrast_interval(terms, metric))


def _held_at_zero(interval: Interval) -> Interval:
  if interval.low < 0.0:
    return interval._replace(low=0.0)
  return interval


def metric_interval(
    rows: Sequence[dict], metric: str, before_finetune: bool = False
) -> Interval:
  """A cell's interval, the one every view of the cell shows: Garwood
  (`rate_interval`) for rate metrics with counts (of the final model, or of
  the model before fine-tuning), else the scene-and-seed `contrast_interval`
  of the cell, its low bound held at 0."""
  _, base = _split_reactive(metric)
  if base in RATE_COUNTS:
    rate = rate_interval(rows, metric, before_finetune=before_finetune)
    if math.isfinite(rate.estimate):
      return rate
  return _held_at_zero(
      contrast_interval([Term(1.0, tuple(rows), before_finetune)], metric)
  )
