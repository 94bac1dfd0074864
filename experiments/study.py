r"""Runs the whole study (all six experiments, 3 seeds) in parts into results/.

  python -m experiments.study --workdir /tmp/study --hours 2     # one sitting
  python -m experiments.study --workdir /tmp/study --dry_run     # what is left
  python -m experiments.study --workdir /tmp/study --rewrite_reports  # views only
  python -m experiments.study --workdir /tmp/study --plan sensor_mix   # issue 19
  python -m experiments.study --workdir /tmp/e2 --plan second_edition \
      --budget_hours 24 --dry_run   # issue 31: priority groups, what is cut
  python -m experiments.study --workdir /tmp/e2 --plan second_edition \
      --close_edition "reached 24 h"   # stop for good (`Closure`), read all
  python -m experiments.study --workdir /shared/study --launcher=slurm | --status | --gather

Each part (`configs/sweeps/study_plan.py`) is an ordinary sweep run of a few cells
in WORKDIR/<sweep>/; its rows, summary, report and figures are then published to
RESULTS/<sweep>/ with a line in RESULTS/<sweep>/parts.csv. No part starts after
--hours; the one in flight finishes. --rewrite_reports remakes the published views
and RESULTS/FINDINGS.md (the second edition's: `workflows/edition_findings.py`).
--launcher=slurm makes every run a cluster job (runs sharing a trained model share a
job; parts share WORKDIR/models, so no model trains twice) and a gather job
publishes each finished part (--gather does it by hand).
"""

import datetime
import functools
import os

from absl import app
from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.sweeps import budget
from avplan_jax.sweeps import cost
from avplan_jax.workflows import cluster
from avplan_jax.workflows import edition_findings
from avplan_jax.workflows import study
from avplan_jax.workflows import study_budget
from configs import cluster as cluster_config
from configs import presets
from configs.sweeps import second_edition
from configs.sweeps import study_plan

_PRESET = flags.DEFINE_enum("preset", "study", presets.NAMES, "Scale preset.")
_PLAN = flags.DEFINE_enum(
    "plan",
    "study",
    sorted(study_plan.PLANS),
    "Which parts: the six experiments (study), the sensor-mix sweep or the "
    "study's second edition.",
)
_BUDGET = flags.DEFINE_float(
    "budget_hours",
    None,
    "second_edition: keep whole priority groups, highest first, whose "
    "estimated runs fit this many hours; cut the rest.",
)
_SCALE_HOURS = flags.DEFINE_float(
    "scale_hours",
    None,
    "second_edition: training hours of every base model (default its SCALE).",
)
_SCALE_STEPS = flags.DEFINE_integer(
    "scale_steps",
    None,
    "second_edition: SGD steps of every base model (default its SCALE).",
)
_TRAIN_STEP_S = flags.DEFINE_float(
    "train_step_s",
    cost.SECOND_EDITION_TRAIN_STEP_S,
    "second_edition --budget_hours: seconds per SGD step the estimate uses.",
)
_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Scratch folder (trained models, evaluations)."
)
_RESULTS = flags.DEFINE_string(
    "results",
    None,
    "Published rows, summaries and reports (default the plan's, "
    "study_plan.PLAN_RESULTS: results/, the second edition's "
    "results/second_edition/).",
)
_HOURS = flags.DEFINE_float(
    "hours", float("inf"), "Start no part after this many hours."
)
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "List the parts and stop.")
_LAUNCHER = flags.DEFINE_enum(
    "launcher",
    "local",
    cluster.LAUNCHERS,
    "local: parts in order in this process; slurm: cluster jobs.",
)
_STATUS = flags.DEFINE_bool(
    "status", False, "List every run's cluster state and stop."
)
_GATHER = flags.DEFINE_bool(
    "gather",
    False,
    "Publish every part whose runs have rows in WORKDIR (made by cluster "
    "jobs) and stop (runs nothing).",
)
_CLUSTER = config_flags.DEFINE_config_dict(
    "cluster",
    cluster_config.get_config(),
    "Cluster resources of --launcher=slurm (configs/cluster.py).",
)
_REWRITE = flags.DEFINE_bool(
    "rewrite_reports",
    False,
    "Rewrite the study's published summaries, reports and figures from "
    "their rows with this code, and stop (trains nothing).",
)
_CLOSE = flags.DEFINE_string(
    "close_edition",
    None,
    "second_edition: record that the edition has stopped for good, for this "
    "reason (RESULTS/closed.json, with the UTC time), then rewrite its pages "
    "as --rewrite_reports does: each finding is then read from the rows it "
    "has, and its section names the cells the edition did not reach.",
)
flags.mark_flags_as_required(["workdir"])


def second_edition_parts():
  """The second edition's parts (`configs/sweeps/second_edition.py`) at its
  SCALE or --scale_hours / --scale_steps. With --budget_hours each priority
  group is priced (`sweeps/cost.py`, train steps at --train_step_s) and whole
  groups are kept, highest first, while the budget lasts (`sweeps/budget.py`):
  the printed table says what is kept and what is cut. Returns (the parts
  to run: the kept groups', every part of the plan, the findings page's
  `edition_findings.EditionPlan`, with the budget where one was given)."""
  scale = second_edition.Scale(
      train_hours=_SCALE_HOURS.value or second_edition.SCALE.train_hours,
      steps=_SCALE_STEPS.value or second_edition.SCALE.steps,
  )
  groups = second_edition.groups(_PRESET.value, scale)
  every = [part for _, group in groups for part in group]
  if _BUDGET.value is None:
    return (
        every,
        every,
        edition_findings.second_edition_plan(_PRESET.value, scale),
    )
  budget_s = _BUDGET.value * 3600
  choices = budget.choose_groups(
      study_budget.priced_groups(groups, _TRAIN_STEP_S.value), budget_s
  )
  other_seeds = "".join(
      f" ({name}: {list(seeds)})"
      for name, group in groups
      for seeds in sorted(
          {s.sweep_config.sweep.seeds for part in group for s in part.steps}
      )
      if seeds != second_edition.SEEDS
  )
  print(
      f"second edition at {scale.train_hours:g} h / {scale.steps} SGD steps"
      f", seeds {list(second_edition.SEEDS)}{other_seeds}, "
      f"{_TRAIN_STEP_S.value:g} s per SGD step, budget {_BUDGET.value:g} h\n"
  )
  print(study_budget.budget_table(groups, choices, budget_s) + "\n")
  page_plan = edition_findings.second_edition_plan(
      _PRESET.value,
      scale,
      edition_findings.Budget(
          _BUDGET.value, _TRAIN_STEP_S.value, tuple(choices)
      ),
  )
  return study_budget.kept_parts(groups, choices), every, page_plan


def main(argv):
  del argv
  findings_page = None  # the plan's own (`study.write_findings_page`)
  page_plan = None  # the second edition's `edition_findings.EditionPlan`
  if _PLAN.value == "second_edition":
    plan_parts, whole_plan, page_plan = second_edition_parts()
    findings_page = functools.partial(
        edition_findings.write_page, plan=page_plan
    )
  elif any(
      f is not None
      for f in (_BUDGET.value, _SCALE_HOURS.value, _SCALE_STEPS.value)
  ):
    raise app.UsageError(
        "--budget_hours, --scale_hours and --scale_steps apply to "
        "--plan second_edition only"
    )
  else:
    plan_parts = whole_plan = study_plan.PLANS[_PLAN.value](_PRESET.value)
  results_root = os.path.abspath(
      _RESULTS.value or study_plan.PLAN_RESULTS[_PLAN.value]
  )
  if (
      page_plan is not None
      and page_plan.budget is not None
      and not _DRY_RUN.value  # writes nothing: any budget may be explored
  ):
    # `write_page` refuses a budget that cuts other groups than the
    # sittings' recorded one; refuse it here, before any view is rewritten
    # or any part runs, not after.
    recorded = os.path.join(results_root, edition_findings.BUDGET_FILE)
    try:
      edition_findings.check_same_cut(
          edition_findings.load_budget(results_root), page_plan.budget, recorded
      )
    except ValueError as error:
      raise app.UsageError(str(error)) from error
  if _CLOSE.value is not None:
    if _PLAN.value != "second_edition" or not _CLOSE.value.strip():
      raise app.UsageError(
          "--close_edition takes a reason and applies to --plan "
          "second_edition only"
      )
    closed_at = datetime.datetime.now(datetime.timezone.utc)
    path = edition_findings.save_closure(
        results_root,
        edition_findings.Closure(
            closed_at.strftime("%Y-%m-%dT%H:%M:%SZ"), _CLOSE.value.strip()
        ),
    )
    print(f"wrote {path}")
  elif _PLAN.value == "second_edition" and not (
      _REWRITE.value or _STATUS.value or _DRY_RUN.value
  ):
    closed = edition_findings.load_closure(results_root)
    if closed is not None:
      raise app.UsageError(
          f"{os.path.join(results_root, edition_findings.CLOSED_FILE)}: the "
          f"edition closed on {closed.closed_at} ({closed.reason}); its "
          "findings were read as final. Remove the file to reopen it."
      )
  if _REWRITE.value or _CLOSE.value is not None:
    names = sorted({part.name for part in whole_plan})
    for path in study.rewrite_published(results_root, names):
      print(f"rewrote {path}")
    page = study.write_plan_findings(results_root, whole_plan, findings_page)
    if page:
      print(f"rewrote {page}")
    return
  workdir = os.path.abspath(_WORKDIR.value)
  repository = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  if _GATHER.value:
    study.gather(
        plan_parts,
        workdir,
        results_root,
        repository=repository,
        plan_parts=whole_plan,
        findings_page=findings_page,
    )
    return
  if _STATUS.value or _LAUNCHER.value == "slurm":
    jobs = cluster.study_jobs(
        plan_parts,
        workdir,
        results_root,
        say=(lambda _: None) if _STATUS.value else print,
    )
    if _STATUS.value:
      print(cluster.status_table(cluster.statuses(jobs, workdir)))
      return
    cluster.launch(
        jobs,
        workdir,
        _CLUSTER.value,
        cluster.gather_study,
        (plan_parts, workdir, results_root, repository, findings_page),
        dry_run=_DRY_RUN.value,
    )
    return
  remaining = study.run_study(
      plan_parts,
      workdir,
      results_root,
      hours=_HOURS.value,
      repository=repository,
      dry_run=_DRY_RUN.value,
      plan_parts=whole_plan,
      findings_page=findings_page,
  )
  print(
      f"\n{len(remaining)} parts left" if remaining else "\nthe study is done"
  )


if __name__ == "__main__":
  cli.run(main)
