"""CPU training's host devices: set before JAX starts, checked, part of a run.

This process has one CPU device (JAX started long before these tests); the
multi-device path runs in a subprocess started with more.
"""

import json
import os
import subprocess
import sys

import jax
import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.sweeps import plan
from avplan_jax.train import host_devices
from avplan_jax.train import run_config
from avplan_jax.workflows import cluster
from avplan_jax.workflows import sweep_runner as runner
from configs import base
from configs import cluster as cluster_config
from tests import training_fixtures
from tests.tiny_sweep import tiny_sweep
from tests import host_device_env

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def test_the_default_uses_both_cores_and_one_device_is_the_old_identity():
  config = base.get_config()
  assert config.train.host_devices == 2
  one = base.get_config()
  one.train.host_devices = 1
  # Runs made before the field existed ran on one device: at 1 it is left
  # out, so their configs keep their hashes; at 2 it is part of the run.
  assert "host_devices" not in config_identity.as_json(one)["train"]
  assert config_identity.as_json(config)["train"]["host_devices"] == 2
  assert config_identity.differences(one, config) == [
      ("train.host_devices", config_identity.MISSING, 2)
  ]
  assert plan.training_key(one) != plan.training_key(config)


def test_runs_of_one_process_must_agree_on_the_count():
  assert host_devices.shared_count([2, 2, 2]) == 2
  with pytest.raises(ValueError, match=r"train.host_devices \[1, 2\]"):
    host_devices.shared_count([1, 2])
  with pytest.raises(ValueError, match="at least 1"):
    host_devices.shared_count([0])


def test_a_started_backend_is_checked_not_changed():
  jax.devices()  # started, with this process's one CPU device
  host_devices.request(1)  # what it has: passes
  with pytest.raises(host_devices.HostDevicesError) as caught:
    host_devices.request(2)
  message = str(caught.value)
  assert "\n" not in message
  assert "train.host_devices=2" in message and "1 CPU device" in message
  assert "--xla_force_host_platform_device_count=2" in message


def test_training_refuses_a_count_the_process_lacks():
  config = training_fixtures.tiny_config()
  assert host_devices.training_devices(config) == jax.devices()[:1]
  config.train.host_devices = 2
  with pytest.raises(host_devices.HostDevicesError, match="has 1 CPU device"):
    host_devices.training_devices(config)


def test_a_resume_under_another_count_is_refused_in_one_line(tmp_path):
  config = training_fixtures.tiny_config()  # 1 device
  run_config.save_config(config, str(tmp_path))
  other = training_fixtures.tiny_config()
  other.train.host_devices = 2
  with pytest.raises(run_config.WorkdirConfigError) as caught:
    run_config.check_workdir(other, str(tmp_path))
  message = str(caught.value)
  assert "\n" not in message and "train.host_devices" in message
  run_config.check_workdir(config, str(tmp_path))  # the same count resumes
  # A workdir saved before the field existed trained on one device.
  training_fixtures.drop_saved_field(tmp_path, "train", "host_devices")
  run_config.check_workdir(config, str(tmp_path))
  with pytest.raises(run_config.WorkdirConfigError, match="host_devices"):
    run_config.check_workdir(other, str(tmp_path))


def test_a_row_of_another_count_is_not_the_runs(tmp_path):
  run = plan.expand(tiny_sweep(tmp_path))[0]
  row = {
      "edition": runner.results.EDITION,
      "config": config_identity.as_json(run.config),
  }
  assert runner.row_differences(row, run) == []
  other = run.config.copy_and_resolve_references()
  with other.unlocked():
    other.train.host_devices = 2
  row["config"] = config_identity.as_json(other)
  assert runner.row_differences(row, run) == [
      ("train.host_devices", 2, config_identity.MISSING)
  ]


def _sweep_at(root, count):
  return apply_overrides(
      tiny_sweep(root), {"train.host_devices": count}, "test sweep"
  )


def test_a_cluster_job_asks_for_a_core_per_host_device(tmp_path):
  settings = cluster_config.get_config()  # cpus_per_task 0: follow the runs
  for count in (1, 2):
    jobs = cluster.sweep_jobs(_sweep_at(tmp_path, count), str(tmp_path / "w"))
    assert [cluster.job_host_devices(job) for job in jobs] == [count]
    assert cluster.cpus_per_task(settings, jobs) == count
    assert f"--cpus-per-task={count} " in cluster.describe_resources(
        settings, 30, cluster.cpus_per_task(settings, jobs)
    )
  # An explicit request stands, but a CPU job may not have fewer cores than
  # devices; a GPU job trains on its GPUs and may.
  with settings.unlocked():
    settings.cpus_per_task = 1
  with pytest.raises(ValueError) as caught:
    cluster.cpus_per_task(settings, jobs)
  assert "\n" not in str(caught.value)
  assert "cpus_per_task=1 is fewer cores than" in str(caught.value)
  with settings.unlocked():
    settings.gpus_per_node = 1
  assert cluster.cpus_per_task(settings, jobs) == 1


def _worker():
  """Subprocess: XLA_FLAGS offers 4 CPU devices, the config asks for 2."""
  config = training_fixtures.tiny_config()
  config.train.host_devices = 2
  host_devices.request(config.train.host_devices)  # before JAX starts
  chosen = host_devices.training_devices(config)
  print(json.dumps({"devices": jax.device_count(), "chosen": len(chosen)}))


def test_the_entry_points_count_overrides_xla_flags_in_a_fresh_process():
  env = host_device_env.with_host_devices(4)
  done = subprocess.run(
      [sys.executable, "-m", "tests.train.test_host_devices"],
      cwd=REPO_ROOT,
      env=env,
      capture_output=True,
      text=True,
      timeout=120,
      check=False,
  )
  assert done.returncode == 0, done.stderr[-3000:]
  assert json.loads(done.stdout.splitlines()[-1]) == {
      "devices": 2,
      "chosen": 2,
  }


if __name__ == "__main__":
  _worker()
