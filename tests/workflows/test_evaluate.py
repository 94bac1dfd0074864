"""Checkpoint evaluation: clear errors on bad workdirs, and one end-to-end run."""

import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import optax
import pytest
from PIL import Image

from avplan_jax.workflows import evaluate as run
from avplan_jax.model import planner
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import checkpoint
from avplan_jax.train import loop
from avplan_jax.train import run_config
from avplan_jax.train import state as state_lib
from configs import base
from tests import planner_weights
from tests import shared_data

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)
REAL_SCENE = str(shared_data.L5_SAMPLE_DIR)
STEP = 3


def tiny_config(root):
  config = base.get_config()
  config.model.name, config.model.width = "resnet_tiny", 4
  config.raster.size, config.raster.pixel_size = (32, 32), 2.0
  config.raster.map_layers = (
      False  # halves the compile time; wiring is the point
  )
  config.data.history_frames = 1
  config.data.root = str(root / "data")
  config.data.max_agents, config.data.max_lanes = 8, 4
  config.data.max_scene_agents, config.data.max_scene_lanes = 128, 16
  config.data.frame_stride = 10  # evaluation must use every frame anyway
  config.eval.batch_size = 128
  config.eval.closed_loop_scenes, config.eval.closed_loop_batch = 1, 1
  config.eval.influence, config.eval.influence_samples = True, 4
  return config


def make_workdir(tmp_path):
  """A training workdir as the loop leaves it: config.json + one checkpoint."""
  config = tiny_config(tmp_path)
  workdir = str(tmp_path / "run")
  os.makedirs(workdir)
  run_config.save_config(config, workdir)
  model = planner.planner_from_config(config)
  raster_params = rasterize.RasterParams.from_config(config.raster)
  variables = planner_weights.random_variables(
      model, (1, 32, 32, rasterize.num_channels(raster_params))
  )
  state = state_lib.create_train_state(model, optax.sgd(0.1), variables)
  with checkpoint.Checkpointer(loop.checkpoint_dir(workdir), 1, 2) as saver:
    saver.save(state, STEP, force=True)
    saver.wait()
  return workdir


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  return make_workdir(tmp_path_factory.mktemp("evaluate"))


def test_missing_config_is_named(tmp_path):
  with pytest.raises(FileNotFoundError, match=r"config\.json: not found"):
    run.load_run_config(str(tmp_path))


def test_unreadable_or_unfitting_config_is_named(tmp_path):
  (tmp_path / "config.json").write_text("{not json")
  with pytest.raises(ValueError, match=rf"{tmp_path}/config.json: cannot read"):
    run.load_run_config(str(tmp_path))
  (tmp_path / "config.json").write_text(json.dumps({"model": {"depth": 3}}))
  with pytest.raises(ValueError, match=r"model\.depth"):
    run.load_run_config(str(tmp_path))


def test_saved_config_round_trips(workdir, tmp_path):
  config = run.load_run_config(workdir)
  expected = tiny_config(tmp_path)
  for section in ("model", "raster", "eval", "train"):
    assert config[section].to_dict() == expected[section].to_dict(), section
  assert config.raster.size == (32, 32) and config.data.frame_stride == 10
  assert run.evaluation_config(config, None).data.frame_stride == 1
  strided = run.evaluation_config(
      config, None, {"eval.open_loop_frame_stride": 3}
  )
  assert strided.data.frame_stride == 3
  with pytest.raises(
      ValueError, match="open_loop_frame_stride must be >= 1, got 0"
  ):
    run.evaluation_config(config, None, {"eval.open_loop_frame_stride": 0})


def test_missing_checkpoints_are_named(tmp_path, workdir):
  config = run.load_run_config(workdir)
  with pytest.raises(FileNotFoundError, match="no checkpoint folder"):
    run.restore_model(config, str(tmp_path))
  with pytest.raises(
      FileNotFoundError, match=r"no checkpoint of step 9; available: \[3\]"
  ):
    run.restore_model(config, workdir, step=9)


def test_config_not_matching_checkpoint_is_named(workdir):
  config = run.load_run_config(workdir)
  with config.unlocked():
    config.model.width = 8
  where = os.path.join(loop.checkpoint_dir(workdir), str(STEP))
  with pytest.raises(
      ValueError,
      match=rf"{where} does not match .*model\.width=8"
      r".*checkpoint \(4,\), config \(8,\)",
  ):
    run.restore_model(config, workdir)


def test_corrupt_checkpoint_is_named(tmp_path, workdir):
  workdir = shutil.copytree(workdir, tmp_path / "copy")
  step_dir = os.path.join(loop.checkpoint_dir(workdir), str(STEP))
  for folder, _, files in os.walk(step_dir):
    for name in files:
      with open(os.path.join(folder, name), "wb") as f:
        f.write(b"\x00garbage")
  # Damage, not a mismatch: the message says so and names the step's folder.
  with pytest.raises(ValueError, match=rf"checkpoint {step_dir} .* is damaged"):
    run.restore_model(run.load_run_config(workdir), workdir)


@shared_data.needs_l5_sample
def test_script_evaluates_checkpoint_on_real_scene(workdir):
  # The entry point as a person runs it (ml_collections reads --config.x=y
  # overrides from the process's own arguments).
  done = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.evaluate",
          f"--workdir={workdir}",
          f"--data={REAL_SCENE}",
          "--config.eval.closed_loop_max_steps=12",
          "--config.eval.closed_loop_agents=both",
      ],
      capture_output=True,
      text=True,
      cwd=REPO_ROOT,
      timeout=600,
  )
  assert done.returncode == 0, done.stderr
  out = os.path.join(workdir, "eval", f"step_{STEP}")
  assert f"step {STEP}: {out}" in done.stdout
  metrics = json.load(open(os.path.join(out, "metrics.json")))
  assert metrics["step"] == STEP and metrics["output_dir"] == out
  # Every frame but the last (no future) of the 248-frame scene, whatever the
  # training frame_stride.
  assert metrics["open_loop"]["num_samples"] == 247
  closed = metrics["closed_loop"]
  assert closed["num_scenes"] == 1 and 1 <= closed["simulated_steps"] <= 12
  assert closed["scene_steps"] == 12 and closed["agents"] == "log_replay"
  assert (
      closed["reactive_num_scenes"] == 1
      and closed["reactive_scene_steps"] == 12
  )
  assert os.path.exists(os.path.join(out, "closed_loop_scenes_reactive.csv"))
  assert metrics["influence"]["num_agents"] > 0
  scenes = list(
      csv.DictReader(open(os.path.join(out, "closed_loop_scenes.csv")))
  )
  assert (
      len(scenes) == 1 and int(scenes[0]["steps"]) == closed["simulated_steps"]
  )
  # Completion and progress, and the per-scene lists survival curves read.
  per_scene = closed["per_scene"]
  assert per_scene["stop_reason"] == [scenes[0]["stop_reason"]]
  assert per_scene["simulated_steps"] == [closed["simulated_steps"]]
  assert closed["completion"] == per_scene["reached"][0]
  expert = per_scene["expert_distance_m"][0]
  assert expert > 0
  assert expert == pytest.approx(float(scenes[0]["expert_distance_m"]))
  assert closed["progress"] == pytest.approx(closed["distance_m"] / expert)
  assert "reactive_progress" in closed and "reactive_stop_reason" in per_scene
  steps = list(csv.DictReader(open(os.path.join(out, "step_error.csv"))))
  np.testing.assert_allclose(
      float(steps[0]["error_m"]), metrics["open_loop"]["step_error"][0]
  )
  for name in (
      "metrics.csv",
      "step_error.png",
      "closed_loop_outcomes.png",
      "influence_histograms.png",
      "influence_samples/sample_0.png",
      "open_loop_predictions.png",
  ):
    assert os.path.getsize(os.path.join(out, name)) > 0, name
  # The one simulated scene is the worst: its drive as an animation.
  gifs = os.listdir(os.path.join(out, "closed_loop_animations"))
  assert gifs == [f"worst_scene_{scenes[0]['scene_index']}.gif"]
  with Image.open(os.path.join(out, "closed_loop_animations", gifs[0])) as gif:
    assert gif.format == "GIF" and gif.n_frames > 1


def test_headline():
  text = run.headline(
      {
          "step": 5,
          "output_dir": "/o",
          "open_loop": {"ade": 1.5, "fde": 3.0, "num_samples": 10},
      }
  )
  assert (
      text
      == "step 5: /o\n  open loop:   ADE 1.5000 m, FDE 3.0000 m over 10 samples"
  )
