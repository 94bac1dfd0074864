"""Sweep figures: each writes a PNG; the data that feeds them is exact."""

import math
import os

import numpy as np
import pytest

from avplan_jax.plots import sweep_figures
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.intervals import Interval
from tests import sweep_rows

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _is_png(path):
  with open(path, "rb") as f:
    return os.path.getsize(path) > 1000 and f.read(8) == PNG_SIGNATURE


def _influence(far_very):
  return sweep_rows.influence(
      ([10] * 11, [3, 3] + [far_very] * 9, [0] * 11),
      ([10] * 12, [1] * 12, [0] * 12),
      ([40, 40, 40], [6, 2, 1], [0, 0, 0]),
  )


def every_kind_of_row():
  """Grid (2 seeds, one closed-loop n/a), fine-tuned grid, quantity, noise, influence."""
  rows = sweep_rows.grid_rows(
      lambda r, f: 1.0 + (r == 20.0), seed_offsets=(-0.25, 0.25)
  )
  rows[0]["metrics"]["collision_rate"] = math.nan
  rows += sweep_rows.grid_rows(
      lambda r, f: 1.125, finetune=True, before=(2.0, 0.01)
  )
  rows += [
      sweep_rows.row("av10", 0, 0.5, hours=10.0),
      sweep_rows.row("d10", 0, 0.75, hours=10.0, range_m=40.0, fov_deg=270.0),
      sweep_rows.row(
          "d10ft",
          0,
          0.625,
          hours=10.0,
          range_m=40.0,
          fov_deg=270.0,
          finetune=True,
          before=(0.75, 0.01),
      ),
  ]
  rows += [
      sweep_rows.row(
          f"iou{iou:g}_rot{rot:g}",
          0,
          1.0 + (1 - iou) / 10,
          iou=iou,
          rotation_deg=rot,
      )
      for iou in (0.5, 0.1)
      for rot in (0.0, 30.0)
  ]
  rows += [
      sweep_rows.row("av_infl", 2, 1.0, influence=_influence(1)),
      sweep_rows.row("r20_infl", 0, 2.0, range_m=20.0, influence=_influence(0)),
  ]
  return rows


def test_cell_annotation():
  assert sweep_figures.cell_annotation(Interval(1.25, 1.125, 1.5, 2)) == (
      "1.25\n[1.12, 1.50]"
  )
  # Trailing zeros stay: a cell at 1.001 must not read as the integer "1".
  assert sweep_figures.cell_annotation(Interval(1.001, 0.819, 1.19, 5)) == (
      "1.00\n[0.819, 1.19]"
  )
  assert sweep_figures.cell_annotation(
      Interval(0.0123456, math.nan, math.nan, 1)
  ) == ("0.0123\n1 seed")
  assert sweep_figures.cell_annotation(
      Interval(math.nan, math.nan, math.nan, 0)
  ) == ("n/a")
  assert sweep_figures.cell_annotation(None) == "n/a"


def test_heatmap_of_an_empty_grid_is_drawn_blank(tmp_path):
  rows = [sweep_rows.row("noisy", 0, 1.0, iou=0.5)]
  assert _is_png(
      sweep_figures.plot_grid_heatmap(rows, "ade", str(tmp_path / "h.png"))
  )


def test_figures_without_their_cells_raise(tmp_path):
  rows = [sweep_rows.row("only", 0, 1.0)]
  with pytest.raises(ValueError, match="plot_quantity_bars"):
    sweep_figures.plot_quantity_bars(rows, str(tmp_path / "x.png"))
  with pytest.raises(ValueError, match="plot_geometric_noise"):
    sweep_figures.plot_geometric_noise(rows, str(tmp_path / "x.png"))
  with pytest.raises(ValueError, match="plot_influence_comparison"):
    sweep_figures.plot_influence_comparison(rows, str(tmp_path / "x.png"))
  with pytest.raises(ValueError, match=r"plot_step_curves.*'other'"):
    sweep_figures.plot_step_curves(rows, ["other"], str(tmp_path / "x.png"))
  assert not os.path.exists(tmp_path / "x.png")


def test_quantity_bars_in_study_order():
  groups = run_groups.group_by_setting(every_kind_of_row())
  bars = sweep_figures.quantity_bars(
      run_groups.quantity_comparison(groups), "ade"
  )
  assert [(label, kind, iv.estimate) for label, kind, iv in bars] == [
      ("AV-grade 1x", "av_1x", 1.0),
      ("40 m / 270° 10x", "degraded_10x", 0.75),
      ("40 m / 270° 10x + FT", "degraded_10x_ft", 0.625),
      ("AV-grade 10x", "av_10x", 0.5),
  ]
  assert (
      bars[0][2].seeds == 3
  )  # two grid seeds and the influence run's seed 2 pool


def test_error_bars_are_asymmetric_and_zero_without_an_interval():
  bars = sweep_figures.error_bars(
      [Interval(1.0, 0.75, 1.5, 3), Interval(2.0, math.nan, math.nan, 1)]
  )
  np.testing.assert_array_equal(bars, [[0.25, 0.0], [0.5, 0.0]])


def test_quantity_series_keeps_lines_and_compared_settings():
  groups = run_groups.group_by_setting(every_kind_of_row())
  series = sweep_figures.quantity_series(groups)
  labels = {
      (p.label(), ft): [h for h, _ in points]
      for (p, ft), points in series.items()
  }
  assert labels == {
      ("40 m / 270°", False): [1.0, 10.0],
      ("40 m / 270°", True): [1.0, 10.0],
      ("AV-grade", False): [1.0, 10.0],
      ("AV-grade", True): [1.0],
  }


def test_geometric_lines_one_per_rotation():
  lines = sweep_figures.geometric_lines(
      run_groups.group_by_setting(every_kind_of_row())
  )
  assert sorted(lines) == [0.0, 30.0]
  assert [(iou, iv.estimate) for iou, iv in lines[0.0]] == [
      (0.1, 1.09),
      (0.5, 1.05),
      (1.0, 1.0),
  ]
  assert [iou for iou, _ in lines[30.0]] == [0.1, 0.5]


def test_step_curves_mean_and_std_over_seeds_skip_nan():
  rows = [
      sweep_rows.row("c", 0, 1.0, step_error=[1.0, 2.0, math.nan]),
      sweep_rows.row("c", 1, 1.0, step_error=[3.0, 2.0, 5.0]),
      sweep_rows.row("d", 0, 1.0, step_error=[]),
  ]
  curves = sweep_figures.step_curves(rows, ["c", "d"])
  assert list(curves) == ["c"]
  mean, std = curves["c"]
  np.testing.assert_array_equal(mean, [2.0, 2.0, 5.0])
  np.testing.assert_array_equal(std, [1.0, 0.0, 0.0])


def test_select_curve_cells_keeps_av_grade_best_and_worst():
  rows = [
      sweep_rows.row(f"c{i}", 0, float(i), range_m=20.0 + i) for i in range(10)
  ]
  rows += [sweep_rows.row("av", 0, 5.5)]
  assert sweep_figures.select_curve_cells(rows, max_cells=5) == [
      "av",
      "c0",
      "c1",
      "c8",
      "c9",
  ]
  assert sweep_figures.select_curve_cells(rows[:3]) == ["c0", "c1", "c2"]


def test_write_all_figures_draws_what_the_rows_allow(tmp_path):
  full, minimal = tmp_path / "full", tmp_path / "minimal"
  sweep_rows.write_rows(full, every_kind_of_row())
  sweep_rows.write_rows(minimal, [sweep_rows.row("only", 0, 1.0)])
  names = [
      "grid_collision_rate.png",
      "grid_ade.png",
      "grid_ade_finetuned.png",
      "quantity_bars.png",
      "quantity_lines.png",
      "geometric_noise.png",
      "influence.png",
      "step_error.png",
  ]
  paths = sweep_figures.write_all_figures(str(full))
  assert paths == [str(full / "figures" / n) for n in names]
  assert all(_is_png(p) for p in paths)
  assert sweep_figures.write_all_figures(str(minimal)) == [
      str(minimal / "figures" / "step_error.png")
  ]
