"""The second edition's findings page: RESULTS/second_edition/FINDINGS.md.

The second edition (`configs/sweeps/second_edition.py`) runs the study's six
experiments again at a new scale, in priority groups a time budget may cut
whole. Its page is written from the plan and the budget it was given
(`EditionPlan`), not from prose written by hand:

* what changed from the first edition (`Design` of each; budget and cut);
* per finding: "not run in this edition: cut by the budget (group X)" when a
  group it needs was cut, "pending: N of M runs" while a run of its kept
  groups lacks its row, and only then its verdict (the sweeps' own check,
  `study_findings.SOURCES`, on those rows alone), with every check's interval
  and minimum detectable effect;
* once the edition is closed (`Closure`), each finding is read from the
  cells it has, and its section names those not reached;
* how each verdict moved from the first edition's (`FIRST_EDITION_VERDICTS`,
  checked by the tests against the first edition's page).

Remade after every published part and by `python -m experiments.study --plan
second_edition --rewrite_reports`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from typing import Mapping, Optional, Sequence

from avplan_jax.evaluation import report
from avplan_jax.sweeps import budget as budget_lib
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import parts as parts_lib
from avplan_jax.sweeps import power
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.workflows import study
from avplan_jax.workflows import study_budget
from avplan_jax.workflows import study_findings
from avplan_jax.workflows import sweep_runner as runner
from configs.sweeps import second_edition

FINDINGS_FILE = study_findings.FINDINGS_FILE
# The budget a sitting was given, kept beside the rows so that a rewrite
# without --budget_hours says what that sitting cut.
BUDGET_FILE = "budget.json"
# Written when the edition stops for good with kept runs still to make.
CLOSED_FILE = "closed.json"


@dataclasses.dataclass(frozen=True)
class Design:
  """What an edition's base runs were: the header compares two of these.

  Attributes:
    train_hours: training data of every base model (hours of driving).
    sgd_steps: SGD steps of a base model.
    epochs: passes over its training set (sgd_steps / steps per epoch).
    seeds: the run seeds of every cell.
    world_seeds: "shared" (one training world for every seed) or "per_run".
    closed_loop_agents: the closed loop's other agents ("both": log replay
      and reactive; "log_replay").
    criteria_edition: the verdict criteria (`findings.CRITERIA_EDITION`).
  """

  train_hours: float
  sgd_steps: int
  epochs: float
  seeds: tuple[int, ...]
  world_seeds: str
  closed_loop_agents: str
  criteria_edition: int


def steps_per_epoch(config) -> int:
  """SGD steps of one epoch of `config`'s training set, as `sweeps/cost.py`
  counts its samples (hours x frames per hour / frame stride / batch)."""
  samples = config.data.train_hours * cost.FRAMES_PER_HOUR
  samples /= config.data.frame_stride
  return int(math.floor(samples / config.train.batch_size))


def design_of(config, seeds: Sequence[int], criteria_edition: int) -> Design:
  """The `Design` of base runs made with `config` (a resolved run config)."""
  per_epoch = steps_per_epoch(config)
  steps = config.train.epochs * per_epoch
  if config.train.max_steps > 0:  # `train.phases.total_steps`' cap
    steps = min(steps, config.train.max_steps)
  return Design(
      train_hours=float(config.data.train_hours),
      sgd_steps=int(steps),
      epochs=steps / per_epoch,
      seeds=tuple(int(s) for s in seeds),
      world_seeds=str(config.data.world_seeds),
      closed_loop_agents=str(config.eval.closed_loop_agents),
      criteria_edition=int(criteria_edition),
  )


# The first edition (results/ up to the second edition's rows; git history
# after), as its rows and page say: `tests/workflows/test_edition_findings.py`
# checks these against them while they are in results/. Its base models
# trained 3 epochs of 0.25 h (93 steps each), on one world for all seeds;
# its closed loop ran log replay and reactive agents.
FIRST_EDITION_DESIGN = Design(
    train_hours=0.25,
    sgd_steps=279,
    epochs=3.0,
    seeds=(0, 1, 2),
    world_seeds="shared",
    closed_loop_agents="both",
    criteria_edition=findings.FIRST_EDITION,
)
# Its runs and their part wall time (results/<sweep>/parts.csv, the four
# sweeps the findings read), and its verdicts (results/FINDINGS.md).
FIRST_EDITION_RUNS = 156
FIRST_EDITION_WALL_HOURS = 9.6
FIRST_EDITION_VERDICTS = {
    "range": findings.CONTRADICTED,
    "fov": findings.INCONCLUSIVE,
    "geometry": findings.INCONCLUSIVE,
    "finetune": findings.INCONCLUSIVE,
    "quantity": findings.INCONCLUSIVE,
    "influence": findings.INCONCLUSIVE,
}


@dataclasses.dataclass(frozen=True)
class Budget:
  """The time budget a sitting cut the plan to (`sweeps/budget.py`).

  Attributes:
    hours: the budget.
    train_step_s: the seconds per SGD step its estimate used.
    choices: every priority group, highest first: runs, estimated seconds
      (what it adds to the groups kept above it), kept or cut.
  """

  hours: float
  train_step_s: float
  choices: tuple[budget_lib.GroupChoice, ...]

  def cut(self) -> list[str]:
    """The groups the budget cut, in priority order."""
    return [c.name for c in self.choices if not c.kept]

  def to_json(self) -> dict:
    return {
        "hours": self.hours,
        "train_step_s": self.train_step_s,
        "choices": [dataclasses.asdict(c) for c in self.choices],
    }

  @classmethod
  def from_json(cls, data: Mapping) -> "Budget":
    return cls(
        float(data["hours"]),
        float(data["train_step_s"]),
        tuple(budget_lib.GroupChoice(**c) for c in data["choices"]),
    )


def save_budget(results_root: str, budget: Budget) -> str:
  """Writes RESULTS/budget.json (atomically); returns its path."""
  os.makedirs(results_root, exist_ok=True)
  path = os.path.join(results_root, BUDGET_FILE)
  tmp = f"{path}.tmp.{os.getpid()}"
  with open(tmp, "w", encoding="utf-8") as f:
    json.dump(budget.to_json(), f, indent=1)
  os.replace(tmp, path)
  return path


def load_budget(results_root: str) -> Optional[Budget]:
  """The budget a sitting recorded in RESULTS (None if none did)."""
  path = os.path.join(results_root, BUDGET_FILE)
  if not os.path.exists(path):
    return None
  with open(path, encoding="utf-8") as f:
    return Budget.from_json(json.load(f))


def check_same_cut(
    recorded: Optional[Budget], budget: Budget, path: str
) -> None:
  """Raises ValueError when `budget` cuts other groups than the budget the
  edition's sittings recorded at `path` (None: nothing recorded yet).

  The sittings ran the recorded plan; a later command that prices the groups
  with other rates or another --budget_hours would otherwise rewrite which
  groups the edition kept, and the page would no longer say what was run.
  """
  if recorded is None or recorded.cut() == budget.cut():
    return
  raise ValueError(
      f"{path}: the edition's sittings cut {recorded.cut() or 'nothing'} at "
      f"{recorded.hours:g} h; this command's budget ({budget.hours:g} h, "
      f"{budget.train_step_s:g} s per SGD step) cuts "
      f"{budget.cut() or 'nothing'}. Leave out --budget_hours to write the "
      "page against the recorded plan, or remove the file to plan anew."
  )


@dataclasses.dataclass(frozen=True)
class Closure:
  """The edition stopped for good before every kept run had its row.

  While an edition is open a finding with a run still to make is pending;
  once closed there is nothing more to wait for, so each finding is read
  from the rows it has (the runs not reached are cut, as a budget cuts a
  group, and the page names them).

  Attributes:
    closed_at: when (UTC, ISO 8601).
    reason: why, in words (e.g. "the sittings reached the edition's 24 h").
  """

  closed_at: str
  reason: str


def save_closure(results_root: str, closure: Closure) -> str:
  """Writes RESULTS/closed.json (atomically); returns its path."""
  os.makedirs(results_root, exist_ok=True)
  path = os.path.join(results_root, CLOSED_FILE)
  tmp = f"{path}.tmp.{os.getpid()}"
  with open(tmp, "w", encoding="utf-8") as f:
    json.dump(dataclasses.asdict(closure), f, indent=1)
  os.replace(tmp, path)
  return path


def load_closure(results_root: str) -> Optional[Closure]:
  """The closure recorded in RESULTS (None while the edition is open).

  Raises:
    ValueError: naming the file, when it lacks a field or is not JSON.
  """
  path = os.path.join(results_root, CLOSED_FILE)
  if not os.path.exists(path):
    return None
  try:
    with open(path, encoding="utf-8") as f:
      data = json.load(f)
    return Closure(str(data["closed_at"]), str(data["reason"]))
  except (json.JSONDecodeError, KeyError, TypeError) as error:
    raise ValueError(
        f"{path}: not an edition closure (want closed_at and reason): {error!r}"
    ) from error


@dataclasses.dataclass(frozen=True)
class EditionPlan:
  """What the page is written against.

  Attributes:
    design: the edition's `Design`.
    groups: (group name, its parts), in priority order.
    finding_groups: {finding key: (groups it needs, groups it reads where
      kept)}; a finding whose needed group is cut is not run, one whose
      optional group is cut is read without it (and says so).
    budget: the sitting's budget; None = the one RESULTS recorded, or none.
  """

  design: Design
  groups: tuple[tuple[str, tuple[parts_lib.Part, ...]], ...]
  finding_groups: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]]
  budget: Optional[Budget] = None


def second_edition_plan(
    preset: str = second_edition.BASE_PRESET,
    scale: second_edition.Scale = second_edition.SCALE,
    budget: Optional[Budget] = None,
) -> EditionPlan:
  """The second edition's `EditionPlan` at `scale`, from its plan config."""
  return EditionPlan(
      design=design_of(
          second_edition.base_config(preset, scale),
          second_edition.SEEDS,
          second_edition.CRITERIA_EDITION,
      ),
      groups=tuple(
          (name, tuple(group))
          for name, group in second_edition.groups(preset, scale)
      ),
      finding_groups=second_edition.FINDING_GROUPS,
      budget=budget,
  )


# What a finding's status says where it has no verdict.
CUT = "not run in this edition"
PENDING = "pending"
NOT_REACHED = "not reached"


@dataclasses.dataclass(frozen=True)
class Status:
  """One finding in this edition.

  Attributes:
    key: the finding ("range", ...).
    title: its heading.
    cut: the groups it needs that the budget cut (then it is not run).
    cut_optional: groups it reads where kept, which the budget cut.
    done: runs of its kept groups with their row.
    planned: runs of its kept groups.
    finding: its checks and verdict; None while cut or pending.
    rows: the rows it was read from.
    not_reached: cells of its kept groups with runs lacking rows when the
      edition closed ("cell" or "cell (k of n seeds)"), in plan order.
    closed: the edition is closed (`Closure`).
  """

  key: str
  title: str
  cut: tuple[str, ...]
  cut_optional: tuple[str, ...]
  done: int
  planned: int
  finding: Optional[findings.Finding] = None
  rows: int = 0
  not_reached: tuple[str, ...] = ()
  closed: bool = False

  def text(self) -> str:
    """The finding's status: "not run in this edition: cut by the budget
    (group X)", "pending: N of M runs", "not reached: ..." (closed before
    its runs, or before the cells its checks read), or its verdict ("not
    testable" where no check can run; "(N of M runs)" after it where the
    edition closed first)."""
    if self.cut:
      noun = "group" if len(self.cut) == 1 else "groups"
      return f"{CUT}: cut by the budget ({noun} {', '.join(self.cut)})"
    if self.finding is None and self.closed:
      return (
          f"{NOT_REACHED}: the edition closed before any of its "
          f"{self.planned} runs"
      )
    if self.finding is None:
      return f"{PENDING}: {self.done} of {self.planned} runs"
    if self.unreached():
      return (
          f"{NOT_REACHED}: the edition closed before the cells its checks "
          f"read ({self.done} of {self.planned} runs)"
      )
    if self.done < self.planned:  # closed first: say on how much
      return f"{self.verdict()} ({self.done} of {self.planned} runs)"
    return self.verdict()

  def unreached(self) -> bool:
    """Closed with runs unmade and no check could run on the rest (e.g. the
    fine-tuning finding with only its base cells): not reached, not a
    verdict of "not testable"."""
    return (
        self.closed
        and self.done < self.planned
        and (self.finding is None or self.finding.verdict is None)
    )

  def verdict(self) -> str:
    """The verdict alone ("not testable" where no check can run)."""
    return self.finding.verdict or "not testable"


def _checked_groups(plan: EditionPlan) -> dict[str, tuple]:
  names = {name for name, _ in plan.groups}
  for key, (needed, optional) in plan.finding_groups.items():
    unknown = sorted(set(needed + optional) - names)
    if unknown:
      raise ValueError(f"finding {key!r}: no priority group {unknown}")
  return dict(plan.groups)


def not_reached_cells(missing: Sequence[tuple[str, int]]) -> tuple[str, ...]:
  """Names of the cells with runs lacking rows, in order of first mention:
  "cell" when none of its runs has a row, else "cell (k of n seeds, left
  out)": a closed edition reads whole cells only.

  Args:
    missing: (cell, 1 if its run lacks a row else 0) per planned run.
  """
  lacking, total = {}, {}
  for cell, lacks in missing:
    total[cell] = total.get(cell, 0) + 1
    lacking[cell] = lacking.get(cell, 0) + lacks
  names = []
  for cell, lacks in lacking.items():
    if not lacks:
      continue
    have = total[cell] - lacks
    names.append(
        cell
        if not have
        else f"{cell} ({have} of {total[cell]} seeds, left out)"
    )
  return tuple(names)


def finding_status(
    results_root: str,
    plan: EditionPlan,
    budget: Optional[Budget],
    closure: Optional[Closure] = None,
) -> list[Status]:
  """Each finding's `Status`, in `study_findings.SOURCES` order.

  A finding is read (its check from SOURCES, under the plan's criteria
  edition) only when every run of its kept groups has a row made by exactly
  its config (`sweep_runner.finished_row`) in RESULTS/<part>/, and from
  those rows alone. Once the edition is closed it is read from the cells
  whose every run has its row (cells, not seeds, are cut: a cell with some
  seeds would narrow every check it enters to those seeds), and its
  `Status.not_reached` names the others.
  """
  parts_of = _checked_groups(plan)
  cut = set(budget.cut()) if budget is not None else set()
  closed = closure is not None
  out = []
  for key, check, _ in study_findings.SOURCES:
    needed, optional = plan.finding_groups[key]
    title = findings.CLAIMS[key][0]
    missing = tuple(g for g in needed if g in cut)
    skipped = tuple(g for g in optional if g in cut)
    if missing:
      out.append(Status(key, title, missing, skipped, 0, 0, closed=closed))
      continue
    kept = [g for g in needed + optional if g not in cut]
    found = []  # (cell, its run's row or None) per planned run
    for group in kept:
      for part in parts_of[group]:
        folder = os.path.join(results_root, part.name)
        for run in study.part_runs(part):
          found.append((run.cell, runner.finished_row(folder, run)))
    planned = len(found)
    unmade = not_reached_cells([(c, row is None) for c, row in found])
    if not closed:
      rows = [row for _, row in found if row is not None]
      if len(rows) < planned:
        out.append(Status(key, title, (), skipped, len(rows), planned))
        continue
    else:
      whole = {c for c, _ in found} - {c for c, row in found if row is None}
      rows = [row for c, row in found if c in whole]
      if not rows:
        out.append(
            Status(
                key,
                title,
                (),
                skipped,
                0,
                planned,
                not_reached=unmade,
                closed=True,
            )
        )
        continue
    finding = check(
        run_groups.group_by_setting(rows), plan.design.criteria_edition
    )
    out.append(
        Status(
            key,
            title,
            (),
            skipped,
            len(rows),
            planned,
            finding,
            len(rows),
            not_reached=unmade,
            closed=closed,
        )
    )
  return out


def detectable_effect(check: findings.Check) -> str:
  """The check's minimum detectable effect with its unit (`findings.mde_of`:
  80 % power at the interval's level), "n/a" where it has none: untested,
  one seed, no interval, or not measurable at this scale."""
  if check.verdict in (None, findings.NOT_MEASURABLE):
    return "n/a"
  mde = findings.mde_of(check)
  if not math.isfinite(mde):
    return "n/a"
  return f"{findings.fmt(mde)}{findings.UNITS.get(check.metric, '')}"


def deciding_check(finding: findings.Finding) -> Optional[findings.Check]:
  """The check a finding's verdict rests on: the first whose verdict is the
  finding's (an inconclusive finding: its first inconclusive or untested
  check); None if it has no check."""
  wanted = {finding.verdict}
  if finding.verdict == findings.INCONCLUSIVE:
    wanted |= {None, findings.NOT_MEASURABLE}
  return next((c for c in finding.checks if c.verdict in wanted), None)


def moved(first: str, status: Status) -> str:
  """How the verdict moved from the first edition's `first`."""
  if status.cut or status.unreached():
    return "not run"
  if status.finding is None:
    return "not yet"
  second = status.verdict()
  return "unchanged" if second == first else f"{first} → {second}"


def _design_rows(first: Design, second: Design) -> list[str]:
  def seeds(design):
    return f"{len(design.seeds)} ({', '.join(map(str, design.seeds))})"

  worlds = {
      "shared": "one training world for every seed",
      "per_run": "a training world per run seed",
  }
  agents = {
      "both": "log replay and reactive agents",
      "log_replay": "log replay",
      "reactive": "reactive agents",
  }
  rows = [
      ("training data per base model", lambda d: f"{d.train_hours:g} h"),
      ("SGD steps per base model", lambda d: f"{d.sgd_steps:,}"),
      ("epochs", lambda d: f"{d.epochs:.3g}"),
      ("seeds per cell", seeds),
      ("training worlds", lambda d: worlds.get(d.world_seeds, d.world_seeds)),
      (
          "closed-loop agents",
          lambda d: agents.get(d.closed_loop_agents, d.closed_loop_agents),
      ),
      ("verdict criteria", lambda d: f"edition {d.criteria_edition}"),
  ]
  return [f"| {name} | {show(first)} | {show(second)} |" for name, show in rows]


def part_wall(results_root: str, plan: EditionPlan) -> tuple[float, int]:
  """(hours of part wall time, parts) its published parts.csv lines give,
  over the plan's folders (a part a cluster gathered has no wall time)."""
  folders = {part.name for _, group in plan.groups for part in group}
  seconds, parts_logged = 0.0, 0
  for folder in sorted(folders):
    path = os.path.join(results_root, folder, study.PARTS_LOG)
    if not os.path.exists(path):
      continue
    with open(path, newline="") as f:
      for line in csv.DictReader(f):
        parts_logged += 1
        seconds += float(line["wall_s"] or 0.0)
  return seconds / 3600, parts_logged


def _budget_lines(
    plan: EditionPlan,
    budget: Optional[Budget],
    wall: tuple[float, int],
    closed: bool = False,
) -> list[str]:
  runs = sum(len(study.part_runs(p)) for _, group in plan.groups for p in group)
  hours, parts_logged = wall
  when = "before the edition closed" if closed else "so far"
  lines = [
      f"| part wall time | {FIRST_EDITION_WALL_HOURS:g} h "
      f"({FIRST_EDITION_RUNS} runs) | {hours:.1f} h over the {parts_logged} "
      f"parts published {when} (`parts.csv`) |"
  ]
  first = "none: every run of the plan"
  if budget is None:
    second = f"none recorded: every group counts as planned ({runs} runs)"
    return lines + [f"| budget | {first} | {second} |", ""]
  cut = budget.cut()
  kept = [c for c in budget.choices if c.kept]
  second = (
      f"{budget.hours:g} h, estimated at {budget.train_step_s:g} s per SGD "
      f"step: {sum(c.runs for c in kept)} of {runs} runs kept; cut: "
      + (", ".join(cut) if cut else "nothing")
  )
  lines += [f"| budget | {first} | {second} |", ""]
  lines += [
      "The budget's priority groups, highest first, as `experiments.study "
      "--plan second_edition --budget_hours` printed them (est. hours: what "
      "a group adds to those kept above it):",
      "",
      study_budget.budget_table(
          plan.groups, budget.choices, budget.hours * 3600
      ),
  ]
  return lines + [""]


def _summary_row(number: int, status: Status) -> str:
  first = FIRST_EDITION_VERDICTS[status.key]
  check = deciding_check(status.finding) if status.finding else None
  interval = (
      f"{check.name}: {findings.fmt_interval(check.interval)}"
      if check is not None and check.interval is not None
      else "—"
  )
  effect = detectable_effect(check) if check is not None else "—"
  return (
      f"| {number} | {status.title} | {first} | {status.text()} | "
      f"{moved(first, status)} | {interval} | {effect} |"
  )


def _section(number: int, status: Status, plan: EditionPlan) -> list[str]:
  out = [f"## {number}. {status.title}: {status.text()}", ""]
  needed, optional = plan.finding_groups[status.key]
  groups = ", ".join(needed + tuple(g for g in optional if g not in needed))
  out.append(f"- Read from the priority groups: {groups}.")
  if status.cut_optional:
    out.append(
        "- Read without "
        + ", ".join(status.cut_optional)
        + " (cut by the budget): its cells are not in this verdict."
    )
  if status.cut:
    ran = [g for g in needed if g not in status.cut]
    if ran:
      out.append(
          f"- Kept and run without it: {', '.join(ran)} (its rows are in "
          "the sweep's report.md, not judged here)."
      )
  if status.not_reached:
    out.append(
        "- Not reached before the edition closed (cut, as the budget cuts a "
        "group; not in this verdict): " + ", ".join(status.not_reached) + "."
    )
  finding = status.finding
  if finding is None:
    return out + [""]
  if status.rows < status.planned:
    out.append(
        f"- {status.rows} rows of the {status.planned} runs of its kept "
        "groups: the edition closed before the rest."
    )
  else:
    out.append(f"- {status.rows} rows, every run of its kept groups.")
  checks = len(finding.checks)
  # `findings._finding` appends one line per check after the numbers; the
  # table below gives the checks, with their detectable effects.
  out += [f"- {line}" for line in finding.lines[: len(finding.lines) - checks]]
  out.append("")
  if finding.table:
    out += [finding.table, ""]
  if finding.checks:
    out += [
        "| check | 95 % interval | verdict | detectable effect |",
        "|---|---|---|---|",
    ]
    for check in finding.checks:
      verdict = check.verdict or "untested"
      if check.reason:
        verdict += f" ({check.reason})"
      out.append(
          f"| {check.name} | {findings.fmt_interval(check.interval)} | "
          f"{verdict} | {detectable_effect(check)} |"
      )
    out.append("")
  return out


def render_page(
    statuses: Sequence[Status],
    plan: EditionPlan,
    budget: Optional[Budget],
    wall: tuple[float, int] = (0.0, 0),
    models: str = "",
    closure: Optional[Closure] = None,
) -> str:
  """The page's markdown text (see the module docstring).

  Args:
    statuses: `finding_status` of the results folder.
    plan: the edition's plan.
    budget: the budget the sitting was given or recorded (None: none).
    wall: `part_wall` of the results folder.
    models: `study_findings.models_line` of it ("" = not said).
    closure: the edition's `Closure` (None: still open).
  """
  edition = plan.design.criteria_edition
  out = [
      "# The study's findings: second edition",
      "",
      'Chen et al., "What data do we need for training an AV motion planner?" '
      "(ICRA 2021), checked on the second edition's rows under "
      "`results/second_edition/` (`configs/sweeps/second_edition.py`). Written "
      "from the rows after every published part and by `python -m "
      "experiments.study --plan second_edition --rewrite_reports`. A finding "
      "is judged only when every run of its groups has its row; until then it "
      'reads "pending", and one whose group the budget cut reads "not run in '
      "this edition\". The first edition's page is `results/FINDINGS.md` (git "
      "history once the second edition replaces it).",
      "",
  ]
  if closure is not None:
    out += [
        f"**The edition closed on {closure.closed_at}: {closure.reason}.** "
        "Nothing more will run, so a finding with runs still to make is "
        "now read from the rows it has; its section names the cells the "
        "edition did not reach, which are cut from its verdict as the "
        "budget cuts a group (`closed.json`).",
        "",
    ]
  out += [
      "## What changed from the first edition",
      "",
      "| | first edition | second edition |",
      "|---|---|---|",
  ]
  out += _design_rows(FIRST_EDITION_DESIGN, plan.design)
  out += _budget_lines(plan, budget, wall, closed=closure is not None)
  if models:
    out += [models, ""]
  out += [findings.criteria_note(edition), ""]
  if edition != findings.FIRST_EDITION:
    out += [
        f"- *New in edition {edition}:* {text}"
        for text in findings.EDITION_2_CRITERIA.values()
    ]
    out += [f"- {text}" for text in findings.SUPPLEMENTARY.values()]
    out.append("")
  out += [
      "## How each verdict moved",
      "",
      "The interval and detectable effect are those of the check the verdict "
      "rests on (its first check of that verdict; an inconclusive finding's "
      "first inconclusive or untested one); every check is in the finding's "
      "section. Detectable effect: the smallest effect the check finds with "
      f"{100 * power.POWER:g} % power at its interval's level.",
      "",
      "| # | finding | first edition | second edition | moved | interval "
      "(the check it rests on) | detectable effect |",
      "|---|---|---|---|---|---|---|",
  ]
  out += [_summary_row(n, s) for n, s in enumerate(statuses, 1)]
  out.append("")
  for number, status in enumerate(statuses, 1):
    out += _section(number, status, plan)
  return "\n".join(out)


def write_page(results_root: str, plan: EditionPlan) -> str:
  """Writes RESULTS/FINDINGS.md (atomically), rows or not; returns its path.

  The plan's budget is recorded in RESULTS/budget.json; a plan without one
  takes the budget recorded there (none: every group planned). A closure
  recorded in RESULTS/closed.json (`save_closure`) closes the edition.
  """
  os.makedirs(results_root, exist_ok=True)
  budget = plan.budget
  recorded = load_budget(results_root)
  if budget is not None:
    check_same_cut(recorded, budget, os.path.join(results_root, BUDGET_FILE))
    save_budget(results_root, budget)
  else:
    budget = recorded
  closure = load_closure(results_root)
  statuses = finding_status(results_root, plan, budget, closure)
  published = any(
      results.read_rows(os.path.join(results_root, sweep))
      for sweep in study_findings.source_sweeps()
  )
  text = render_page(
      statuses,
      plan,
      budget,
      part_wall(results_root, plan),
      study_findings.models_line(results_root) if published else "",
      closure,
  )
  return report.write_text(text, os.path.join(results_root, FINDINGS_FILE))
