"""Cluster launching: jobs that share models, job records, status, reruns,
dry-run estimates; the launcher logic run through submitit's local executor.

The same launcher against a real SLURM is in tests/workflows/test_slurm.py.
"""

import contextlib
import os
import shlex
import signal
import subprocess
import sys
import time

from absl import flags as absl_flags
from ml_collections import config_flags
import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.evaluation import report
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import jobs as jobs_lib
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import cluster
from avplan_jax.workflows import sweep_runner as runner
from configs import cluster as cluster_config
from configs.sweeps import cell
from configs.sweeps import data_scaling
from configs.sweeps import quickstart
from configs.sweeps import second_edition
from configs.sweeps import study_plan
from tests.tiny_sweep import tiny_sweep

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def _three_cells(root):
  return tiny_sweep(
      root,
      cells=[
          cell("av_grade"),
          cell("av_grade_ft", finetune__enabled=True),
          cell("range_20m", degrade__range_m=20.0),
      ],
      seeds=(0, 1),
  )


def test_runs_that_share_a_model_share_a_job(tmp_path):
  jobs = cluster.sweep_jobs(_three_cells(tmp_path), str(tmp_path / "w"))
  labels = [[r.label for r in job.runs] for job in jobs]
  assert labels == [
      ["tiny/av_grade__seed0", "tiny/av_grade_ft__seed0"],
      ["tiny/av_grade__seed1", "tiny/av_grade_ft__seed1"],
      ["tiny/range_20m__seed0"],
      ["tiny/range_20m__seed1"],
  ]
  assert [j.name for j in jobs][0] == "tiny.av_grade__seed0"
  assert len({j.name for j in jobs}) == 4


@pytest.fixture(scope="module")
def first_edition_jobs():
  """The jobs of the first edition's study, nothing published (slow to
  make: every part expands its sweep)."""
  return _plan_jobs(study_plan.parts("study"))


def test_the_study_trains_each_model_once(first_edition_jobs):
  parts = study_plan.parts("study")
  jobs = first_edition_jobs
  runs = [r for job in jobs for r in job.runs]
  keys = [plan.training_key(job.runs[0].run.config) for job in jobs]
  assert len(keys) == len(set(keys))  # one job per trained model
  # Every run of every part is in exactly one job.
  planned = sum(len(cluster.study.part_runs(p)) for p in parts)
  assert len(runs) == planned
  # Influence runs evaluate the grid's AV-grade models instead of their own.
  influence = [r for r in runs if r.sweep_name == "influence"]
  assert influence
  assert all(
      any(r.sweep_name == "quality_grid" for r in job.runs)
      for job in jobs
      if any(r.sweep_name == "influence" for r in job.runs)
  )


@pytest.mark.parametrize(
    "has_row, record, queue_state, expected",
    [
        (True, None, None, "done"),
        (False, None, None, "not submitted"),
        (False, jobs_lib.JobRecord("submitted", "7_0"), "PENDING", "pending"),
        (False, jobs_lib.JobRecord("running", "7_0"), "RUNNING", "running"),
        (False, jobs_lib.JobRecord("interrupted", "7_0"), None, "interrupted"),
        (False, jobs_lib.JobRecord("failed", "7_0"), None, "failed"),
        # Left the queue without saying so (SIGKILL, a lost node).
        (False, jobs_lib.JobRecord("running", "7_0"), None, "failed"),
        # Killed before it could say so, the scheduler says how it ended.
        (
            False,
            jobs_lib.JobRecord("running", "7_0"),
            "CANCELLED",
            "interrupted",
        ),
        (False, jobs_lib.JobRecord("running", "7_0"), "TIMEOUT", "interrupted"),
        (
            False,
            jobs_lib.JobRecord("running", "7_0"),
            "OUT_OF_MEMORY",
            "failed",
        ),
        (False, jobs_lib.JobRecord("running", "7_0"), "COMPLETED", "failed"),
    ],
)
def test_run_state(has_row, record, queue_state, expected):
  assert jobs_lib.run_state(has_row, record, queue_state) == expected


@pytest.mark.parametrize(
    "record, queue_state, expected",
    [
        (None, None, "other config"),  # a local run made it
        (jobs_lib.JobRecord("done", "7_0"), None, "other config"),
        (jobs_lib.JobRecord("done", "7_0"), "COMPLETED", "other config"),
        # A job still at work, or one that ended badly, says so.
        (jobs_lib.JobRecord("running", "7_0"), "RUNNING", "running"),
        (jobs_lib.JobRecord("failed", "7_0"), None, "failed"),
        (jobs_lib.JobRecord("running", "7_0"), None, "failed"),
    ],
)
def test_run_state_of_a_row_made_by_another_config(
    record, queue_state, expected
):
  assert jobs_lib.run_state(False, record, queue_state, True) == expected


def test_status_without_the_submits_overrides_names_them(tmp_path):
  # Issue 34: --status run without the --config overrides of the submit
  # listed every finished run as failed.
  submitted = apply_overrides(
      tiny_sweep(tmp_path, cells=[cell("av_grade")]), {"train.epochs": 3}
  )
  workdir = str(tmp_path / "w")
  (job,) = cluster.sweep_jobs(submitted, workdir)
  cluster.write_record(
      cluster.record_path(workdir, job), jobs_lib.JobRecord("done", "5_0")
  )
  (job_run,) = job.runs
  report.write_json(
      {
          "edition": results.EDITION,
          "config": config_identity.as_json(job_run.run.config),
      },
      results.result_path(workdir, job_run.run.name),
  )
  found = cluster.statuses(
      cluster.sweep_jobs(submitted, workdir), workdir, cluster.no_queue
  )
  assert [s.state for s in found] == ["done"]
  plain = tiny_sweep(tmp_path, cells=[cell("av_grade")])
  found = cluster.statuses(
      cluster.sweep_jobs(plain, workdir), workdir, cluster.no_queue
  )
  assert [s.state for s in found] == ["other config"]
  table = cluster.status_table(found).splitlines()
  assert table[0].split()[1:3] == ["other", "config"]
  assert "train.epochs: row 3, asked 1" in table[1]
  assert table[2] == "1 other config"
  # Submitting the plain sweep would remake it, as a local run would.
  assert cluster.jobs_to_submit(found) == [found[0].job]


def test_a_record_of_an_unknown_state_is_refused():
  with pytest.raises(ValueError, match="job record state 'lost'"):
    jobs_lib.JobRecord("lost")


def test_rerun_submits_only_interrupted_failed_and_unsubmitted(tmp_path):
  jobs = cluster.sweep_jobs(_three_cells(tmp_path), str(tmp_path / "w"))
  root = str(tmp_path / "w")
  states = ["interrupted", "running", "failed", None]
  for job, state in zip(jobs, states):
    if state:
      cluster.write_record(
          cluster.record_path(root, job), jobs_lib.JobRecord(state, job.name)
      )
  queue = lambda ids: {jobs[1].name: "RUNNING"}  # pylint: disable=g-long-lambda
  found = cluster.statuses(jobs, root, queue)
  assert [s.state for s in found] == [
      "interrupted",
      "interrupted",
      "running",
      "running",
      "failed",
      "not submitted",
  ]
  chosen = cluster.jobs_to_submit(found)
  assert [j.name for j in chosen] == [jobs[0].name, jobs[2].name, jobs[3].name]
  table = cluster.status_table(found)
  assert "2 running, 2 interrupted, 1 failed, 1 not submitted" in table


def test_how_the_scheduler_ended_a_silent_job_is_kept_in_its_record(tmp_path):
  (job,) = cluster.sweep_jobs(
      tiny_sweep(tmp_path, cells=[cell("av_grade")]), str(tmp_path / "w")
  )
  root = str(tmp_path / "w")
  path = cluster.record_path(root, job)
  cluster.write_record(path, jobs_lib.JobRecord("running", "9_0", "LOG"))
  found = cluster.statuses([job], root, lambda ids: {"9_0": "CANCELLED"})
  assert [s.state for s in found] == ["interrupted"]
  # squeue forgets ended jobs after a few minutes; the record does not.
  assert cluster.read_record(path) == jobs_lib.JobRecord(
      "interrupted", "9_0", "LOG", "SLURM: CANCELLED"
  )
  assert [s.state for s in cluster.statuses([job], root, dict)] == [
      "interrupted"
  ]


def test_a_damaged_record_reads_as_failed(tmp_path):
  path = tmp_path / "job.json"
  path.write_text("{not json")
  record = cluster.read_record(str(path))
  assert record.state == "failed" and "unreadable job record" in record.error


def test_sbatch_options_parse_and_refuse_words_without_a_value():
  assert cluster.sbatch_options("account=lab --qos=low") == {
      "account": "lab",
      "qos": "low",
  }
  with pytest.raises(ValueError, match="'exclusive' is not key=value"):
    cluster.sbatch_options("exclusive")


def test_slurm_without_sbatch_is_one_clear_error(monkeypatch):
  pytest.importorskip("submitit")
  monkeypatch.setenv("PATH", "/nonexistent")
  with pytest.raises(OSError, match="sbatch is not on PATH"):
    cluster.make_executor("/tmp/x", cluster_config.get_config(), 30, 2)


def test_count_work_trains_a_shared_model_once(tmp_path):
  runs = plan.expand(tiny_sweep(tmp_path))  # AV-grade and its twin
  work = cost.count_work(runs)
  config = runs[0].config
  steps = (
      config.train.epochs
      * config.data.train_hours
      * cost.FRAMES_PER_HOUR
      / config.data.frame_stride
      / config.train.batch_size
  )
  assert work.runs == 2
  assert work.train_steps == pytest.approx(steps)
  assert work.finetune_steps == pytest.approx(
      steps * config.finetune.epochs * config.finetune.train_fraction
  )
  # The base model is evaluated twice (its own row, before fine-tuning: same
  # settings, so once) and the fine-tuned one once.
  per_model = config.data.val_hours * cost.FRAMES_PER_HOUR * 2
  assert work.forwards == pytest.approx(2 * per_model)


def test_count_work_caps_training_at_max_steps_as_training_does(tmp_path):
  run = plan.expand(tiny_sweep(tmp_path))[1]  # the fine-tuned twin

  def work(max_steps):
    config = run.config.copy_and_resolve_references()
    with config.unlocked():
      config.data.train_hours = 1.0  # counted, never run
      config.train.max_steps = max_steps
    return cost.count_work([plan.Run(run.cell, run.seed, config)])

  uncapped = work(-1)
  assert uncapped.train_steps > 200 > uncapped.finetune_steps > 50
  base_only = work(200)
  assert base_only.train_steps == 200
  assert base_only.finetune_steps == uncapped.finetune_steps
  both = work(50)
  assert both.train_steps == both.finetune_steps == 50


def test_estimates_say_whether_their_rate_was_measured():
  quick = plan.expand(quickstart.get_config())[0]
  measured = cost.estimate(cost.count_work([quick]), quick.config)
  assert measured.measured and "measured" in measured.basis
  # Same work, a model four times the pixels: extrapolated, and dearer.
  bigger = quick.config.copy_and_resolve_references()
  with bigger.unlocked():
    bigger.raster.size = (224, 224)
  extrapolated = cost.estimate(cost.count_work([quick]), bigger)
  assert not extrapolated.measured and "extrapolated" in extrapolated.basis
  assert extrapolated.seconds == pytest.approx(4 * measured.seconds)


def test_dry_run_lists_each_job_with_its_command_and_time(tmp_path):
  jobs = cluster.sweep_jobs(_three_cells(tmp_path), str(tmp_path / "w"))
  text = cluster.describe_jobs(jobs, ["--config.train.epochs=2"])
  assert text.count("same as: python -m experiments.sweep") == 4
  assert "--cell=av_grade --cell=av_grade_ft --seed=0" in text
  assert "--config.train.epochs=2" in text
  assert text.splitlines()[-1].startswith("4 jobs, about ")
  settings = cluster_config.get_config()
  resources = cluster.describe_resources(
      settings, 30, cluster.cpus_per_task(settings, jobs)
  )
  # The tiny sweep trains on one host device, so a job asks for one core.
  assert resources == (
      "each job: sbatch --partition=(default) --time=30 --cpus-per-task=1 "
      "--mem=16G"
  )


# The first job's "same as" command of the first edition's study, as the dry
# run has printed it since before sweeps said how to remake themselves.
FIRST_EDITION_FIRST_COMMAND = " && ".join(
    "python -m experiments.sweep "
    f"--config=configs/sweeps/{sweep}.py:study "
    f"--workdir=/nonexistent/w/{workdir} --models_dir=/nonexistent/w/models "
    f"--cell={cell} --seed=0 --report=false"
    for sweep, workdir, cell in (
        ("quality_grid", "quality_grid", "range_full_fov_360"),
        ("finetune_grid", "quality_grid", "range_full_fov_360_ft"),
        ("influence", "influence", "range_full_fov_360"),
        ("geometric", "geometric", "iou_1_rot_0"),
        ("quantity_quality", "quantity_quality", "av_grade_1x"),
    )
)


def _sweep_calls(command: str) -> list[dict[str, list[str]]]:
  """{flag: [its values]} of each `experiments.sweep` call of a "same as"
  command (calls joined by &&)."""
  calls, words = [], shlex.split(command) + ["&&"]
  while words:
    end = words.index("&&")
    call, words = words[:end], words[end + 1 :]
    assert call[:3] == ["python", "-m", "experiments.sweep"]
    values = {}
    for word in call[3:]:
      flag, _, value = word.removeprefix("--").partition("=")
      values.setdefault(flag, []).append(value)
    calls.append(values)
  return calls


def _sweep_cli_config(spec: str):
  """The sweep config `experiments.sweep --config=SPEC` loads (its flag, run
  from the repository root)."""
  values = absl_flags.FlagValues()
  config_flags.DEFINE_config_file(
      "config", None, flag_values=values, lock_config=True
  )
  values(["experiments.sweep", f"--config={spec}"])
  return values.config


def _runs_the_commands_make(jobs) -> dict[str, list[tuple]]:
  """{job name: sorted (workdir, run, config hash) of what its "same as"
  command selects}, each sweep loaded and expanded as experiments.sweep
  does (`cluster.sweep_job_runs`: `plan.expand`, `select_runs`)."""
  expanded, made = {}, {}
  for job in jobs:
    selected = []
    for call in _sweep_calls(cluster.equivalent_command(job)):
      (spec,), (workdir,) = call["config"], call["workdir"]
      assert call["models_dir"] == [job.models_dir]
      if spec not in expanded:
        expanded[spec] = plan.expand(_sweep_cli_config(spec))
      seeds = [int(s) for s in call["seed"]]
      selected += [
          (workdir, run.name, run.config_hash)
          for run in runner.select_runs(expanded[spec], call["cell"], seeds)
      ]
    made[job.name] = sorted(selected)
  return made


def _job_runs(jobs) -> dict[str, list[tuple]]:
  """{job name: sorted (workdir, run, config hash) of the runs it runs}."""
  return {
      job.name: sorted(
          (r.workdir, r.run.name, r.run.config_hash) for r in job.runs
      )
      for job in jobs
  }


def _plan_jobs(parts):
  return cluster.study_jobs(
      parts, "/nonexistent/w", "/nonexistent/r", say=lambda _: None
  )


def test_first_edition_jobs_say_the_commands_they_always_said(
    first_edition_jobs, monkeypatch
):
  monkeypatch.chdir(REPO_ROOT)  # the commands' config paths are relative
  jobs = first_edition_jobs
  assert cluster.equivalent_command(jobs[0]) == FIRST_EDITION_FIRST_COMMAND
  # Every sweep is named by its own file at the study's preset, and each
  # command makes its job's runs.
  specs = {
      spec
      for job in jobs
      for call in _sweep_calls(cluster.equivalent_command(job))
      for spec in call["config"]
  }
  assert specs == {
      f"configs/sweeps/{r.sweep_name}.py:study" for j in jobs for r in j.runs
  }
  assert _runs_the_commands_make(jobs) == _job_runs(jobs)


def _check_second_edition_commands(jobs, first_spec, steps):
  """Each job's "same as" command makes its runs, hash for hash (the
  edition's scale, per-run worlds, log replay), the first naming
  `first_spec`."""
  text = cluster.describe_jobs(jobs[:1])
  assert f"same as: python -m experiments.sweep --config={first_spec} " in text
  # Not the first edition's sweep files, whose cells are of another scale.
  assert ".py:study" not in text
  assert _runs_the_commands_make(jobs) == _job_runs(jobs)
  configs = [r.run.config for j in jobs for r in j.runs]
  assert {c.data.world_seeds for c in configs} == {"per_run"}
  assert {c.eval.closed_loop_agents for c in configs} == {"log_replay"}
  # The paper's arm of quantity vs quality trains 10x the steps; the
  # data-scaling cells train their own sizes' budgets whatever the scale.
  by_sweep = [(r.sweep_name, r.run.config) for j in jobs for r in j.runs]
  assert {
      c.train.max_steps for name, c in by_sweep if name != "data_scaling"
  } == {steps, 10 * steps}
  assert {
      c.train.max_steps for name, c in by_sweep if name == "data_scaling"
  } <= set(data_scaling.STEP_BUDGETS.values())


def test_second_edition_jobs_say_a_command_that_makes_their_runs(
    monkeypatch,
):
  monkeypatch.chdir(REPO_ROOT)  # the commands' config paths are relative
  _check_second_edition_commands(
      _plan_jobs(second_edition.parts()),
      "configs/sweeps/second_edition.py:quality_grid",
      second_edition.SCALE.steps,
  )


def test_second_edition_commands_carry_another_preset_and_scale(monkeypatch):
  # experiments.study --plan second_edition --preset cpu --scale_hours 0.25
  # --scale_steps 1200; the first part of each priority group (every sweep).
  monkeypatch.chdir(REPO_ROOT)  # the commands' config paths are relative
  scale = second_edition.Scale(train_hours=0.25, steps=1200)
  firsts = [group[0] for _, group in second_edition.groups("cpu", scale)]
  assert {s.sweep_config.sweep.name for p in firsts for s in p.steps} == set(
      second_edition.sweeps()
  )
  _check_second_edition_commands(
      _plan_jobs(firsts),
      "configs/sweeps/second_edition.py:quality_grid,preset=cpu,hours=0.25,"
      "steps=1200",
      scale.steps,
  )


@pytest.fixture(scope="module")
def local_launch(tmp_path_factory):
  """A tiny sweep's one job (AV-grade and its twin) run through submitit's
  local executor, then gathered."""
  pytest.importorskip("submitit")
  root = tmp_path_factory.mktemp("launch")
  config = tiny_sweep(root / "data")
  workdir = str(root / "work")
  jobs = cluster.sweep_jobs(config, workdir)
  said = []
  launch = cluster.launch(
      jobs,
      workdir,
      cluster_config.get_config(),
      cluster.gather_sweep,
      (config, workdir, False, tuple(jobs)),
      backend="local",
      say=said.append,
  )
  cluster.wait(launch.submitted)
  summary = cluster.gather_sweep(config, workdir, False, jobs)
  return config, workdir, jobs, launch, summary, said


def test_local_executor_runs_the_job_to_its_rows(local_launch):
  config, workdir, jobs, launch, summary, said = local_launch
  assert len(launch.submitted) == 1
  launch.submitted[0].result()  # raises the job's error, if it had one
  rows = {r["run"]: r for r in results.read_rows(workdir)}
  assert sorted(rows) == ["av_grade__seed0", "av_grade_ft__seed0"]
  assert [e["cell"] for e in summary] == ["av_grade", "av_grade_ft"]
  # The twin fine-tuned the one base model its job trained.
  assert os.listdir(os.path.join(workdir, "runs")) == [
      f"train_{plan.training_key(plan.expand(config)[0].config)}"
  ]
  record = cluster.read_record(cluster.record_path(workdir, jobs[0]))
  assert record.state == "done"
  assert record.job_id == str(launch.submitted[0].job_id)
  assert os.path.exists(record.log)
  assert said[0].startswith("submitted 1 jobs")


def test_a_rerun_after_the_jobs_submits_nothing(local_launch):
  config, workdir, jobs, _, _, _ = local_launch
  found = cluster.statuses(jobs, workdir, cluster.no_queue)
  assert {s.state for s in found} == {"done"}
  said = []
  again = cluster.launch(
      jobs,
      workdir,
      cluster_config.get_config(),
      cluster.gather_sweep,
      (config, workdir, False),
      backend="local",
      say=said.append,
  )
  assert again.submitted == () and "nothing to submit" in said[0]


_JOB_WORKER = """
import pickle, sys
from avplan_jax.workflows import cluster
with open(sys.argv[1], "rb") as f:
  job = pickle.load(f)
cluster.run_job(job, sys.argv[2])
"""


def test_a_gather_waits_for_every_row(tmp_path):
  config = _three_cells(tmp_path)
  workdir = str(tmp_path / "w")
  said = []
  summary = cluster.gather_sweep(
      config, workdir, False, cluster.sweep_jobs(config, workdir), said.append
  )
  assert summary == []
  assert said[0].startswith("not gathered: 6 runs lack rows (tiny/av_grade")
  assert not os.path.exists(os.path.join(workdir, "summary.csv"))


def test_a_stop_signal_leaves_the_job_interrupted(tmp_path):
  import pickle  # pylint: disable=g-import-not-at-top

  config = tiny_sweep(tmp_path / "data", cells=[cell("av_grade")])
  workdir = str(tmp_path / "work")
  (job,) = cluster.sweep_jobs(config, workdir)
  job_file = tmp_path / "job.pkl"
  job_file.write_bytes(pickle.dumps(job))
  record_file = cluster.record_path(workdir, job)
  worker = subprocess.Popen(
      [sys.executable, "-c", _JOB_WORKER, str(job_file), record_file],
      cwd=REPO_ROOT,
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
      text=True,
  )
  deadline = time.monotonic() + 120
  while time.monotonic() < deadline:
    record = cluster.read_record(record_file)
    if record is not None and record.state == "running":
      break
    time.sleep(0.2)
  assert record is not None and record.state == "running"
  time.sleep(1.0)  # into data provisioning or training
  worker.send_signal(signal.SIGTERM)
  _, stderr = worker.communicate(timeout=120)
  assert worker.returncode != 0, stderr[-6000:]
  assert cluster.read_record(record_file).state == "interrupted", stderr[-2000:]
  found = cluster.statuses([job], workdir, cluster.no_queue)
  assert [s.state for s in found] == ["interrupted"]
  assert cluster.jobs_to_submit(found) == [job]


def test_an_sbatch_refusal_is_one_line_in_sbatchs_words(tmp_path):
  # A run on a cluster without the named partition printed submitit's
  # ~40-line traceback; the commands print an OSError as one line.
  submitit = pytest.importorskip("submitit")
  said = (
      "sbatch: error: invalid partition specified: cpu\n"
      "sbatch: error: Batch job submission failed: Invalid partition name\n"
  )

  class RefusingExecutor:

    @contextlib.contextmanager
    def batch(self):
      yield
      raise submitit.core.utils.FailedJobError(said)

    def submit(self, *args):
      del args

  (job,) = cluster.sweep_jobs(
      tiny_sweep(tmp_path, cells=[cell("av_grade")]), str(tmp_path / "w")
  )
  with pytest.raises(OSError) as refused:
    cluster.submit([job], str(tmp_path / "w"), RefusingExecutor())
  assert str(refused.value) == (
      "sbatch refused the jobs: invalid partition specified: cpu; "
      "Batch job submission failed: Invalid partition name"
  )
