"""CPU training over several host devices: how many, set before JAX starts.

On a CPU, XLA can present the host as several devices; training then splits
each batch over them as over GPUs (`sharding`), one device per core, and each
device builds and rasterizes its own part of the batch. `config.train.
host_devices` says how many. The count is part of a run's identity (the
weights differ from another count's in the last bits: the gradient sums run
in another order), so a resume or a rerun under another count is another run.

JAX fixes the number of CPU devices when its backend starts (the first array
or device query), so the entry points (`experiments.train`, a sweep or the
study, a cluster job) call `request` first; `training_devices` then checks
that the process has them. On a GPU the count is unused: training runs on
the accelerators.
"""

from __future__ import annotations

from typing import Iterable

import jax


class HostDevicesError(ValueError):
  """The process's CPU devices are not the ones a run asks for."""


def _how_to(count: int) -> str:
  return (
      "start it through experiments.train, experiments.sweep or "
      "experiments.study (they set the count before JAX starts), or set "
      f"XLA_FLAGS=--xla_force_host_platform_device_count={count}"
  )


def shared_count(counts: Iterable[int]) -> int:
  """The one `train.host_devices` of runs that share a process (a sweep, a
  cluster job): its runs train one after another on one JAX backend.

  Raises:
    ValueError: the runs ask for different counts, or for none.
  """
  found = sorted({int(count) for count in counts})
  if not found:
    raise ValueError("no runs, so no train.host_devices to start JAX with")
  if len(found) > 1:
    raise ValueError(
        "runs of one process share one JAX backend, but these ask for "
        f"train.host_devices {found}: run them as separate commands"
    )
  if found[0] < 1:
    raise ValueError(f"train.host_devices={found[0]} must be at least 1")
  return found[0]


def request(count: int) -> None:
  """Starts JAX's CPU backend with `count` devices (call before any JAX
  operation), or checks that the started one has them.

  Overrides XLA_FLAGS' --xla_force_host_platform_device_count.

  Raises:
    HostDevicesError: JAX started before with another number of CPU devices.
  """
  count = int(count)
  try:
    jax.config.update("jax_num_cpu_devices", count)
  except RuntimeError:
    started = len(jax.local_devices(backend="cpu"))
    if started != count:
      raise HostDevicesError(
          f"train.host_devices={count}, but JAX already started with "
          f"{started} CPU device(s) in this process; {_how_to(count)}"
      ) from None


def training_devices(config) -> list:
  """The devices a run of `config` trains on: on a CPU backend the first
  `config.train.host_devices` CPU devices of each process; elsewhere every
  device (the accelerators).

  Raises:
    HostDevicesError: a process has fewer CPU devices than the config asks
      for (JAX started before `request`).
  """
  devices = jax.devices()
  if jax.default_backend() != "cpu":
    return devices
  count = int(config.train.host_devices)
  chosen = []
  for process in sorted({d.process_index for d in devices}):
    own = sorted(
        (d for d in devices if d.process_index == process), key=lambda d: d.id
    )
    if len(own) < count:
      raise HostDevicesError(
          f"config.train.host_devices={count}, but process {process} has "
          f"{len(own)} CPU device(s); {_how_to(count)}"
      )
    chosen += own[:count]
  return chosen
