"""Claims on data folders: one provisioner at a time, none left by a dead one."""

import json
import os
import subprocess
import sys
import threading
import time

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.data import claims
from avplan_jax.workflows import provision
from configs.presets import quickstart

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def test_a_second_claim_waits_for_the_first(tmp_path):
  folder = str(tmp_path / "split")
  said, order = [], []
  held = threading.Event()

  def first():
    with claims.exclusive(folder, "a split"):
      held.set()
      time.sleep(0.5)
      order.append("first done")

  thread = threading.Thread(target=first)
  thread.start()
  held.wait(10)
  with claims.exclusive(folder, "a split", say=said.append):
    order.append("second in")
  thread.join()
  assert order == ["first done", "second in"]
  assert len(said) == 1 and "another process is provisioning a split" in said[0]
  assert os.path.exists(claims.lock_path(folder))


def test_the_claim_of_a_killed_holder_is_free_at_once(tmp_path):
  folder = str(tmp_path / "split")
  holder = subprocess.Popen(
      [
          sys.executable,
          "-c",
          "import sys, time\n"
          "from avplan_jax.data import claims\n"
          "with claims.exclusive(sys.argv[1], 'x'):\n"
          "  print('held', flush=True)\n"
          "  time.sleep(60)\n",
          folder,
      ],
      cwd=REPO_ROOT,
      stdout=subprocess.PIPE,
      text=True,
  )
  assert holder.stdout.readline().strip() == "held"
  holder.kill()
  holder.wait(10)
  said = []
  start = time.monotonic()
  with claims.exclusive(folder, "x", say=said.append):
    pass
  assert not said and time.monotonic() - start < 5


_PROVISION = """
import json, sys
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.workflows import provision
from configs.presets import quickstart
config = apply_overrides(quickstart.get_config(), json.loads(sys.argv[1]))
print(provision.dataset_path(config, "train"))
"""


def test_two_processes_provision_one_split_once(tmp_path):
  overrides = {"data.root": str(tmp_path), "data.train_hours": 0.01}
  config = apply_overrides(quickstart.get_config(), overrides)
  workers = [
      subprocess.Popen(
          [sys.executable, "-c", _PROVISION, json.dumps(overrides)],
          cwd=REPO_ROOT,
          stdout=subprocess.PIPE,
          stderr=subprocess.PIPE,
          text=True,
      )
      for _ in range(2)
  ]
  outputs = [w.communicate(timeout=300) for w in workers]
  for worker, (_, stderr) in zip(workers, outputs):
    assert worker.returncode == 0, stderr[-2000:]
  expected = provision.synthetic_dir(config, "train")
  assert [out.strip().splitlines()[-1] for out, _ in outputs] == [expected] * 2
  # One generated the split; the other waited for it (or, if it came second,
  # found it finished): never two generators in one staging folder.
  waited = sum("another process is provisioning" in e for _, e in outputs)
  assert waited <= 1
  assert not os.path.exists(expected + ".partial")
  assert sorted(os.listdir(expected)) == sorted(
      ["scenes.zarr", "road_map.json", "synthetic.json", "expert_events.json"]
  )
