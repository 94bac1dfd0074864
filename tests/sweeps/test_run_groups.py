"""Result rows grouped by training setting: settings, stats, grid, quantity, influence."""

import math

import numpy as np
import pytest

from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.run_groups import AV_GRADE, Perception, Setting
from tests import sweep_rows


def test_setting_read_from_config_survives_json_infinity(tmp_path):
  rows = [
      sweep_rows.row(
          "x", 0, 1.0, range_m=20.0, fov_deg=270.0, hours=2.0, finetune=True
      ),
      sweep_rows.row("y", 0, 1.0, iou=0.1, rotation_deg=30.0),
  ]
  sweep_rows.write_rows(tmp_path, rows)
  text = (tmp_path / "results" / "y__seed0.json").read_text()
  assert '"range_m": Infinity' in text
  by_run = {r["run"]: r for r in results.read_rows(str(tmp_path))}
  assert run_groups.setting_of(by_run["x__seed0"]) == Setting(
      2.0, Perception(20.0, 270.0, 1.0, 0.0), True
  )
  assert run_groups.setting_of(by_run["y__seed0"]) == Setting(
      1.0, Perception(math.inf, 360.0, 0.1, 30.0), False
  )


def test_setting_labels():
  assert AV_GRADE.label() == "AV-grade"
  assert Perception(20.0, 270.0, 1.0, 0.0).label() == "20 m / 270°"
  assert Perception(math.inf, 130.0, 1.0, 0.0).label() == "full / 130°"
  assert Perception(math.inf, 360.0, 0.1, 30.0).label() == "IoU 0.1 / rot 30°"
  assert Setting(10.0, Perception(40.0, 360.0, 1.0, 0.0), True).label() == (
      "40 m / 360° · 10 h + FT"
  )


def test_bad_rows_name_run_and_field():
  row = sweep_rows.row("cellA", 3, 1.0)
  del row["config"]["degrade"]["fov_deg"]
  with pytest.raises(ValueError, match=r"cellA__seed3.*degrade\.fov_deg"):
    run_groups.setting_of(row)
  row = sweep_rows.row("cellB", 0, 1.0)
  row["config"]["finetune"]["enabled"] = "yes"
  with pytest.raises(
      ValueError, match=r"cellB__seed0.*finetune\.enabled.*'yes'"
  ):
    run_groups.setting_of(row)
  row = sweep_rows.row("cellC", 0, 1.0)
  row["metrics"]["ade"] = "1.0"
  with pytest.raises(ValueError, match=r"cellC__seed0.*metrics\.ade"):
    run_groups.metric_value(row, "ade")


def test_metric_value_missing_or_null_is_nan():
  row = sweep_rows.row("c", 0, 1.0)
  row["metrics"]["collision_rate"] = None
  assert math.isnan(run_groups.metric_value(row, "collision_rate"))
  assert math.isnan(run_groups.metric_value(row, "no_such_metric"))
  assert math.isnan(
      run_groups.metric_value(row, "ade", "metrics_before_finetune")
  )


def test_stats_match_results_summary_and_skip_nan():
  rows = [
      sweep_rows.row("c", 0, 1.0, collision_rate=0.5),
      sweep_rows.row("c", 1, 2.0, collision_rate=math.nan),
      sweep_rows.row("c", 2, 4.5, collision_rate=0.25),
  ]
  (group,) = run_groups.group_by_setting(rows).values()
  (entry,) = results.summarise(rows)
  ade = group.stat("ade")
  # mean 7.5 / 3 = 2.5; sample std sqrt((2.25 + 0.25 + 4) / (3 - 1)).
  assert ade == (2.5, math.sqrt(6.5 / 2), 3)
  assert (ade.mean, ade.std) == (entry["ade_mean"], entry["ade_std"])
  # Two finite values 0.5, 0.25: sample std 0.125 sqrt(2).
  assert group.stat("collision_rate") == (0.375, 0.125 * math.sqrt(2), 2)
  assert group.stat("missing").n == 0


def test_one_seed_measures_no_spread():
  (group,) = run_groups.group_by_setting([sweep_rows.row("c", 0, 1.0)]).values()
  (entry,) = results.summarise([sweep_rows.row("c", 0, 1.0)])
  assert group.stat("ade").mean == entry["ade_mean"] == 1.0
  assert math.isnan(group.stat("ade").std) and math.isnan(entry["ade_std"])


def test_same_config_under_two_names_pools_into_one_group():
  rows = [
      sweep_rows.row("av_grade_1x", 0, 1.0),
      sweep_rows.row("range_full_fov_360", 1, 2.0),
      sweep_rows.row("range_20m_fov_360", 0, 3.0, range_m=20.0),
  ]
  groups = run_groups.group_by_setting(rows)
  av = groups[Setting(1.0, AV_GRADE, False)]
  assert av.cells == ("av_grade_1x", "range_full_fov_360")
  assert av.stat("ade") == (1.5, math.sqrt(0.5), 2)
  assert len(groups) == 2


def test_one_model_under_two_names_counts_once_keeping_influence():
  # Same setting and seed: the sweep plan trains one model for both cells.
  infl = sweep_rows.influence(
      ([1] * 11, [0] * 11, [0] * 11),
      ([1] * 12, [0] * 12, [0] * 12),
      ([1] * 3, [0] * 3, [0] * 3),
  )
  rows = [
      sweep_rows.row("av_grade_1x", 0, 1.0),
      sweep_rows.row("range_full_fov_360", 0, 1.0, influence=infl),
      sweep_rows.row("av_grade_1x", 1, 2.0),
  ]
  (group,) = run_groups.group_by_setting(rows).values()
  assert group.cells == ("av_grade_1x", "range_full_fov_360")
  assert [r["run"] for r in group.rows] == [
      "range_full_fov_360__seed0",
      "av_grade_1x__seed1",
  ]
  assert group.stat("ade") == (1.5, math.sqrt(0.5), 2)


def test_one_setting_with_two_models_is_an_error():
  small = sweep_rows.row("a", 0, 1.0)
  large = sweep_rows.row("b", 1, 1.0)
  large["config"]["model"]["name"] = "resnet18"
  with pytest.raises(
      ValueError, match=r"'a__seed0' and 'b__seed1'.*config\.model"
  ):
    run_groups.group_by_setting([small, large])


def test_one_setting_on_two_generator_versions_is_an_error():
  now = sweep_rows.row("a", 0, 1.0)
  older = sweep_rows.row("b", 1, 1.0)
  del older["config"]["data"]["synthetic_generator_version"]  # version 4
  assert [run_groups.world_generator(r) for r in (now, older)] == [5, 4]
  with pytest.raises(ValueError, match=r"generator versions 5 and 4"):
    run_groups.group_by_setting([now, older])
  # Rows on L5 scenes have no generator.
  for row in (now, older):
    row["config"]["data"]["source"] = "l5"
  (group,) = run_groups.group_by_setting([now, older]).values()
  assert len(group.rows) == 2


def test_base_stat_reads_before_finetune_metrics():
  rows = [
      sweep_rows.row("ft", 0, 1.0, finetune=True, before=(3.0, 0.1)),
      sweep_rows.row("plain", 0, 2.0),
  ]
  groups = run_groups.group_by_setting(rows)
  base = groups[Setting(1.0, AV_GRADE, True)].base_stat("ade")
  assert (base.mean, base.n) == (3.0, 1) and math.isnan(base.std)
  plain = groups[Setting(1.0, AV_GRADE, False)].base_stat("ade")
  assert (plain.mean, plain.n) == (2.0, 1)


def test_grid_table_is_the_mean_of_each_cells_seeds_nan_where_missing():
  # ADE = range index + FoV index / 10, seeds at +-0.25 except one missing cell.
  def ade(r, f):
    return sweep_rows.RANGES.index(r) + sweep_rows.FOVS.index(f) / 10

  rows = [
      r
      for r in sweep_rows.grid_rows(ade, seed_offsets=(-0.25, 0.5))
      if r["cell"] != "r60_f130"
  ]
  # A 10 h cell and a fine-tuned cell must not enter the 1 h plain grid.
  rows += [
      sweep_rows.row("big", 0, 99.0, range_m=20.0, fov_deg=70.0, hours=10.0),
      sweep_rows.row("ft", 0, 7.0, range_m=40.0, fov_deg=270.0, finetune=True),
  ]
  groups = run_groups.group_by_setting(rows)
  table = run_groups.grid_table(groups, "ade")
  expected = np.array(
      [[i + j / 10 + 0.125 for j in range(4)] for i in range(4)]
  )
  expected[2, 1] = np.nan
  np.testing.assert_allclose(table, expected, rtol=0, atol=1e-12)
  stats = run_groups.grid_stats(groups, "ade")
  assert stats[(math.inf, 360.0)].n == 2
  # Two seeds 0.375 either side of their mean: sample std 0.375 sqrt(2).
  assert stats[(math.inf, 360.0)].std == pytest.approx(0.375 * math.sqrt(2))
  finetuned = run_groups.grid_table(groups, "ade", finetune=True)
  assert finetuned[1, 2] == 7.0 and np.isnan(finetuned).sum() == 15
  assert run_groups.grid_table(groups, "ade", train_hours=10.0)[0, 0] == 99.0


def test_grid_of_rows_without_grid_cells_is_all_nan():
  groups = run_groups.group_by_setting([sweep_rows.row("g", 0, 1.0, iou=0.5)])
  assert run_groups.grid_hours(groups) is None
  assert np.isnan(run_groups.grid_table(groups, "ade")).all()


def test_quantity_comparison_found_by_config_not_names():
  rows = [
      sweep_rows.row("alpha", 0, 1.5, hours=1.0),
      sweep_rows.row("beta", 0, 1.0, hours=10.0),
      sweep_rows.row("gamma", 0, 1.25, hours=10.0, range_m=40.0, fov_deg=270.0),
      sweep_rows.row(
          "delta",
          0,
          1.1,
          hours=10.0,
          range_m=40.0,
          fov_deg=270.0,
          finetune=True,
          before=(1.25, 0.01),
      ),
      sweep_rows.row(
          "eps",
          0,
          1.3,
          hours=10.0,
          range_m=20.0,
          fov_deg=360.0,
          finetune=True,
          before=(1.4, 0.01),
      ),
      # Named like the 10x AV-grade cell, but degraded and at 1 h.
      sweep_rows.row("av_grade_10x", 0, 9.0, hours=1.0, range_m=20.0),
  ]
  comparison = run_groups.quantity_comparison(run_groups.group_by_setting(rows))
  assert comparison.hours_1x == 1.0
  assert comparison.av_1x.cells == ("alpha",)
  assert comparison.av_10x.cells == ("beta",)
  (p1, plain1, ft1), (p2, plain2, ft2) = comparison.degraded
  assert (p1, plain1, ft1.cells) == (
      Perception(20.0, 360.0, 1.0, 0.0),
      None,
      ("eps",),
  )
  assert (p2, plain2.cells, ft2.cells) == (
      Perception(40.0, 270.0, 1.0, 0.0),
      ("gamma",),
      ("delta",),
  )


def _capped(row, max_steps):
  row["config"]["train"]["max_steps"] = max_steps
  return row


def test_the_equal_steps_arm_is_its_own_setting_beside_the_papers_cell():
  rows = [
      sweep_rows.row("one_x", 0, 1.5, hours=1.0),
      sweep_rows.row("av_10x", 0, 1.0, hours=10.0),
      _capped(sweep_rows.row("av_10x_eq", 0, 1.2, hours=10.0), 120),
      sweep_rows.row("cut_10x", 0, 1.25, hours=10.0, range_m=40.0),
      _capped(
          sweep_rows.row("cut_10x_eq", 0, 1.4, hours=10.0, range_m=40.0), 120
      ),
      _capped(
          sweep_rows.row(
              "cut_10x_eq_ft",
              0,
              1.3,
              hours=10.0,
              range_m=40.0,
              finetune=True,
              before=(1.4, 0.01),
          ),
          120,
      ),
  ]
  # Same hours and perception, different caps: two groups, not an error.
  groups = run_groups.group_by_setting(rows)
  assert len(groups) == 6
  labels = {g.cells[0]: g.label for g in groups.values()}
  assert labels["av_10x_eq"] == "AV-grade · 10 h · 120 steps"
  assert labels["av_10x"] == "AV-grade · 10 h"
  comparison = run_groups.quantity_comparison(groups)
  # The paper's protocol (what the findings read): uncapped like 1x.
  assert comparison.av_10x.cells == ("av_10x",)
  assert comparison.degraded[0][1].cells == ("cut_10x",)
  assert comparison.degraded[0][2] is None  # no paper FT cell was run
  assert comparison.av_10x_equal_steps.cells == ("av_10x_eq",)
  ((perception, plain, tuned),) = comparison.degraded_equal_steps
  assert perception.range_m == 40.0
  assert (plain.cells, tuned.cells) == (("cut_10x_eq",), ("cut_10x_eq_ft",))
  # A setting with one cap has no equal-steps group.
  assert (
      run_groups.equal_steps_group(
          groups, 1.0, run_groups.AV_GRADE, False, paper_max_steps=-1
      )
      is None
  )
  # Without a cap asked for, a lookup takes the longest-trained group.
  assert run_groups.find_group(
      groups, 10.0, run_groups.AV_GRADE, False
  ).cells == ("av_10x",)
  assert run_groups.find_group(
      groups, 10.0, run_groups.AV_GRADE, False, max_steps=120
  ).cells == ("av_10x_eq",)


def test_without_an_equal_steps_arm_the_comparison_has_none():
  rows = [
      sweep_rows.row("one_x", 0, 1.5, hours=1.0),
      sweep_rows.row("cut_10x", 0, 1.25, hours=10.0, range_m=40.0),
  ]
  comparison = run_groups.quantity_comparison(run_groups.group_by_setting(rows))
  assert comparison.av_10x_equal_steps is None
  assert comparison.degraded_equal_steps == ()


def test_no_quantity_comparison_without_tenfold_cells():
  rows = [
      sweep_rows.row("a", 0, 1.0),
      sweep_rows.row("b", 0, 1.0, range_m=20.0),
  ]
  assert (
      run_groups.quantity_comparison(run_groups.group_by_setting(rows)) is None
  )


def test_pooled_influence_sums_counts_and_recomputes_fractions():
  first = sweep_rows.influence(
      ([10] * 11, [2] + [0] * 10, [1] * 11),
      ([5] * 12, [0] * 12, [0] * 12),
      ([4, 0, 2], [1, 0, 0], [0, 0, 1]),
  )
  second = sweep_rows.influence(
      ([10] * 11, [4] + [0] * 10, [0] * 11),
      ([5] * 12, [1] * 12, [0] * 12),
      ([4, 0, 2], [3, 0, 0], [0, 0, 0]),
  )
  rows = [
      sweep_rows.row("c", 0, 1.0, influence=first),
      sweep_rows.row("c", 1, 1.0, influence=second),
      sweep_rows.row("c", 2, 1.0),
  ]
  pooled = run_groups.pooled_influence(rows)
  assert pooled["runs"] == 2
  np.testing.assert_array_equal(pooled["by_distance"]["very"][:2], [6, 0])
  assert pooled["by_distance"]["very_fraction"][0] == 6 / 20
  assert pooled["by_distance"]["slightly_fraction"][3] == 1 / 20
  assert pooled["by_sector"]["very_fraction"][0] == 4 / 8
  assert np.isnan(
      pooled["by_sector"]["very_fraction"][1]
  )  # no agent at the side
  assert run_groups.pooled_influence([sweep_rows.row("c", 0, 1.0)]) is None


def test_pooled_influence_rejects_different_bins():
  def counts(bins):
    return ([1] * bins, [0] * bins, [0] * bins)

  base = sweep_rows.influence(counts(11), counts(12), counts(3))
  other = sweep_rows.influence(counts(11), counts(12), counts(3))
  other["by_distance"]["edges"] = [5.0 * i for i in range(11)]
  rows = [
      sweep_rows.row("c", 0, 1.0, influence=base),
      sweep_rows.row("c", 1, 1.0, influence=other),
  ]
  with pytest.raises(ValueError, match=r"c__seed1.*by_distance\.edges"):
    run_groups.pooled_influence(rows)
