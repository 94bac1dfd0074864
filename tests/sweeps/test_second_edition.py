"""The second edition's plan: one scale, 5 seeds, per-run worlds, priority groups."""

import math

import pytest

from avplan_jax import config_identity
from avplan_jax.sweeps import budget
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import parts
from avplan_jax.evaluation import report
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import study
from avplan_jax.workflows import study_budget
from configs import base as base_config
from configs.sweeps import (
    data_scaling,
    finetune_grid,
    geometric,
    influence,
    learning_curve,
    quality_grid,
    quantity_quality,
    second_edition,
)


@pytest.fixture(scope="module")
def expanded():
  """{group: [(part folder, sweep section, plan.Run)]} of the plan at its
  SCALE."""
  return {
      name: [
          (part.name, step.sweep_config.sweep, run)
          for part in group
          for step in part.steps
          for run in study.part_runs(parts.Part(part.name, (step,)))
      ]
      for name, group in second_edition.groups()
  }


@pytest.fixture(scope="module")
def grouped(expanded):
  """{group: [(sweep section, plan.Run)]} of the plan at its SCALE."""
  return {
      name: [(sweep, run) for _, sweep, run in runs]
      for name, runs in expanded.items()
  }


# The groups the first sitting runs from a frozen checkout of main at 51eaad3
# (Grain loader; c31d64b's builtin-loader plan never made a row):
# (runs, digest of their sorted (part folder, sweep, cell, seed, config hash)),
# computed at 51eaad3. A change here changes the identity of runs that
# sitting makes or made (their rows would not be the plan's), so it must not
# happen by accident: re-pin only with a new sitting and say so.
PINNED_AT_51EAAD3 = {
    "range_fov": (35, "5ac732f5b6ea"),
    "quantity_equal_steps": (50, "b6b16e257d30"),
    "quantity_paper": (45, "55a1a3b89c20"),
    "finetune": (35, "0a811cb0d42d"),
    "geometric": (35, "4ef6ddceab15"),
    "influence": (15, "dd738c78f1bb"),
    # 51eaad3's grid_rest, now split into narrow_fov and grid_rest.
    "narrow_fov + grid_rest": (90, "9b1adcc2cd74"),
}


def _identity(runs):
  """(runs, digest) of [(part folder, sweep section, plan.Run)]."""
  rows = sorted(
      [folder, sweep.name, run.cell, run.seed, run.config_hash]
      for folder, sweep, run in runs
  )
  return len(rows), config_identity.stable_hash(rows)


def test_groups_come_in_the_issues_priority_order_and_hold_every_cell_once(
    grouped,
):
  assert list(grouped) == list(second_edition.PRIORITY)
  assert second_edition.PRIORITY[0] == "range_fov"
  assert second_edition.PRIORITY[-1] == "grid_rest"
  made = {}
  for runs in grouped.values():
    for sweep, run in runs:
      made.setdefault(sweep.name, []).append((run.cell, run.seed))
  for module, seeds in (
      (quality_grid, second_edition.SEEDS),
      (finetune_grid, second_edition.SEEDS),
      (geometric, second_edition.SEEDS),
      (influence, second_edition.SEEDS),
      (quantity_quality, second_edition.SEEDS),
      (data_scaling, data_scaling.SEEDS),
  ):
    sweep = module.get_config("study").sweep
    expected = sorted((c["name"], s) for c in sweep.cells for s in seeds)
    assert sorted(made[sweep.name]) == expected, sweep.name
  # The range_fov group: the full-range row and the 360-deg column, AV-grade
  # first; its twins are the finetune group.
  first = [r.cell for _, r in grouped["range_fov"]][
      :: len(second_edition.SEEDS)
  ]
  assert first[0] == "range_full_fov_360" and len(first) == 7
  assert all("full" in c or c.endswith("fov_360") for c in first)
  twins = {r.cell for _, r in grouped["finetune"]}
  assert twins == {c + "_ft" for c in first}


def test_every_run_is_of_the_edition_at_its_scale(grouped):
  # The data-scaling cells have their own sizes and seeds (tested below).
  scale = second_edition.SCALE
  defaults = base_config.get_config().finetune
  for name, runs in grouped.items():
    if name == "data_scaling":
      continue
    for sweep, run in runs:
      c = run.config
      assert sweep.seeds == (0, 1, 2, 3, 4)
      assert sweep.criteria_edition == 2 == findings.CRITERIA_EDITION
      assert c.data.world_seeds == "per_run"
      assert c.eval.closed_loop_agents == "log_replay"
      assert c.data.loader == "grain"
      tenfold = "_10x" in run.cell
      hours = scale.train_hours * (10 if tenfold else 1)
      paper_tenfold = tenfold and "equal_steps" not in run.cell
      steps = scale.steps * (10 if paper_tenfold else 1)
      assert (c.data.train_hours, c.train.max_steps) == (hours, steps), run.name
      # The cap binds: the epochs hold more steps than max_steps.
      per_epoch = math.floor(
          c.data.train_hours * 36000 / c.data.frame_stride / c.train.batch_size
      )
      assert c.train.epochs * per_epoch > c.train.max_steps
      # Fine-tuning keeps the paper's ratio.
      assert (
          (
              c.finetune.epochs,
              c.finetune.train_fraction,
              c.finetune.learning_rate_factor,
          )
          == (
              defaults.epochs,
              defaults.train_fraction,
              defaults.learning_rate_factor,
          )
          == (2, 0.1, 0.1)
      )


def test_the_av_grade_cell_is_the_learning_curves_cell_at_the_same_scale():
  # One scale with the curves: the AV-grade run the verdict rests on is, hash
  # for hash, the run the study makes.
  scale = second_edition.Scale(train_hours=1.0, steps=4800)
  grid = second_edition.sweeps("study", scale)["quality_grid"]
  ours = {
      r.seed: r.config_hash
      for r in study.part_runs(
          parts.Part("grid", (parts.Step(grid, ("range_full_fov_360",)),))
      )
  }
  curves = learning_curve.get_config("study")
  name = learning_curve.cell_name("av_grade", 1.0, 4800)
  theirs = {
      r.seed: r.config_hash
      for r in study.part_runs(
          parts.Part("curves", (parts.Step(curves, (name,)),))
      )
  }
  assert theirs and all(ours[s] == h for s, h in theirs.items())


def test_the_groups_the_first_sitting_runs_keep_their_runs_identity(expanded):
  # Pinned at 51eaad3, the frozen checkout the edition's first sitting runs:
  # the groups added since leave every run of those groups as it was (same
  # folder, sweep, cell, seed and config hash), and narrow_fov + grid_rest
  # are 51eaad3's grid_rest, regrouped.
  now = {
      name: _identity(expanded[name])
      for name in PINNED_AT_51EAAD3
      if name in expanded
  }
  now["narrow_fov + grid_rest"] = _identity(
      expanded["narrow_fov"] + expanded["grid_rest"]
  )
  assert now == PINNED_AT_51EAAD3


def test_no_run_is_planned_twice_and_shared_configs_are_the_known_ones(
    expanded,
):
  places = [
      (folder, sweep.name, run.cell, run.seed)
      for runs in expanded.values()
      for folder, sweep, run in runs
  ]
  assert len(places) == len(set(places))
  # Within one scratch workdir no two runs share a config.
  for folder in {f for f, _, _, _ in places}:
    hashes = [
        run.config_hash
        for runs in expanded.values()
        for f, _, run in runs
        if f == folder
    ]
    assert len(hashes) == len(set(hashes)), folder
  # Across workdirs, a config planned twice is a row one run borrows from
  # the other: the AV-grade cell of range_fov / quantity / geometric and
  # range_fov's 20 m / 360 deg in geometric (51eaad3's), and the data-scaling
  # cells at 1 h of the grid's settings, seeds 0-2 (this plan's).
  groups_of = {}
  for name, runs in expanded.items():
    for _, _, run in runs:
      groups_of.setdefault(run.config_hash, set()).add((name, run.cell))
  shared = {h: cells for h, cells in groups_of.items() if len(cells) > 1}
  scaling = {
      (c, h)
      for h, cells in shared.items()
      for g, c in cells
      if g == "data_scaling"
  }
  assert sorted({c for c, _ in scaling}) == [
      "av_grade_1h",
      "range_20m_fov_70_1h",
      "range_40m_fov_130_1h",
  ]
  assert len(scaling) == 3 * len(data_scaling.SEEDS)
  grid_twin = {
      "av_grade_1h": ("range_fov", "range_full_fov_360"),
      "range_20m_fov_70_1h": ("narrow_fov", "range_20m_fov_70"),
      "range_40m_fov_130_1h": ("grid_rest", "range_40m_fov_130"),
  }
  for c, h in scaling:
    assert grid_twin[c] in shared[h]
  others = [
      cells
      for cells in shared.values()
      if not any(g == "data_scaling" for g, _ in cells)
  ]
  assert {frozenset(c) for c in others} == {
      frozenset(
          {
              ("range_fov", "range_full_fov_360"),
              ("quantity_equal_steps", "av_grade_1x"),
              ("geometric", "iou_1_rot_0"),
          }
      ),
      frozenset(
          {
              ("range_fov", "range_20m_fov_360"),
              ("geometric", "range_20m_fov_360"),
          }
      ),
  }


def test_the_geometry_findings_decisive_cell_runs_first_of_its_group():
  # The cells in the order the sittings from sitting 7 on ran them: the
  # borrowed AV-grade cell, then the noisiest cell (the only noisy one the
  # finding's checks read) in iou_1_rot_30's place, the borrowed 20 m last.
  geometric_parts = dict(second_edition.groups())["geometric"]
  order = [c for part in geometric_parts for c in part.steps[0].cells]
  assert order == [
      "iou_1_rot_0",
      second_edition.GEOMETRY_DECISIVE_CELL,
      "iou_0.5_rot_0",
      "iou_0.5_rot_30",
      "iou_0.1_rot_0",
      second_edition.GEOMETRY_SWAPPED_CELL,
      "range_20m_fov_360",
  ]
  noisy = [c for c in geometric.cells() if c["name"].startswith("iou_")]
  noisiest = min(
      noisy,
      key=lambda c: (
          c["overrides"]["degrade.iou"],
          -c["overrides"]["degrade.rotation_noise_deg"],
      ),
  )
  assert noisiest["name"] == second_edition.GEOMETRY_DECISIVE_CELL


def test_the_data_scaling_group_is_the_data_scaling_sweep_on_its_own_workdir(
    expanded,
):
  runs = expanded["data_scaling"]
  assert {folder for folder, _, _ in runs} == {"data_scaling"}
  assert {sweep.seeds for _, sweep, _ in runs} == {data_scaling.SEEDS}
  assert len(data_scaling.SEEDS) >= 3
  # Hash for hash the documented sweep (`experiments.sweep --config
  # configs/sweeps/data_scaling.py:study`): its rows are the group's.
  alone = {
      (r.cell, r.seed): r.config_hash
      for r in plan.expand(data_scaling.get_config("study"))
  }
  assert {(r.cell, r.seed): r.config_hash for _, _, r in runs} == alone
  for _, sweep, run in runs:
    c = run.config
    assert sweep.criteria_edition == findings.CRITERIA_EDITION
    assert c.data.train_hours in data_scaling.HOURS
    assert c.train.max_steps == data_scaling.STEP_BUDGETS[c.data.train_hours]
    assert (c.data.world_seeds, c.eval.closed_loop_agents) == (
        "per_run",
        "log_replay",
    )
    assert not c.finetune.enabled
  # Another --scale_hours / --scale_steps moves the grid, not the curves.
  other = second_edition.Scale(train_hours=0.25, steps=1200)
  moved = second_edition.sweeps("study", other)["data_scaling"]
  assert {(r.cell, r.seed): r.config_hash for r in plan.expand(moved)} == alone


def test_the_narrow_fov_group_is_40m_70deg_and_its_range_neighbours(
    expanded,
):
  runs = expanded["narrow_fov"]
  assert {folder for folder, _, _ in runs} == {"quality_grid"}
  cells = {run.cell for _, _, run in runs}
  base = {"range_40m_fov_70", "range_20m_fov_70", "range_60m_fov_70"}
  assert cells == base | {c + "_ft" for c in base}
  for _, sweep, run in runs:
    assert sweep.seeds == second_edition.SEEDS == (0, 1, 2, 3, 4)
    assert run.config.degrade.fov_deg == 70.0
    assert run.config.degrade.range_m in (20.0, 40.0, 60.0)
    assert run.config.finetune.enabled == run.cell.endswith("_ft")
  # Each cell runs with its twin, in one part (they share the base model).
  ((_, group),) = [
      (n, g) for n, g in second_edition.groups() if n == "narrow_fov"
  ]
  assert [[s.cells for s in part.steps] for part in group] == [
      [(c,), (c + "_ft",)] for c in second_edition.NARROW_FOV_CELLS
  ]
  rest = {run.cell for _, _, run in expanded["grid_rest"]}
  assert not cells & rest and len(rest) == 12


def test_the_av_grade_data_scaling_runs_are_range_fovs_rows_priced_once(
    tmp_path,
):
  groups = second_edition.groups()
  priced = dict(study_budget.priced_groups(groups))
  spent = budget.Spent()
  budget.seconds_of(priced["range_fov"], spent)
  scaling = priced["data_scaling"]
  av_1h = [
      r
      for r, run in zip(
          scaling,
          [
              run
              for part in dict(groups)["data_scaling"]
              for run in study.part_runs(part)
          ],
      )
      if run.cell == "av_grade_1h"
  ]
  assert len(av_1h) == len(data_scaling.SEEDS)
  assert all(r.row in spent.rows for r in av_1h)
  rest = [r for r in scaling if r not in av_1h]
  with_av = budget.seconds_of(scaling, spent.copy())
  assert with_av == budget.seconds_of(rest, spent.copy())
  # Alone (range_fov not kept) they cost what any run of the group does.
  assert budget.seconds_of(av_1h) > 0
  # And the study borrows range_fov's published rows for them.
  results_root, workdir = tmp_path / "results", tmp_path / "work"
  grid_runs = [
      run
      for part in dict(groups)["range_fov"]
      for run in study.part_runs(part)
      if run.cell == "range_full_fov_360"
  ]
  for run in grid_runs:
    report.write_json(
        {
            "cell": run.cell,
            "seed": run.seed,
            "run": run.name,
            "sweep": "quality_grid",
            "edition": results.EDITION,
            "config": config_identity.as_json(run.config),
            "config_hash": run.config_hash,
            "metrics": {"ade": 1.0},
        },
        results.result_path(str(results_root / "quality_grid"), run.name),
    )
  (av_part,) = [
      part
      for part in dict(groups)["data_scaling"]
      if part.steps[0].cells == ("av_grade_1h",)
  ]
  borrowed = study.borrow_identical_rows(
      str(results_root), av_part, str(workdir / "data_scaling")
  )
  assert sorted(borrowed) == [
      f"quality_grid/range_full_fov_360__seed{s} -> av_grade_1h__seed{s}"
      for s in data_scaling.SEEDS
  ]
  assert not study.pending_runs(av_part, str(workdir / "data_scaling"))


# A scale and preset other than the edition's own, as --preset, --scale_hours
# and --scale_steps of experiments.study make them.
OTHER_SETTINGS = ("cpu", second_edition.Scale(train_hours=0.25, steps=1200))


@pytest.mark.parametrize(
    "preset, scale",
    [(second_edition.BASE_PRESET, second_edition.SCALE), OTHER_SETTINGS],
)
def test_each_sweeps_remake_spec_builds_it_again_hash_for_hash(preset, scale):
  for name, made in second_edition.sweeps(preset, scale).items():
    path, spec = made.sweep.remake.split(":", 1)
    assert path == "configs/sweeps/second_edition.py"
    assert spec.split(",")[0] == name
    again = second_edition.get_config(spec)
    assert again.to_dict() == made.to_dict()
    assert [(r.name, r.config_hash) for r in plan.expand(again)] == [
        (r.name, r.config_hash) for r in plan.expand(made)
    ]


def test_the_remake_spec_names_only_what_differs_from_the_editions_own():
  assert second_edition.remake_spec("geometric") == (
      "configs/sweeps/second_edition.py:geometric"
  )
  assert second_edition.remake_spec("geometric", *OTHER_SETTINGS) == (
      "configs/sweeps/second_edition.py:geometric,preset=cpu,hours=0.25,"
      "steps=1200"
  )


@pytest.mark.parametrize(
    "spec, said",
    [
        (None, "name one of the edition's sweeps"),
        ("quality_gird", "not 'quality_gird'"),
        ("quality_grid,hours=2.0", "hours and steps together"),
        ("quality_grid,seeds=3", "not one of preset=P"),
        ("quality_grid,preset=cpu,preset=cpu", "each at most once"),
    ],
)
def test_get_config_refuses_a_spec_it_cannot_build(spec, said):
  with pytest.raises(ValueError, match=said):
    second_edition.get_config(spec)
