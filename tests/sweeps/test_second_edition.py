"""The second edition's plan: one scale, 5 seeds, per-run worlds, priority groups."""

import math

import pytest

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import parts
from avplan_jax.sweeps import plan
from avplan_jax.workflows import study
from configs import base as base_config
from configs.sweeps import (
    finetune_grid,
    geometric,
    influence,
    learning_curve,
    quality_grid,
    quantity_quality,
    second_edition,
)


@pytest.fixture(scope="module")
def grouped():
  """{group: [(sweep name, plan.Run)]} of the plan at its SCALE."""
  return {
      name: [
          (step.sweep_config.sweep, run)
          for part in group
          for step in part.steps
          for run in study.part_runs(parts.Part(part.name, (step,)))
      ]
      for name, group in second_edition.groups()
  }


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
  for module in (
      quality_grid,
      finetune_grid,
      geometric,
      influence,
      quantity_quality,
  ):
    sweep = module.get_config("study").sweep
    expected = sorted(
        (c["name"], s) for c in sweep.cells for s in second_edition.SEEDS
    )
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
  scale = second_edition.SCALE
  defaults = base_config.get_config().finetune
  for runs in grouped.values():
    for sweep, run in runs:
      c = run.config
      assert sweep.seeds == (0, 1, 2, 3, 4)
      assert sweep.criteria_edition == 2 == findings.CRITERIA_EDITION
      assert c.data.world_seeds == "per_run"
      assert c.eval.closed_loop_agents == "log_replay"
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
