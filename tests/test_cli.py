"""The commands under experiments/ as a person runs them: readable user errors,
one flag style, and workdirs that belong to one config.

Every case runs `python -m experiments.NAME` in a subprocess and stops before
any training, so each takes the few seconds of start-up only.
"""

import json
import os
import subprocess
import sys

import pytest

from avplan_jax import cli
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.train import batch_source
from avplan_jax.train import loop
from avplan_jax.train import run_config
from configs.presets import quickstart
from tests import shared_data
from tests.workflows import test_evaluate
from tests import training_fixtures

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REAL_SCENE = str(shared_data.L5_SAMPLE_DIR)
MAX_ERROR_LINES = 3  # "PROGRAM: error: ..." and a hint line


def _run(*args, cwd=REPO_ROOT):
  return subprocess.run(
      [sys.executable, "-m", *args],
      capture_output=True,
      text=True,
      cwd=cwd,
      timeout=240,
  )


def _assert_user_error(done, *named):
  """Non-zero exit, a short message without traceback that names `named`."""
  output = done.stdout + done.stderr
  assert done.returncode == 1, output
  assert "Traceback" not in output, output
  lines = [
      l
      for l in done.stderr.splitlines()
      if l.strip() and not l.startswith(("W", "I"))
  ]  # absl log lines start W/I + date
  assert 1 <= len(lines) <= MAX_ERROR_LINES, output
  for text in named:
    assert text in done.stderr, (text, output)


@pytest.mark.parametrize(
    "flag, named",
    [
        # A mistyped leaf or section gets the closest existing key.
        (
            "--config.degrade.rnage_m=40",
            ["'degrade.rnage_m'", "did you mean 'degrade.range_m'"],
        ),
        (
            "--config.train.epochs=many",
            ["--config.train.epochs=many", "'many'"],
        ),
    ],
)
def test_bad_flags_and_config_keys(flag, named, tmp_path):
  done = _run(
      "experiments.train",
      "--config",
      "configs/presets/quickstart.py",
      f"--workdir={tmp_path / 'run'}",
      flag,
  )
  _assert_user_error(done, *named)
  assert not os.listdir(tmp_path)  # failed at start-up: nothing written


def test_missing_config_file():
  done = _run(
      "experiments.sweep",
      "--config",
      "configs/sweeps/nope.py",
      "--workdir=/tmp/unused",
      "--dry_run",
  )
  _assert_user_error(done, "configs/sweeps/nope.py", "no such config file")


def test_verbosity_shows_the_traceback(tmp_path):
  done = _run(
      "experiments.train",
      "--config",
      "configs/presets/quickstart.py",
      f"--workdir={tmp_path}",
      "--config.degrade.rnage_m=40",
      "--verbosity=1",
  )
  assert done.returncode != 0 and "Traceback" in done.stderr


@shared_data.needs_l5_sample
def test_missing_dataset_and_out_of_range_scene_and_frame(tmp_path):
  _assert_user_error(
      _run("experiments.describe_data", str(tmp_path / "nope")),
      "nope: no such dataset",
  )
  _assert_user_error(
      _run(
          "experiments.render",
          f"--data={REAL_SCENE}",
          "--scene=5",
          f"--out={tmp_path / 'r.png'}",
      ),
      "--scene=5 is out of range",
  )


@shared_data.needs_l5_sample
def test_render_scene_output_is_decided_by_suffix(tmp_path):
  out = tmp_path / "scene.jpg"
  _assert_user_error(
      _run("experiments.render_scene", f"--data={REAL_SCENE}", f"--out={out}"),
      "scene.jpg: cannot write a '.jpg' file",
      ".png",
      ".gif",
  )
  assert not out.exists()  # no folder named scene.jpg
  done = _run("experiments.render_scene", "--help")  # absl: exit status 1
  assert "--out" in done.stdout and ".gif" in done.stdout
  assert "--every" in done.stdout and "default: '5'" in done.stdout


def test_make_synthetic_takes_absl_flags(tmp_path):
  _assert_user_error(
      _run(
          "experiments.make_synthetic",
          "--hours=-1",
          f"--out={tmp_path}",
          "--block_scenes=4",
      ),
      "--hours=-1",
      "non-negative",
  )


def test_make_synthetic_runs_without_importing_jax(tmp_path):
  # The generator is numpy only; JAX's import was ~2 s of a ~16 s 2 h set
  # (issue 32). The whole command runs, then reports what it imported.
  out = tmp_path / "world"
  script = (
      "import runpy, sys\n"
      f"sys.argv = ['make_synthetic', '--hours=0.01', '--out={out}',"
      " '--workers=1']\n"
      "try:\n"
      "  runpy.run_module('experiments.make_synthetic', run_name='__main__')\n"
      "except SystemExit as e:\n"
      "  assert not e.code, e.code\n"
      "heavy = ('jax', 'jaxlib', 'flax', 'optax', 'orbax', 'tensorflow')\n"
      "print(sorted({m.split('.')[0] for m in sys.modules} & set(heavy)))\n"
  )
  done = subprocess.run(
      [sys.executable, "-c", script],
      capture_output=True,
      text=True,
      cwd=REPO_ROOT,
      timeout=240,
  )
  assert done.returncode == 0, done.stdout + done.stderr
  assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
  assert (out / "scenes.zarr").is_dir()


def test_train_that_would_not_fit_on_the_disk_says_so_first(tmp_path):
  # 10^5 h of driving is ~50 TB of scenes and records: no disk here has that.
  done = _run(
      "experiments.train",
      "--config",
      "configs/presets/quickstart.py",
      f"--workdir={tmp_path / 'run'}",
      f"--config.data.root={tmp_path / 'data'}",
      "--config.data.train_hours=100000",
  )
  _assert_user_error(
      done, "not enough disk", f"root={tmp_path / 'data'}", "GiB are free"
  )
  assert not os.listdir(tmp_path)  # nothing generated, no config.json


def test_synthetic_benchmark_takes_absl_flags():
  done = _run("benchmarks.bench_synthetic", "--help")  # absl exits 1 on --help
  assert "--block_scenes: Scenes per block" in done.stdout
  from avplan_jax.synthetic.dataset import generate  # pylint: disable=import-outside-toplevel

  assert f"(default: '{generate.BLOCK_SCENES}')" in done.stdout
  _assert_user_error(
      _run("benchmarks.bench_synthetic", "--block-scenes=3"), "block-scenes"
  )


def test_missing_and_corrupt_checkpoint_are_named(tmp_path):
  workdir = test_evaluate.make_workdir(tmp_path)
  step_dir = os.path.join(loop.checkpoint_dir(workdir), str(test_evaluate.STEP))
  done = _run("experiments.evaluate", f"--workdir={workdir}", "--checkpoint=7")
  _assert_user_error(done, "no checkpoint of step 7", "available: [3]")
  for folder, _, files in os.walk(step_dir):
    for name in files:
      with open(os.path.join(folder, name), "wb") as f:
        f.write(b"\x00garbage")
  done = _run("experiments.evaluate", f"--workdir={workdir}")
  # Damaged, not "cannot restore it as the model of the config": the config
  # is fine, and the way on is to drop that step.
  _assert_user_error(
      done, f"{step_dir} (step 3) is damaged", f"delete {step_dir}"
  )
  assert "cannot restore it as" not in done.stderr


def test_evaluate_rejects_a_mistyped_override(tmp_path):
  done = _run(
      "experiments.evaluate",
      f"--workdir={tmp_path}",
      "--config.eval.infuence=true",
  )
  _assert_user_error(done, "did you mean 'eval.influence'")


def _workdir_of(tmp_path, **changes):
  """A workdir whose config.json and checkpoint folder a training of the
  quickstart preset (with `changes`) would have left."""
  config = apply_overrides(
      quickstart.get_config(), {"data.root": str(tmp_path / "data"), **changes}
  )
  workdir = tmp_path / "run"
  (workdir / loop.CHECKPOINT_FOLDER / "10").mkdir(parents=True)
  run_config.save_config(config, str(workdir))
  return workdir, config


def test_train_refuses_a_workdir_of_another_config(tmp_path):
  workdir, _ = _workdir_of(tmp_path)
  before = (workdir / "config.json").read_text()
  done = _run(
      "experiments.train",
      "--config",
      "configs/presets/quickstart.py",
      f"--workdir={workdir}",
      f"--config.data.root={tmp_path / 'data'}",
      "--config.degrade.range_m=20",
  )
  _assert_user_error(
      done,
      str(workdir),
      "degrade.range_m: workdir inf, this run 20.0",
      "--overwrite",
  )
  # Nothing relabelled, no data made.
  assert (workdir / "config.json").read_text() == before
  assert not (tmp_path / "data").exists()


def test_sweep_dry_run_names_rows_of_another_config(tmp_path):
  """A row made with other settings is listed as "redo", naming the fields."""
  from avplan_jax.sweeps import plan
  from avplan_jax.evaluation import report
  from avplan_jax.sweeps import results
  from configs.sweeps import quickstart as quickstart_sweep

  workdir = tmp_path / "sweep"
  (run,) = [
      r
      for r in plan.expand(quickstart_sweep.get_config())
      if r.cell == "range_20m_fov_70" and r.seed == 0
  ]
  made_by = apply_overrides(
      run.config, {"train.max_steps": 6, "data.train_hours": 0.02}
  )
  report.write_json(
      {
          "cell": run.cell,
          "seed": run.seed,
          "run": run.name,
          "edition": results.EDITION,
          "config": json.loads(made_by.to_json_best_effort()),
          "metrics": {"ade": 0.9042},
      },
      results.result_path(str(workdir), run.name),
  )
  done = _run(
      "experiments.sweep",
      "--config",
      "configs/sweeps/quickstart.py",
      f"--workdir={workdir}",
      "--dry_run",
  )
  assert done.returncode == 0, done.stderr
  (line,) = [l for l in done.stdout.splitlines() if l.startswith(run.name)]
  assert " redo " in line
  assert "data.train_hours: row 0.02, now 0.2" in line
  assert "train.max_steps: row 6, now -1" in line
  others = [
      l for l in done.stdout.splitlines() if l and not l.startswith(run.name)
  ]
  assert len(others) == 11 and all(
      " todo " in l for l in others
  )  # 4 cells x 3 seeds
  # The same row made by exactly the run's config is "done".
  done = _run(
      "experiments.sweep",
      "--config",
      "configs/sweeps/quickstart.py",
      f"--workdir={workdir}",
      "--dry_run",
      "--config.train.max_steps=6",
      "--config.data.train_hours=0.02",
  )
  (line,) = [l for l in done.stdout.splitlines() if l.startswith(run.name)]
  assert " done " in line, done.stdout


def test_close_match_for_a_mistyped_section_or_leaf():
  known = ["degrade.range_m", "degrade.fov_deg", "train.epochs"]
  assert cli.unknown_key_message("degarde.range_m", known, "ARG").endswith(
      "did you mean 'degrade.range_m'?"
  )
  assert cli.unknown_key_message("degrade.rnage_m", known, "ARG") == (
      "unknown config key 'degrade.rnage_m' in ARG; did you mean "
      "'degrade.range_m'?"
  )
  assert "did you mean" not in cli.unknown_key_message("zzz", known, "ARG")


# Tests run as root, whom permission bits do not stop, so an unwritable folder
# is one the kernel refuses to anyone: /sys (sysfs: "operation not permitted"
# even for root) and /proc (procfs takes no new entries), or a path through a
# file where a folder is expected.
@pytest.mark.parametrize(
    "command, flag, named",
    [
        ("experiments.train", "--workdir=/sys/avplan_run", "permission denied"),
        ("experiments.train", "--workdir=FILE/run", "FILE is a file"),
        (
            "experiments.train",
            "--config.data.root=/proc/avplan_data",
            "takes no new folders",
        ),
        (
            "experiments.sweep",
            "--workdir=/sys/avplan_grid",
            "permission denied",
        ),
    ],
)
def test_unwritable_workdir_or_data_root_says_so_first(
    command, flag, named, tmp_path
):
  file = tmp_path / "file"
  file.write_text("")
  flag, named = (s.replace("FILE", str(file)) for s in (flag, named))
  config = "configs/presets/quickstart.py"
  if command == "experiments.sweep":
    config = "configs/sweeps/quickstart.py"
  args = [f"--workdir={tmp_path / 'run'}", flag]  # the later --workdir wins
  done = _run(command, "--config", config, *args)
  _assert_user_error(done, "cannot write to", flag.lstrip("-"), named)
  assert "GiB" not in done.stderr  # no disk check on a folder that takes none
  assert sorted(os.listdir(tmp_path)) == ["file"]  # nothing else written


def test_unknown_preset_of_a_sweep_file_is_one_line():
  # The preset's error passes through ml_collections (which puts the whole
  # traceback in its text) and absl's flag error.
  done = _run(
      "experiments.sweep",
      "--config",
      "configs/sweeps/quality_grid.py:gpu",
      "--workdir=/tmp/unused",
      "--dry_run",
  )
  _assert_user_error(
      done,
      "--config=configs/sweeps/quality_grid.py:gpu: unknown preset 'gpu'",
      "choose one of quickstart, cpu, study, paper",
  )
  lines = [l for l in done.stderr.splitlines() if not l.startswith(("W", "I"))]
  assert len(lines) == 1, done.stderr  # no hint: --help lists no presets


@pytest.mark.parametrize(
    "override, message",
    [
        ({"train.schedule": "bogus"}, "config.train.schedule='bogus'"),
        ({"train.keep_checkpoints": 0}, "keep_checkpoints=0 must be >= 1"),
    ],
)
def test_config_rejected_before_training_leaves_no_workdir(
    override, message, tmp_path
):
  # experiments.train reaches these checks only after the data is made (the
  # batch source is an argument of the loop), so the loop is called directly
  # with in-memory batches: the same checks, without generating data.
  config = apply_overrides(training_fixtures.tiny_config(), override)
  samples = training_fixtures.road_samples(config)
  batches = batch_source.in_memory_batches(samples, config.train.batch_size)
  workdir = tmp_path / "new" / "run"
  with pytest.raises(ValueError, match=message):
    loop.train_and_evaluate(
        config,
        str(workdir),
        batches,
        prepare_inputs=training_fixtures.stand_in_prepare_inputs,
    )
  assert not os.listdir(tmp_path)  # neither the workdir nor its parent
