"""Dataset summary: exact values on a hand-made store, the real scene and the CLI."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from avplan_jax.data import datasets
from avplan_jax.data import describe
from avplan_jax.data import l5_zarr
from avplan_jax.data import structs
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.dataset import generate
from configs import base
from tests import l5_store_factory as factory
from tests import shared_data

REPO = Path(__file__).resolve().parents[2]
OPTIONS = factory.read_options(
    max_scene_frames=5, history_frames=2, future_frames=3
)  # a sample needs 6 frames


def _records():
  """Two scenes (6 and 3 frames, 2 agents and 1 face per frame), with damage.

  Scene 0's ego drives at 1 m per 0.1 s; scene 1's ego stands still at (100,
  200). Agent 0 is 10 m ahead of the moving ego (sqrt(10^2 + 3^2) < 20 m);
  agent 1 is 20 m ahead (> 20 m). Row 1 (scene 0, frame 0, agent 1) has a NaN
  centroid, row 15 (scene 1, frame 1, agent 1) fails the label filter, and row 2
  (scene 0, frame 1, agent 0) is a pedestrian.
  """
  records = factory.scene_records(frames_per_scene=(6, 3))
  records["frames"]["ego_translation"][6:, 0] = factory.EGO_START[0]
  agents = records["agents"]
  agents["centroid"][1, 0] = np.nan
  agents["label_probabilities"][15] = 0.0
  agents["label_probabilities"][15, structs.L5_LABEL_INDEX["UNKNOWN"]] = 1.0
  agents["label_probabilities"][2] = 0.0
  agents["label_probabilities"][2, structs.L5_LABEL_INDEX["PEDESTRIAN"]] = 1.0
  return records


@pytest.fixture()
def summary(tmp_path):
  factory.write_store(tmp_path / "d.zarr", _records())
  config = base.get_config()
  source = datasets.open_scene_source(tmp_path, config)
  return describe.describe_source(source, OPTIONS, progress=False)


def test_counts_and_per_frame_spread(summary):
  assert (summary["scenes"], summary["frames"]) == (2, 9)
  assert math.isclose(summary["hours"], 9 / 36000)
  agents = summary["agents"]
  assert (agents["rows"], agents["kept_rows"]) == (18, 16)
  assert (
      agents["rows_nonfinite"],
      agents["rows_below_threshold"],
      agents["rows_bad_extent"],
      agents["frames_without_agents"],
  ) == (1, 1, 0, 0)
  assert agents["per_frame_before_filter"] == {
      "mean": 2.0,
      "median": 2.0,
      "p10": 2.0,
      "p90": 2.0,
      "max": 2.0,
  }
  # Kept per frame: [1, 2, 2, 2, 2, 2] and [2, 1, 2].
  assert math.isclose(agents["per_frame_after_filter"]["mean"], 16 / 9)
  assert agents["per_frame_after_filter"]["median"] == 2.0


def test_labels_and_distance_bands(summary):
  assert summary["labels_of_kept_agents"] == {"CAR": 15, "PEDESTRIAN": 1}
  # Near agent 0: 6 rows in scene 0 (10.4 m) and 3 in scene 1 (10.4 to 12.4 m);
  # agent 1 kept rows (5 + 2) are all 20.2 to 22.2 m away.
  within = summary["kept_agents_within"]
  assert math.isclose(within["20m"], 9 / 16)
  assert within["40m"] == within["60m"] == within["100m"] == 1.0


def test_faces_speed_and_scene_lengths(summary):
  # Face f0 is ACTIVE on even frames: 3 of 6 and 2 of 3.
  assert summary["traffic_light_faces"] == {
      "rows": 9,
      "per_frame_mean": 1.0,
      "active_fraction": 5 / 9,
  }
  speed = summary["ego_speed_mps"]  # 5 steps at 10 m/s, 2 standing still
  assert math.isclose(speed["mean"], 50 / 7, rel_tol=1e-9)
  assert math.isclose(speed["p50"], 10.0) and math.isclose(speed["max"], 10.0)
  assert speed["p10"] == 0.0 and math.isclose(speed["stopped_fraction"], 2 / 7)
  length = summary["scene_length"]
  assert (length["min_frames"], length["max_frames"]) == (3, 6)
  assert length["short_scene_indices"] == [1] and length["short_scenes"] == 1
  assert length["truncated_scene_indices"] == [0]
  assert summary["map"]["lanes"] == 0


def test_fields_of_view_tracks_label_shares_and_events(tmp_path):
  records = _records()
  centroid = records["agents"]["centroid"]
  centroid[4] = (92.0, 200.0)  # scene 0, frame 2 (ego at 102, 200): behind
  centroid[6] = (103.0, 210.0)  # frame 3 (ego at 103, 200): on the left
  factory.write_store(tmp_path / "d.zarr", records)
  events = [
      {"stop_at_light": 2, "lane_change": 1, "frames_by_reason": {"a": 1.0}},
      {"stop_at_light": 1, "lane_change": 0, "frames_by_reason": {"a": 1.0}},
  ]
  (tmp_path / describe.EVENTS_FILE).write_text(json.dumps(events))
  source = datasets.open_scene_source(tmp_path, base.get_config())
  summary = describe.describe_source(source, OPTIONS, progress=False)
  assert summary["kept_agents_in_fov"] == {
      "70deg": 14 / 16,
      "130deg": 14 / 16,
      "270deg": 15 / 16,
  }
  # Kept rows per track: scene 0 tracks 1 and 2: 6 and 5 (one NaN row);
  # scene 1: 3 and 2 (one row below the label threshold).
  assert summary["kept_tracks"] == {
      "tracks": 4,
      "per_scene": 2.0,
      "mean_frames": 4.0,
      "p10_frames": 2.3,
      "p50_frames": 4.0,
      "p90_frames": 5.7,
  }
  assert summary["label_shares_of_kept_agents"] == {
      "CAR": 15 / 16,
      "PEDESTRIAN": 1 / 16,
  }
  hours = 9 / 36000
  assert summary["expert_events_per_hour"] == pytest.approx(
      {"stop_at_light": 3 / hours, "lane_change": 1 / hours}
  )
  dist = summary["distributions"]
  bearing = np.asarray(dist["bearing_counts"])
  assert bearing.sum() == np.asarray(dist["distance_counts"]).sum() == 16
  assert (
      bearing[0] == 1
      and bearing[
          np.searchsorted(  # -180 deg: behind
              dist["bearing_edges_deg"], 90.0, side="right"
          )
          - 1
      ]
      == 1
  )
  assert sum(dist["speed_counts"]) == 7


def test_no_events_file_no_event_rates(summary):
  assert "expert_events_per_hour" not in summary


def test_table_lists_every_value(summary):
  table = describe.format_summary(summary)
  assert (
      "kept_rows" in table
      and "16" in table.split("kept_rows")[1].split("\n")[0]
  )
  tabulated = {k: v for k, v in summary.items() if k != "distributions"}
  assert "distributions" not in table
  assert table.count("\n") + 1 == (
      _count_leaves(tabulated) + _count_sections(tabulated)
  )


def test_comparison_table_has_a_column_per_dataset(summary):
  other = json.loads(json.dumps(summary))
  other["agents"]["kept_rows"] = 7
  del other["map"]
  lines = describe.format_comparison({"A": summary, "B": other}).splitlines()
  assert lines[0].startswith("A: ") and lines[1].startswith("B: ")
  rows = {line.split()[0]: line.split()[1:] for line in lines[3:]}
  assert rows["agents.kept_rows"] == ["16", "7"]
  assert rows["map.lanes"] == ["0", "-"]
  assert len(rows) == _count_leaves(
      {k: v for k, v in summary.items() if k not in ("distributions", "path")}
  )


def _count_leaves(tree):
  return sum(
      _count_leaves(v) if isinstance(v, dict) else 1 for v in tree.values()
  )


def _count_sections(tree):
  return sum(
      1 + _count_sections(v) for v in tree.values() if isinstance(v, dict)
  )


REAL_ZARR = shared_data.L5_SAMPLE_ZARR


@shared_data.needs_l5_sample
def test_real_scene_summary(tmp_path):
  group = zarr.open_group(str(REAL_ZARR), mode="r")
  agents = group["agents"][:]
  kept = agents["label_probabilities"][:, 3:16].sum(axis=1) > 0.5
  labels = np.bincount(
      agents["label_probabilities"][kept].argmax(axis=1), minlength=17
  )
  faces = group["traffic_light_faces"][:]["traffic_light_face_status"][:, 0]

  source = l5_zarr.L5ZarrDataset(REAL_ZARR, factory.read_options())
  adapter = datasets.L5SceneSource(
      path=str(REAL_ZARR), road_map=source.road_map, dataset=source
  )
  summary = describe.describe_source(
      adapter, factory.read_options(), progress=False
  )
  assert (summary["scenes"], summary["frames"]) == (1, 248)
  assert summary["agents"]["rows"] == 20802 == len(agents)
  assert summary["agents"]["kept_rows"] == kept.sum()
  assert math.isclose(
      summary["agents"]["per_frame_before_filter"]["mean"], 20802 / 248
  )
  assert summary["labels_of_kept_agents"] == {
      structs.L5_LABELS[i]: labels[i] for i in np.flatnonzero(labels)
  }
  assert summary["traffic_light_faces"]["rows"] == 3216
  assert math.isclose(
      summary["traffic_light_faces"]["active_fraction"], (faces > 0.5).mean()
  )
  assert 0.0 < summary["ego_speed_mps"]["max"] < 14.0  # README: up to ~13 m/s


@shared_data.needs_l5_sample
def test_cli_compares_a_synthetic_set_with_the_real_scene(tmp_path):
  synthetic = generate.generate_dataset(
      str(tmp_path / "synth"),
      1 / generate.SCENES_PER_HOUR,
      seed=2,
      frames_per_scene=30,
      warmup_frames=5,
      map_params=cm.MapParams(columns=4, rows=4),
      progress=False,
      workers=1,
  )
  figure = tmp_path / "compare.png"
  command = [
      sys.executable,
      "-m",
      "experiments.describe_data",
      synthetic,
      "--compare",
      str(REAL_ZARR),
      "--figure",
      str(figure),
  ]
  table = subprocess.run(
      command, cwd=REPO, capture_output=True, text=True, check=True
  ).stdout
  rows = {line.split()[0]: line.split()[1:] for line in table.splitlines()}
  assert rows["scenes"] == ["1", "1"] and rows["frames"] == ["30", "248"]
  assert rows["kept_agents_within.40m"][1] == "0.4945"  # the real scene's
  assert rows["expert_events_per_hour.stop_at_light"][1] == "-"
  assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_prints_json(tmp_path):
  factory.write_store(tmp_path / "d.zarr", _records())
  result = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.describe_data",
          str(tmp_path),
          "--json",
          "--config.data.history_frames=2",
          "--config.data.future_frames=3",
          "--config.data.max_scene_frames=5",
      ],
      cwd=REPO,
      capture_output=True,
      text=True,
      check=True,
  )
  summary = json.loads(result.stdout)
  assert summary["agents"]["kept_rows"] == 16
  assert summary["scene_length"]["short_scene_indices"] == [1]
