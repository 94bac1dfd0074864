"""Sweep expansion, run identities, overrides and result summaries."""

import json
import math
import os

import pytest

from avplan_jax import config_overrides
from avplan_jax.evaluation import report
from avplan_jax.sweeps import plan, results
from avplan_jax.train import inputs
from configs import base
from configs import sweeps
from configs.sweeps import finetune_grid, geometric, quality_grid, quantity_quality
from configs.sweeps import influence, quickstart

SWEEP_FILES = (
    quality_grid,
    finetune_grid,
    geometric,
    quantity_quality,
    influence,
    quickstart,
)


def test_quality_grid_is_the_16_cells_of_the_study():
  runs = plan.expand(quality_grid.get_config("quickstart"))
  pairs = {(r.config.degrade.range_m, r.config.degrade.fov_deg) for r in runs}
  assert pairs == {
      (r, f)
      for r in (20.0, 40.0, 60.0, math.inf)
      for f in (70.0, 130.0, 270.0, 360.0)
  }
  # Same data and epochs in every cell: only the degradation differs.
  assert (
      len({(r.config.data.train_hours, r.config.train.epochs) for r in runs})
      == 1
  )


@pytest.mark.parametrize("preset", ["quickstart", "cpu", "study"])
def test_every_sweep_runs_three_seeds_and_accepts_the_study_preset(preset):
  for module in SWEEP_FILES:
    config = module.get_config(preset)
    assert tuple(config.sweep.seeds) == sweeps.DEFAULT_SEEDS == (0, 1, 2)
    assert config.sweep.preset == preset
    if preset == "quickstart":
      # 36 validation scenes open loop; closed loop on the first 12, in one
      # batch, to stay within the main job's 15 minutes.
      assert config.data.val_hours == 0.25
      assert config.eval.closed_loop_scenes == config.eval.closed_loop_batch
      assert config.eval.closed_loop_scenes == 12
    else:
      assert config.eval.closed_loop_scenes == -1  # every validation scene


def test_finetune_cells_reuse_the_base_training_run():
  grid = {r.cell: r for r in plan.expand(quality_grid.get_config("quickstart"))}
  tuned = {
      r.cell: r for r in plan.expand(finetune_grid.get_config("quickstart"))
  }
  a, b = grid["range_20m_fov_70"], tuned["range_20m_fov_70_ft"]
  assert plan.training_key(a.config) == plan.training_key(b.config)
  assert plan.finetune_key(a.config) != plan.finetune_key(b.config)
  assert plan.training_key(a.config) != plan.training_key(
      grid["range_40m_fov_70"].config
  )


def test_quantity_cells_scale_hours_and_finetune_on_one_x():
  config = quantity_quality.get_config("quickstart")
  runs = {r.cell: r.config for r in plan.expand(config)}
  one_x = runs["av_grade_1x"].data.train_hours
  tuned = runs["range_40m_fov_270_10x_ft"]
  assert tuned.data.train_hours == pytest.approx(10 * one_x)
  assert tuned.finetune.enabled
  assert (
      tuned.data.train_hours * tuned.finetune.train_fraction
      == pytest.approx(one_x)
  )


def test_seeds_enter_config_and_names():
  config = geometric.get_config("quickstart")
  with config.unlocked():
    config.sweep.seeds = (3, 4)
  runs = plan.expand(config)
  assert [r.name for r in runs[:2]] == [
      "iou_1_rot_0__seed3",
      "iou_1_rot_0__seed4",
  ]
  assert runs[1].config.seed == 4 and runs[1].config.degrade.seed == -1
  # The degradation noise follows the run seed: the seeds draw different noise.
  assert inputs.degrade_seed(runs[0].config) != inputs.degrade_seed(
      runs[1].config
  )


def test_an_equal_sweep_config_reuses_its_expansion_a_changed_one_does_not():
  config = geometric.get_config("quickstart")
  first = plan.expand(config)
  again = plan.expand(geometric.get_config("quickstart"))  # equal, new object
  assert again == first and again is not first
  assert all(a is b for a, b in zip(again, first))  # the memo's runs
  with config.unlocked():
    config.sweep.seeds = (7,)
  changed = plan.expand(config)  # same object, other fields: expanded anew
  assert {r.seed for r in changed} == {7}
  assert [r.config_hash for r in changed] == [
      r.config_hash for r in plan._expand(config)
  ]


def test_unknown_override_names_the_cell_and_key():
  with pytest.raises(KeyError, match=r"cell 'bad'.*degrade\.rnage_m"):
    config_overrides.apply_overrides(
        base.get_config(), {"degrade.rnage_m": 1.0}, "sweep 'x' cell 'bad'"
    )
  with pytest.raises(TypeError, match=r"train\.epochs"):
    config_overrides.apply_overrides(
        base.get_config(), {"train.epochs": "many"}
    )


def test_summary_mean_and_spread_over_seeds(tmp_path):
  for seed, ade in ((0, 1.0), (1, 3.0)):
    report.write_json(
        {"cell": "c", "seed": seed, "metrics": {"ade": ade, "note": "x"}},
        results.result_path(str(tmp_path), f"c__seed{seed}"),
    )
  rows = results.read_rows(str(tmp_path))
  (entry,) = results.summarise(rows)
  assert (
      entry["seeds"] == 2
      and entry["ade_mean"] == 2.0
      and entry["ade_std"] == pytest.approx(math.sqrt(2.0))  # ddof 1
  )
  # 95 % interval over the 2 seeds (no per-scene data): 2 +- t(1) * s / sqrt(2),
  # its low bound (2 - 12.7 m) held at 0, the least an ADE can be.
  half = 12.7062 * math.sqrt(2.0) / math.sqrt(2.0)
  assert entry["ade_low"] == 0.0
  assert entry["ade_high"] == pytest.approx(2.0 + half, rel=1e-5)
  results.write_summary(str(tmp_path), [entry])
  assert (
      json.loads((tmp_path / "summary.json").read_text())[0]["ade_mean"] == 2.0
  )
  assert (
      (tmp_path / "summary.csv")
      .read_text()
      .splitlines()[0]
      .startswith("cell,seeds")
  )


@pytest.mark.parametrize(
    "flag, named",
    [
        ("--config.degrade.rnage_m=40", "rnage_m"),
        ("--config.train.epochs=many", "epochs"),
    ],
)
def test_command_line_rejects_unknown_keys_and_wrong_types(
    flag, named, tmp_path
):
  import subprocess
  import sys

  done = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.sweep",
          "--config",
          "configs/sweeps/quickstart.py",
          "--workdir",
          str(tmp_path),
          "--dry_run",
          flag,
      ],
      capture_output=True,
      text=True,
      cwd=os.path.dirname(
          os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
      ),
  )
  assert done.returncode != 0
  assert named in done.stderr
  assert not os.listdir(tmp_path)  # failed at start-up: nothing written


def test_the_equal_steps_arm_gives_10x_data_the_1x_cells_steps():
  config = quantity_quality.get_config("study")
  runs = {r.cell: r.config for r in plan.expand(config)}
  one_x = runs["av_grade_1x"]
  # The study preset: 3 epochs x floor(0.25 h x 36000 / 3 / 32) = 3 x 93.
  assert quantity_quality.one_x_steps(one_x) == 279
  names = [c["name"] for c in config.sweep.cells]
  paper = [n for n in names if n.endswith(("_10x", "_10x_ft"))]
  equal = [n for n in names if quantity_quality.EQUAL_STEPS_SUFFIX in n]
  # One equal-steps cell per paper 10x cell, listed after all of them.
  assert sorted(
      n.replace(quantity_quality.EQUAL_STEPS_SUFFIX, "") for n in equal
  ) == sorted(paper)
  assert names.index(equal[0]) > max(names.index(n) for n in paper)
  for name in equal:
    twin = runs[name.replace(quantity_quality.EQUAL_STEPS_SUFFIX, "")]
    arm = runs[name]
    assert (
        arm.data.train_hours
        == twin.data.train_hours
        == pytest.approx(10 * one_x.data.train_hours)
    )
    assert (arm.degrade.range_m, arm.degrade.fov_deg) == (
        twin.degrade.range_m,
        twin.degrade.fov_deg,
    )
    assert arm.finetune.enabled == twin.finetune.enabled
    assert arm.train.max_steps == 279 and twin.train.max_steps == -1
    # Fine-tuning (2 epochs of the 1x quantity) stays under the cap.
    assert arm.finetune.epochs * 93 < arm.train.max_steps
