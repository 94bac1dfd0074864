"""The second edition's findings page: verdicts only from whole row sets."""

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys

import pytest

from avplan_jax import config_identity
from avplan_jax.sweeps import budget as budget_lib
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import parts
from avplan_jax.sweeps import power
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.workflows import cluster
from avplan_jax.workflows import edition_findings
from avplan_jax.workflows import study
from avplan_jax.workflows import study_findings
from configs.sweeps import cell, make_sweep, range_fov_name
from configs.sweeps import second_edition
from tests import sweep_rows

REPOSITORY = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


INF = math.inf
# The toy plan's range_fov group: the grid's full-range row and 360-deg column.
AXES = [
    (INF, 360.0),
    (20.0, 360.0),
    (40.0, 360.0),
    (60.0, 360.0),
    (INF, 70.0),
    (INF, 130.0),
    (INF, 270.0),
]
SEED_OFFSETS = (-0.0625, 0.0, 0.0625)  # per-seed ADE offsets of seeds 0-2
SCENES = (-0.25, -0.125, 0.0, 0.125, 0.25)  # per-scene ADE offsets


def _study(tmp_path, results_root, *flags):
  """`python -m experiments.study --plan=second_edition` at quickstart with
  a scratch workdir, results in `results_root`, and `flags`."""
  return subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.study",
          "--plan=second_edition",
          "--preset=quickstart",
          f"--workdir={tmp_path / 'work'}",
          f"--results={results_root}",
          *flags,
      ],
      capture_output=True,
      text=True,
      check=False,
      timeout=300,
      cwd=REPOSITORY,
  )


def _ade(range_m, fov_deg):
  # 20 m is worse than 40 m and beyond: the range finding reproduces.
  return 3.0 if range_m == 20.0 else 1.0


def _toy_groups():
  """A small plan in the second edition's shape: one part per cell, 2 seeds."""

  def group(name, cells):
    sweep = make_sweep(
        "quickstart",
        name,
        [cell(n, **overrides) for n, overrides in cells],
        seeds=(0, 1, 2),
        criteria_edition=findings.CRITERIA_EDITION,
    )
    return parts.parts_of(name, sweep)

  grid = [
      (range_fov_name(r, f), {"degrade__range_m": r, "degrade__fov_deg": f})
      for r, f in AXES
  ]
  return (
      ("range_fov", tuple(group("quality_grid", grid))),
      (
          "geometric",
          tuple(group("geometric", [("iou_0.1", {"degrade__iou": 0.1})])),
      ),
      ("influence", tuple(group("influence", [("av_grade", {})]))),
      ("quantity", tuple(group("quantity_quality", [("av_grade_1x", {})]))),
  )


TOY_FINDINGS = {
    "range": (("range_fov",), ()),
    "fov": (("range_fov",), ()),
    "geometry": (("geometric",), ()),
    "finetune": (("range_fov",), ()),
    "quantity": (("quantity",), ()),
    "influence": (("influence",), ()),
}


def _toy_plan(budget=None):
  return edition_findings.EditionPlan(
      design=edition_findings.Design(
          1.0, 4800, 12.8, (0, 1, 2), "per_run", "log_replay", 2
      ),
      groups=_toy_groups(),
      finding_groups=TOY_FINDINGS,
      budget=budget,
  )


def _budget(cut=("geometric",)):
  choices = tuple(
      budget_lib.GroupChoice(name, 3, 1800.0, name not in cut)
      for name in ("range_fov", "geometric", "influence", "quantity")
  )
  return edition_findings.Budget(3.0, 0.12, choices)


def _row(run, ade):
  """The run's row, made by exactly its config (as the runner writes it)."""
  range_m = run.config.degrade.range_m
  row = sweep_rows.row(
      run.cell,
      run.seed,
      ade,
      0.0625 if range_m == 20.0 else 0.03125,
      scene_offsets=SCENES,
  )
  row.update(
      config=config_identity.as_json(run.config),
      config_hash=run.config_hash,
      run=run.name,
      criteria_edition=findings.CRITERIA_EDITION,
  )
  return row


def _publish_range_fov(results_root, groups, skip=()):
  """Writes every range_fov run's row but those named in `skip`."""
  for part in dict(groups)["range_fov"]:
    rows = [
        _row(
            run,
            _ade(run.config.degrade.range_m, run.config.degrade.fov_deg)
            + SEED_OFFSETS[run.seed],
        )
        for run in study.part_runs(part)
        if run.name not in skip
    ]
    sweep_rows.write_rows(os.path.join(results_root, part.name), rows)


def test_a_finding_is_judged_only_from_all_its_rows(tmp_path):
  plan_ = _toy_plan(_budget())
  root = str(tmp_path / "second_edition")
  first_run = study.part_runs(dict(plan_.groups)["range_fov"][0])[0]
  _publish_range_fov(root, plan_.groups, skip={first_run.name})
  text = open(edition_findings.write_page(root, plan_)).read()
  # One of its 21 runs lacks its row: no verdict, not even a provisional one.
  assert (
      "| 1 | Range | contradicted | pending: 20 of 21 runs | not yet |" in text
  )
  assert "## 1. Range: pending: 20 of 21 runs" in text
  assert findings.REPRODUCED not in text.split("## 1. Range")[1]
  # A cut group's finding is not run; a kept group without rows is pending.
  assert (
      "| 3 | Geometric noise | inconclusive | not run in this edition: cut by "
      "the budget (group geometric) | not run |"
  ) in text
  assert "| 6 | Agent influence | inconclusive | pending: 0 of 3 runs |" in text
  # A row another config made is not the run's row.
  _publish_range_fov(root, plan_.groups)
  stale = _row(first_run, 2.0)
  stale["config"]["train"]["learning_rate"] *= 2
  sweep_rows.write_rows(os.path.join(root, "quality_grid"), [stale])
  text = open(edition_findings.write_page(root, plan_)).read()
  assert "pending: 20 of 21 runs" in text


def test_a_whole_row_set_gets_its_verdict_interval_and_detectable_effect(
    tmp_path,
):
  plan_ = _toy_plan(_budget())
  root = str(tmp_path / "second_edition")
  _publish_range_fov(root, plan_.groups)
  statuses = edition_findings.finding_status(root, plan_, plan_.budget)
  by_key = {s.key: s for s in statuses}
  range_status = by_key["range"]
  assert (range_status.done, range_status.planned) == (21, 21)
  # The verdict is the sweep's own check on exactly these rows, under the
  # second edition's criteria.
  rows = results.read_rows(os.path.join(root, "quality_grid"))
  own = findings.range_finding(
      run_groups.group_by_setting(rows), findings.CRITERIA_EDITION
  )
  assert range_status.finding.verdict == own.verdict == findings.REPRODUCED
  check = edition_findings.deciding_check(range_status.finding)
  assert check.name == own.checks[0].name  # ADE (a), the first reproduced
  mde = power.mde_from_half_width(check.interval.half_width, 3)
  assert edition_findings.detectable_effect(check) == findings.fmt(mde) + " m"
  text = open(edition_findings.write_page(root, plan_)).read()
  assert "The 21 rows of these sweeps hold 21 distinct trained models." in text
  assert (
      "| 1 | Range | contradicted | reproduced | contradicted → reproduced | "
      f"{check.name}: {findings.fmt_interval(check.interval)} | "
      f"{findings.fmt(mde)} m |"
  ) in text
  # Every check of the finding has its row, with its detectable effect.
  section = text.split("## 1. Range: reproduced")[1].split("## 2.")[0]
  for each in own.checks:
    assert (
        f"| {each.name} | {findings.fmt_interval(each.interval)} |" in section
    )
  # An inconclusive check's detectable effect is the one its reason states
  # (the FoV grid is flat: its checks hold 0).
  flat = [
      c
      for c in by_key["fov"].finding.checks
      if c.verdict == findings.INCONCLUSIVE
  ]
  assert flat
  for each in flat:
    effect = edition_findings.detectable_effect(each)
    assert f"no effect larger than {effect}" in each.reason


def test_the_header_says_what_changed_and_the_budget_is_kept(tmp_path):
  root = str(tmp_path / "second_edition")
  path = edition_findings.write_page(root, _toy_plan(_budget()))
  text = open(path).read()
  assert path == os.path.join(root, "FINDINGS.md")
  assert "| training data per base model | 0.25 h | 1 h |" in text
  assert "| SGD steps per base model | 279 | 4,800 |" in text
  assert "| epochs | 3 | 12.8 |" in text
  assert "| seeds per cell | 3 (0, 1, 2) | 3 (0, 1, 2) |" in text
  assert "| verdict criteria | edition 1 | edition 2 |" in text
  assert "3 h, estimated at 0.12 s per SGD step" in text
  assert "| 2 | geometric | 1 | 3 | 0.5 | CUT |" in text  # the study's table
  assert "| part wall time | 9.6 h (156 runs) | 0.0 h over the 0 parts" in text
  # A rewrite without a budget says what the recorded one cut.
  again = open(edition_findings.write_page(root, _toy_plan())).read()
  assert again == text
  # With no budget recorded anywhere, every group counts as planned.
  bare = open(
      edition_findings.write_page(str(tmp_path / "bare"), _toy_plan())
  ).read()
  assert "none recorded: every group counts as planned (30 runs)" in bare
  assert "Geometric noise | inconclusive | pending: 0 of 3 runs" in bare


def test_a_later_budget_may_not_change_what_the_sittings_cut(tmp_path):
  root = str(tmp_path / "second_edition")
  edition_findings.write_page(root, _toy_plan(_budget()))
  recorded = open(os.path.join(root, "budget.json")).read()
  # The same cut at other prices is the same plan: written.
  repriced = edition_findings.Budget(
      3.0,
      0.2,
      tuple(
          dataclasses.replace(c, seconds=2 * c.seconds)
          for c in _budget().choices
      ),
  )
  edition_findings.write_page(root, _toy_plan(repriced))
  assert '"train_step_s": 0.2' in open(os.path.join(root, "budget.json")).read()
  # Another cut would say the sittings kept groups they did not: refused,
  # naming the file, and the recorded plan is left as it was.
  edition_findings.save_budget(
      root, edition_findings.Budget.from_json(json.loads(recorded))
  )
  with pytest.raises(ValueError) as error:
    edition_findings.write_page(root, _toy_plan(_budget(cut=())))
  said = str(error.value)
  assert os.path.join(root, "budget.json") in said
  assert "cut ['geometric'] at 3 h" in said and "cuts nothing" in said
  assert open(os.path.join(root, "budget.json")).read() == recorded


def test_the_part_wall_time_is_its_parts_logs(tmp_path):
  plan_ = _toy_plan()
  root = tmp_path / "second_edition"
  for folder, seconds in (("quality_grid", 1800.0), ("influence", "")):
    study.log_part(
        str(root / folder),
        {field: "" for field in study.PARTS_LOG_FIELDS} | {"wall_s": seconds},
    )
  # A folder of no part of the plan does not count.
  study.log_part(
      str(root / "sensor_mix"),
      {field: "" for field in study.PARTS_LOG_FIELDS} | {"wall_s": 7200.0},
  )
  assert edition_findings.part_wall(str(root), plan_) == (0.5, 2)
  text = open(edition_findings.write_page(str(root), plan_)).read()
  assert "| 0.5 h over the 2 parts published so far (`parts.csv`) |" in text


def test_an_unknown_group_is_an_error(tmp_path):
  plan_ = _toy_plan()
  wrong = dict(TOY_FINDINGS, range=(("range_fov", "grid_rest"), ()))
  with pytest.raises(ValueError, match="grid_rest"):
    edition_findings.finding_status(
        str(tmp_path),
        edition_findings.EditionPlan(plan_.design, plan_.groups, wrong),
        None,
    )


def test_the_study_writes_the_plans_own_page_after_a_part(tmp_path):
  pages = []
  toy = parts.parts_of(
      "toy", make_sweep("quickstart", "toy", [cell("a")], seeds=(0,))
  )

  def run_sweep(sweep_config, workdir, cells=()):
    del sweep_config, workdir, cells

  study.run_study(
      toy,
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      run_sweep=run_sweep,
      say=lambda _: None,
      findings_page=pages.append,
  )
  assert pages == [str(tmp_path / "results")]


def test_the_cluster_gather_job_writes_the_plans_own_page(tmp_path):
  pages = []
  toy = parts.parts_of(
      "toy", make_sweep("quickstart", "toy", [cell("a")], seeds=(0,))
  )
  incomplete = cluster.gather_study(
      toy,
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      REPOSITORY,
      pages.append,
  )
  assert incomplete == ["toy"]  # no rows: nothing published, the page still
  assert pages == [str(tmp_path / "results")]


def test_the_second_edition_plan_reads_each_finding_from_its_sweep():
  plan_ = edition_findings.second_edition_plan("quickstart")
  groups = dict(plan_.groups)
  assert set(plan_.finding_groups) == {
      key for key, _, _ in study_findings.SOURCES
  }
  used = set()
  for key, _, sweep in study_findings.SOURCES:
    needed, optional = plan_.finding_groups[key]
    used |= set(needed + optional)
    for name in needed + optional:
      assert {part.name for part in groups[name]} == {sweep}, (key, name)
  # No group is read by none, but data_scaling: it feeds the scaling curves
  # (experiments.data_scaling), not the six findings.
  assert used == set(second_edition.PRIORITY) - {"data_scaling"}
  design = plan_.design
  assert design.train_hours == second_edition.SCALE.train_hours
  assert design.sgd_steps == second_edition.SCALE.steps
  assert design.seeds == second_edition.SEEDS
  assert design.world_seeds == "per_run"
  assert design.closed_loop_agents == "log_replay"
  assert design.criteria_edition == second_edition.CRITERIA_EDITION


def _first_edition_page():
  path = os.path.join(REPOSITORY, "results", study_findings.FINDINGS_FILE)
  text = open(path, encoding="utf-8").read() if os.path.exists(path) else ""
  if study_findings.FIRST_EDITION_NOTE not in text:
    pytest.skip("results/FINDINGS.md is no longer the first edition's page")
  return text


def test_the_first_editions_verdicts_are_its_pages():
  text = _first_edition_page()
  table = [line for line in text.splitlines() if line.startswith("| ")][1:7]
  verdicts = [line.strip("|").split(" | ")[3].strip() for line in table]
  keys = [key for key, _, _ in study_findings.SOURCES]
  assert dict(zip(keys, verdicts)) == edition_findings.FIRST_EDITION_VERDICTS


def test_the_first_editions_design_is_its_rows():
  _first_edition_page()
  first = edition_findings.FIRST_EDITION_DESIGN
  rows = [
      row
      for sweep in study_findings.source_sweeps()
      for row in results.read_rows(os.path.join(REPOSITORY, "results", sweep))
  ]
  assert len(rows) == edition_findings.FIRST_EDITION_RUNS
  assert {results.row_edition(r) for r in rows} == {results.FIRST_EDITION}
  assert {r["seed"] for r in rows} == set(first.seeds)
  # Every seed trained on one world: no row names a per-run world.
  assert {r["config"]["data"].get("world_seeds", "shared") for r in rows} == {
      first.world_seeds
  }
  assert {r["config"]["eval"]["closed_loop_agents"] for r in rows} == {
      first.closed_loop_agents
  }
  base = [
      r
      for r in rows
      if r["config"]["data"]["train_hours"] == first.train_hours
      and not r["config"]["finetune"]["enabled"]
  ]
  assert {r["metrics"]["train_steps"] for r in base} == {first.sgd_steps}
  assert {r["config"]["train"]["epochs"] for r in base} == {first.epochs}
  wall_s = 0.0
  for sweep in study_findings.source_sweeps():
    with open(os.path.join(REPOSITORY, "results", sweep, study.PARTS_LOG)) as f:
      wall_s += sum(float(line["wall_s"] or 0) for line in csv.DictReader(f))
  assert round(wall_s / 3600, 1) == edition_findings.FIRST_EDITION_WALL_HOURS


def test_a_rewrite_on_an_empty_folder_writes_a_pending_page(tmp_path):
  first = tmp_path / "results" / "FINDINGS.md"
  first.parent.mkdir()
  first.write_text("the first edition's page\n")
  done = _study(
      tmp_path, tmp_path / "results" / "second_edition", "--rewrite_reports"
  )
  assert done.returncode == 0, done.stderr[-2000:]
  page = tmp_path / "results" / "second_edition" / "FINDINGS.md"
  assert f"rewrote {page}" in done.stdout
  text = page.read_text()
  table = text.split("## How each verdict moved")[1].split("\n## ")[0]
  rows = [line for line in table.splitlines() if line.startswith("| ")][1:]
  assert len(rows) == 6
  for row in rows:
    assert " | pending: 0 of " in row and row.endswith("| not yet | — | — |")
  assert first.read_text() == "the first edition's page\n"


def _modelled_row(run):
  """A row of the real plan's `run`: ADE grows as perception narrows and
  falls with data; fine-tuning recovers part of the loss."""
  c = run.config
  loss = {20.0: 0.5, 40.0: 0.25, 60.0: 0.125}.get(c.degrade.range_m, 0.0)
  loss += {70.0: 0.5, 130.0: 0.25, 270.0: 0.125}.get(c.degrade.fov_deg, 0.0)
  loss += (1.0 - c.degrade.iou) * 0.0625
  data = 0.5 if c.data.train_hours > second_edition.SCALE.train_hours else 1.0
  offset = 0.03125 * (run.seed - 2)
  ade = data * (1.0 + loss) + offset
  before = None
  if c.finetune.enabled:
    before = (ade, 0.03125)
    ade = data * (1.0 + 0.25 * loss) + offset
  influence = None
  if c.eval.influence:
    # Most influential agents near and in front; fewer beyond the model's
    # range or outside its FoV than the AV-grade model's.
    far = 4 if c.degrade.range_m < INF else 12
    behind = 2 if c.degrade.fov_deg < 360.0 else 8
    distance = ([100] * 11, [20, 20, 10, 6] + [far] * 7, [10] * 11)
    bearing = ([100] * 12, [behind] * 3 + [20] * 6 + [behind] * 3, [5] * 12)
    sector = ([400, 400, 400], [120, 30, 3 * behind], [30, 30, 30])
    influence = sweep_rows.influence(distance, bearing, sector)
  row = sweep_rows.row(
      run.cell,
      run.seed,
      ade,
      0.03125 + 0.015625 * loss,
      before=before,
      influence=influence,
      scene_offsets=SCENES,
  )
  row.update(
      config=config_identity.as_json(c),
      config_hash=run.config_hash,
      run=run.name,
      criteria_edition=findings.CRITERIA_EDITION,
  )
  return row


def test_every_finding_of_the_whole_plan_gets_a_verdict(tmp_path):
  # Every run of the real plan (quickstart scale) with its row: all six
  # findings are judged, each with an interval and a detectable effect.
  plan_ = edition_findings.second_edition_plan("quickstart")
  root = str(tmp_path / "second_edition")
  for _, group in plan_.groups:
    for part in group:
      rows = [_modelled_row(run) for run in study.part_runs(part)]
      sweep_rows.write_rows(os.path.join(root, part.name), rows)
  text = open(edition_findings.write_page(root, plan_)).read()
  table = text.split("## How each verdict moved")[1].split("\n## ")[0]
  rows = [line for line in table.splitlines() if line.startswith("| ")][1:]
  assert len(rows) == 6
  for line in rows:
    _, _, _, second, _, interval, effect = line.strip("| ").split(" | ")
    assert second in findings.VERDICTS, line
    assert " [" in interval and "(5 seeds" in interval, line
    assert math.isfinite(float(effect.split()[0])), line


def _publish_modelled(root, plan_, keep):
  """Rows of the real plan's runs for which keep(part, run) holds."""
  for _, group in plan_.groups:
    for part in group:
      rows = [
          _modelled_row(run) for run in study.part_runs(part) if keep(part, run)
      ]
      if rows:
        sweep_rows.write_rows(os.path.join(root, part.name), rows)


def test_a_closed_edition_reads_each_finding_from_the_rows_it_has(tmp_path):
  # As the second edition will end: the budget runs out inside the
  # fine-tuned twins and the geometric group. Only the twin of 20 m / 360
  # and the decisive geometric cell ran, and one seed of another twin.
  plan_ = edition_findings.second_edition_plan("quickstart")
  root = str(tmp_path / "second_edition")
  twins = {
      run.name
      for part in dict(plan_.groups)["finetune"]
      for run in study.part_runs(part)
  }
  # The geometric group's references (AV-grade, 20 m / 360) are the grid's
  # runs, whose rows the sitting copies in seconds, so they are in.
  reached = {
      "range_20m_fov_360_ft",
      second_edition.GEOMETRY_DECISIVE_CELL,
      "iou_1_rot_0",
      "range_20m_fov_360",
  }

  def keep(part, run):
    if run.name in twins or part.name == "geometric":
      return run.cell in reached or (
          run.cell == "range_40m_fov_360_ft" and run.seed == 0
      )
    return True

  _publish_modelled(root, plan_, keep)
  statuses = edition_findings.finding_status(root, plan_, None)
  by_key = {s.key: s for s in statuses}
  # While the edition is open the two findings wait for their runs.
  for key in ("geometry", "finetune"):
    assert by_key[key].finding is None
    assert by_key[key].text().startswith("pending: ")

  closure = edition_findings.Closure(
      "2026-12-26T12:00:00Z", "the sittings reached the edition's 24 h"
  )
  edition_findings.save_closure(root, closure)
  assert edition_findings.load_closure(root) == closure
  text = open(edition_findings.write_page(root, plan_)).read()
  assert (
      "**The edition closed on 2026-12-26T12:00:00Z: the sittings reached "
      "the edition's 24 h.**"
  ) in text
  assert "parts published before the edition closed (`parts.csv`) |" in text
  statuses = edition_findings.finding_status(root, plan_, None, closure)
  by_key = {s.key: s for s in statuses}
  geometry, finetune = by_key["geometry"], by_key["finetune"]
  # Each is the sweep's own check on the rows present, and says on how many.
  for status in (geometry, finetune):
    assert status.finding.verdict in findings.VERDICTS
    assert status.done < status.planned
    assert status.text() == (
        f"{status.finding.verdict} ({status.done} of {status.planned} runs)"
    )
    section = text.split(f". {status.title}: {status.text()}")[1].split(
        "\n## "
    )[0]
    assert "Not reached before the edition closed" in section
    assert f"- {status.done} rows of the {status.planned} runs" in section
  assert "iou_0.5_rot_0" in geometry.not_reached
  assert second_edition.GEOMETRY_DECISIVE_CELL not in " ".join(
      geometry.not_reached
  )
  # A partly run cell is left out whole: its one seed would narrow every
  # check it enters to one seed.
  assert "range_40m_fov_360_ft (1 of 5 seeds, left out)" in finetune.not_reached
  for check in finetune.finding.checks:
    assert "(5 seeds" in findings.fmt_interval(check.interval), check
  assert "range_full_fov_70_ft" in finetune.not_reached
  assert not any(
      c.startswith("range_20m_fov_360_ft") for c in finetune.not_reached
  )
  # A finding judged on every one of its runs says nothing of the kind.
  assert by_key["range"].not_reached == ()
  assert by_key["range"].text() == by_key["range"].finding.verdict
  # The summary row compares the verdict alone with the first edition's.
  assert edition_findings.moved("inconclusive", geometry) in (
      "unchanged",
      f"inconclusive → {geometry.finding.verdict}",
  )


def test_a_closed_finding_without_rows_is_not_reached(tmp_path):
  root = str(tmp_path / "second_edition")
  plan_ = _toy_plan(_budget(cut=()))
  _publish_range_fov(root, plan_.groups)
  edition_findings.save_closure(
      root, edition_findings.Closure("2026-12-26T12:00:00Z", "out of time")
  )
  text = open(edition_findings.write_page(root, plan_)).read()
  assert (
      "| 3 | Geometric noise | inconclusive | not reached: the edition closed "
      "before any of its 3 runs | not run | — | — |"
  ) in text
  assert "- Not reached before the edition closed" in text.split("## 3.")[1]
  # A damaged closure is an error naming the file.
  path = os.path.join(root, "closed.json")
  with open(path, "w") as f:
    f.write('{"reason": "no date"}')
  with pytest.raises(ValueError, match="closed.json: not an edition closure"):
    edition_findings.write_page(root, plan_)


def test_the_not_reached_cells_name_partly_run_ones_with_their_seeds():
  runs = [("a", 1), ("a", 1), ("b", 0), ("b", 1), ("c", 0)]
  assert edition_findings.not_reached_cells(runs) == (
      "a",
      "b (1 of 2 seeds, left out)",
  )
  assert edition_findings.not_reached_cells([("c", 0)]) == ()


def test_closing_the_edition_from_the_command_line(tmp_path):
  results_root = tmp_path / "second_edition"

  done = _study(
      tmp_path, results_root, "--close_edition=the sittings reached 24 h"
  )
  assert done.returncode == 0, done.stderr[-2000:]
  closed = results_root / "closed.json"
  assert f"wrote {closed}" in done.stdout
  closure = edition_findings.load_closure(str(results_root))
  assert closure.reason == "the sittings reached 24 h"
  text = (results_root / "FINDINGS.md").read_text()
  assert f"**The edition closed on {closure.closed_at}: " in text
  # No runs were made, so every kept finding was never reached.
  assert "not reached: the edition closed before any of its" in text
  # A sitting on a closed edition is refused, naming the file.
  refused = _study(tmp_path, results_root, "--hours=1")
  assert refused.returncode != 0
  assert f"{closed}: the edition closed on {closure.closed_at}" in (
      refused.stderr
  )


def test_another_cut_is_refused_before_any_report_is_rewritten(tmp_path):
  results_root = tmp_path / "second_edition"
  plan_ = edition_findings.second_edition_plan("quickstart")
  part = dict(plan_.groups)["range_fov"][0]
  folder = results_root / part.name
  sweep_rows.write_rows(
      str(folder), [_modelled_row(run) for run in study.part_runs(part)]
  )
  (folder / "report.md").write_text("the sittings' report\n")
  recorded = edition_findings.Budget(
      20.4,
      0.12,
      tuple(
          budget_lib.GroupChoice(name, 1, 60.0, name != "influence")
          for name, _ in plan_.groups
      ),
  )
  edition_findings.save_budget(str(results_root), recorded)
  done = _study(
      tmp_path, results_root, "--budget_hours=1000", "--rewrite_reports"
  )
  assert done.returncode != 0
  assert f"{results_root / 'budget.json'}: the edition's sittings cut" in (
      done.stderr
  )
  assert (folder / "report.md").read_text() == "the sittings' report\n"
  assert not (results_root / "FINDINGS.md").exists()


def test_a_closed_finding_whose_checks_found_no_cell_is_not_reached(tmp_path):
  # Closed after the grid alone: the fine-tuning finding has its base cells
  # but no fine-tuned one, so no check can run. That is "not reached", and
  # its verdict did not move to "not testable".
  plan_ = edition_findings.second_edition_plan("quickstart")
  root = str(tmp_path / "second_edition")
  _publish_modelled(
      root,
      plan_,
      lambda part, run: part.name == "quality_grid"
      and not run.config.finetune.enabled,
  )
  closure = edition_findings.Closure("2026-12-26T12:00:00Z", "out of time")
  statuses = edition_findings.finding_status(root, plan_, None, closure)
  finetune = {s.key: s for s in statuses}["finetune"]
  assert 0 < finetune.done < finetune.planned
  assert finetune.text() == (
      "not reached: the edition closed before the cells its checks read "
      f"({finetune.done} of {finetune.planned} runs)"
  )
  assert edition_findings.moved("inconclusive", finetune) == "not run"


def test_the_readme_table_gives_the_second_editions_verdicts():
  # The README's results table is written by hand; its verdict column must
  # say what the committed second-edition rows say, finding by finding (the
  # status up to its reason: "inconclusive (40 of 70 runs)", "not reached").
  with open(os.path.join(REPOSITORY, "README.md"), encoding="utf-8") as f:
    readme = f.read()
  section = readme[readme.index("## Results\n") :].splitlines()
  first = next(i for i, line in enumerate(section) if line.startswith("|"))
  table = []
  for line in section[first:]:
    if not line.startswith("|"):
      break
    table.append(line)
  verdicts = [line.strip("|").split(" | ")[-1].strip() for line in table[2:]]
  root = os.path.join(REPOSITORY, "results", "second_edition")
  statuses = edition_findings.finding_status(
      root,
      edition_findings.second_edition_plan(),
      edition_findings.load_budget(root),
      edition_findings.load_closure(root),
  )
  assert len(verdicts) == len(statuses) == 6
  for verdict, status in zip(verdicts, statuses):
    assert verdict == status.text().split(":")[0], status.key
