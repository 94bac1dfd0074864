"""Multi-process training under a real SLURM: `srun -n 2` trains like 1 process.

`.ci/slurm_cluster.sh` brings up a one-node cluster on this host (installing
SLURM if needed; `.ci/run` calls it); where none answers, every test here is
skipped with the reason.
The runs go through `experiments.train`, so `jax.distributed` starts from
SLURM's environment (`sharding.initialize_distributed`), on CPU with gloo
collectives, and the default (Grain) loader gives each process its block of
every global batch.
"""

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from avplan_jax.sweeps import results
from avplan_jax.train import loop
from avplan_jax.train import metrics_log
from avplan_jax.train import run_config
from avplan_jax.workflows import cluster
from tests.tiny_sweep import TINY

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)
CLUSTER_SCRIPT = os.path.join(REPO_ROOT, ".ci", "slurm_cluster.sh")

STEPS = 12
# The quickstart preset (real synthetic data, degrade -> perturb -> rasterize,
# tiny ResNet) at the batch 8 and 12 steps, on less driving so the
# data is made in seconds.
OVERRIDES = (
    "--config.data.train_hours=0.05",
    "--config.train.batch_size=8",
    f"--config.train.max_steps={STEPS}",
    "--config.train.log_every_steps=1",
)


@pytest.fixture(scope="session")
def slurm_cluster():
  """The SLURM cluster on this host; skips when none answers.

  The tests do not install or start SLURM themselves (it takes root and
  system packages): `.ci/slurm_cluster.sh` does, and `.ci/run` calls it
  before the tests.
  """
  if shutil.which("sinfo") is None or shutil.which("srun") is None:
    pytest.skip(
        "no SLURM here (sinfo/srun not found); .ci/slurm_cluster.sh "
        "installs and starts a one-node cluster (as root)"
    )
  try:
    state = subprocess.run(
        ["sinfo", "--noheader", "--Node", "--format=%T"],
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
    )
  except (OSError, subprocess.TimeoutExpired) as error:
    pytest.skip(f"SLURM does not answer (sinfo: {error})")
  words = state.stdout.split()
  usable = ("idle", "mixed", "mix", "allocated", "alloc", "completing")
  if state.returncode != 0 or not words or words[0] not in usable:
    why = (state.stdout + state.stderr).strip().splitlines()
    pytest.skip(
        f"no usable SLURM node ({why[-1] if why else 'sinfo said nothing'}); "
        ".ci/slurm_cluster.sh starts one (as root)"
    )
  return words[0]


def _environment():
  """This environment minus what would make a run multi-process or give it
  several CPU devices per process; CPU only."""
  env = {
      name: value
      for name, value in os.environ.items()
      if not name.startswith(("SLURM_", "JAX_COORDINATOR", "OMPI_"))
      and name not in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "XLA_FLAGS")
  }
  env["JAX_PLATFORMS"] = "cpu"
  return env


def _train_command(workdir, data_root):
  return [
      sys.executable,
      "-m",
      "experiments.train",
      "--config",
      os.path.join(REPO_ROOT, "configs", "presets", "quickstart.py"),
      "--workdir",
      str(workdir),
      f"--config.data.root={data_root}",
      *OVERRIDES,
  ]


def _run(command, timeout):
  """Runs `command` from the repository root; fails with its output's tail."""
  done = subprocess.run(
      command,
      cwd=REPO_ROOT,
      env=_environment(),
      capture_output=True,
      text=True,
      timeout=timeout,
      check=False,
  )
  assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
  return done.stdout + done.stderr


def _losses(workdir):
  """(steps,) logged training losses of the run in `workdir`."""
  records = metrics_log.read_records(os.path.join(workdir, loop.METRICS_FILE))
  return np.asarray([record["loss"] for record in records])


def test_two_srun_tasks_train_like_one_process(slurm_cluster, tmp_path):
  del slurm_cluster  # only needed up
  data_root = tmp_path / "data"
  # One process first: it makes the data, which the two tasks then share
  # (nothing stops two processes generating it into one folder at once).
  _run(_train_command(tmp_path / "one", data_root), timeout=300)
  output = _run(
      [
          "srun",
          "--ntasks=2",
          "--cpus-per-task=1",
          "--kill-on-bad-exit=1",
          "--time=5",  # minutes: SLURM ends a hung run
          *_train_command(tmp_path / "two", data_root),
      ],
      timeout=400,
  )
  assert "[Gloo] Rank 1 is connected" in output  # two processes, one job
  config = run_config.load_run_config(str(tmp_path / "two"))
  assert config.data.loader == "grain"  # the default loader
  one, two = _losses(tmp_path / "one"), _losses(tmp_path / "two")
  # Process 0 alone logs (one record per step, not one per process), and the
  # global batches, hence the losses, are those of the single process.
  assert one.shape == two.shape == (STEPS,)
  np.testing.assert_allclose(two, one, rtol=1e-4)
  assert len(os.listdir(loop.tensorboard_dir(str(tmp_path / "two")))) == 1


# A sweep through the slurm launcher: 2 cells x 2 seeds of the quickstart
# sweep at the tiny settings of the launcher tests.
SWEEP_CELLS = ("range_20m_fov_360", "range_full_fov_70")
SWEEP_SEEDS = (0, 1)
# Row fields that may differ between two makings of one row.
_UNEQUAL_METRICS = ("train_seconds",)


def _sweep_command(workdir, data_root, *extra):
  words = [
      sys.executable,
      "-m",
      "experiments.sweep",
      "--config",
      os.path.join(REPO_ROOT, "configs", "sweeps", "quickstart.py"),
      "--workdir",
      str(workdir),
      f"--config.data.root={data_root}",
      "--report=false",
  ]
  words += [f"--config.{key}={value}" for key, value in TINY.items()]
  words += [f"--cell={c}" for c in SWEEP_CELLS]
  words += [f"--seed={s}" for s in SWEEP_SEEDS]
  return words + list(extra)


def _queue_is_empty():
  listed = subprocess.run(
      ["squeue", "--noheader", "--format=%i"],
      capture_output=True,
      text=True,
      check=True,
  ).stdout
  return not listed.strip()


def _wait_for(condition, timeout, what):
  deadline = time.monotonic() + timeout
  while time.monotonic() < deadline:
    found = condition()
    if found:
      return found
    time.sleep(1.0)
  pytest.fail(f"timed out after {timeout} s waiting for {what}")


def _running_record(workdir):
  """(job id, record path) of a job that says it is running, else None."""
  folder = cluster.jobs_dir(str(workdir))
  if not os.path.isdir(folder):
    return None
  for name in sorted(os.listdir(folder)):
    if name.endswith(".json"):
      record = cluster.read_record(os.path.join(folder, name))
      if record.state == "running":
        return record.job_id, os.path.join(folder, name)
  return None


def _rows(workdir):
  return {row["run"]: row for row in results.read_rows(str(workdir))}


def _assert_same_rows(rows, expected):
  assert sorted(rows) == sorted(expected)
  for name, row in rows.items():
    want = expected[name]
    assert row["config_hash"] == want["config_hash"], name
    for key, value in want["metrics"].items():
      if key in _UNEQUAL_METRICS:
        continue
      got = row["metrics"][key]
      if isinstance(value, int) and not isinstance(value, bool):
        assert got == value, (name, key)  # event counts
      else:
        np.testing.assert_allclose(got, value, rtol=1e-6, err_msg=name + key)


def test_a_sweep_on_slurm_makes_the_local_rows_and_resumes_a_cancelled_job(
    slurm_cluster, tmp_path
):
  del slurm_cluster  # only needed up
  pytest.importorskip("submitit")  # the [cluster] extra
  data_root = tmp_path / "data"
  local, remote = tmp_path / "local", tmp_path / "slurm"
  _run(_sweep_command(local, data_root), timeout=600)
  expected = _rows(local)
  assert len(expected) == len(SWEEP_CELLS) * len(SWEEP_SEEDS)

  # Two 1-CPU jobs at a time on the 2-CPU node.
  launch = ("--launcher=slurm", "--cluster.cpus_per_task=1")
  launch += ("--cluster.mem_gb=2", "--cluster.timeout_min=20")
  said = _run(_sweep_command(remote, data_root, *launch), timeout=120)
  assert "submitted 4 jobs" in said and "gather job" in said
  # Cancel the first job that runs: SLURM sends it SIGTERM.
  job_id, record_file = _wait_for(
      lambda: _running_record(remote), 300, "a running job"
  )
  time.sleep(3.0)  # well into its run
  subprocess.run(["scancel", job_id], check=True)
  _wait_for(_queue_is_empty, 600, "the jobs and the gather job to end")
  status = _run(_sweep_command(remote, data_root, "--status"), timeout=120)
  # Said by the job itself, or (killed inside a compile, where Python runs
  # no handler) settled from squeue's CANCELLED by --status.
  assert cluster.read_record(record_file).state == "interrupted"
  assert status.count(" interrupted ") == 1, status
  assert status.count(" done ") == 3, status
  assert job_id in status

  # A rerun submits the cancelled job alone; it resumes and finishes.
  said = _run(_sweep_command(remote, data_root, *launch), timeout=120)
  assert "submitted 1 jobs" in said, said
  _wait_for(_queue_is_empty, 600, "the resubmitted job to end")
  status = _run(_sweep_command(remote, data_root, "--status"), timeout=120)
  assert status.count(" done ") == 4, status
  _assert_same_rows(_rows(remote), expected)
  # The gather job wrote the sweep's summary from the rows.
  assert os.path.exists(remote / "summary.csv")
