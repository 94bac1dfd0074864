r"""Cluster resources of a `--launcher=slurm` sweep or study (not part of any
run's identity: the same runs on other resources give the same rows).

  python -m experiments.sweep --config configs/sweeps/quickstart.py \
      --workdir /shared/quickstart --launcher=slurm \
      --cluster.partition=gpu --cluster.gpus_per_node=1 --cluster.cpus_per_task=8
"""

import ml_collections


def get_config():
  config = ml_collections.ConfigDict()
  # sbatch --partition; "" submits to the cluster's default partition.
  config.partition = ""
  # Wall-time limit of each job in minutes; 0 = three times the longest
  # job's estimate (`avplan_jax/sweeps/cost.py`), at least 30 minutes. A job
  # stopped by its limit is "interrupted" and a rerun resumes it.
  config.timeout_min = 0
  # Cores of each job; 0 = one per host device its runs train on
  # (`train.host_devices`, 2 by default), which a CPU job may not go below.
  config.cpus_per_task = 0
  config.gpus_per_node = 0
  config.mem_gb = 16.0
  # Extra sbatch options, space-separated key=value ("account=lab qos=low").
  config.sbatch_options = ""
  # At most this many jobs of one submission run at once (the array's %N).
  config.array_parallelism = 64
  # Job logs and submitit's files; "" = WORKDIR/jobs/logs.
  config.log_folder = ""
  config.lock()
  return config
