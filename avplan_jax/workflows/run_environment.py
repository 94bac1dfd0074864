"""What a result row records of the software that made it.

A rerun of a row's command gives the row's numbers only from the same library
versions: the config identity says what was computed, not with which jax or
numpy. The study runs from the pins of the repository's `constraints.txt`
(install: `python -m pip install -c constraints.txt -e ".[test]"`), and every
new row carries `environment()`: that file's sha256, the Python version and
the installed versions of the packages that can change a number
(`NUMERIC_PACKAGES`) and the CPU (`cpu_description`: XLA compiles for the
CPU it runs on, so one model's rounding need not be another's); a sweep row
adds the devices it ran on (`device_layout`). A row whose hash differs from
the file's was made from other pins; one whose versions differ from the pins
was made outside them.
"""

from __future__ import annotations

import copy
import functools
import hashlib
from importlib import metadata
import os
import platform

import jax

# The pins file, at the repository root (beside setup.py).
CONSTRAINTS_FILE = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(__file__))),
    "constraints.txt",
)
# Packages whose release can change what a run computes (numerics, data
# reading, checkpoints); the row names their installed versions.
NUMERIC_PACKAGES = (
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "orbax-checkpoint",
    "numpy",
    "scipy",
    "tensorflow-datasets",
    "array-record",
    "grain",
    "ml-collections",
    "zarr",
    "numcodecs",
)


# The x86 vector extensions that change what XLA's CPU compiler emits (vector
# width, fused multiply-add), so the order and rounding of a sum. Two CPUs
# with the same model name and these flags compile a program the same way.
VECTOR_EXTENSIONS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
)
CPUINFO_FILE = "/proc/cpuinfo"


def cpu_description(cpuinfo_file: str = CPUINFO_FILE) -> dict:
  """{"model": name, "vector_extensions": [flag, ...]} of the first CPU in
  cpuinfo_file (Linux's /proc/cpuinfo); elsewhere, or where the file lacks
  them, the model is `platform.processor()` (else the machine type) and the
  extensions an empty list."""
  model, flags = None, set()
  try:
    with open(cpuinfo_file) as f:
      for line in f:
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model is None:
          model = value.strip()
        elif key == "flags" and not flags:
          flags = set(value.split())
        if model is not None and flags:
          break
  except OSError:
    pass
  return {
      "model": model or platform.processor() or platform.machine(),
      "vector_extensions": [f for f in VECTOR_EXTENSIONS if f in flags],
  }


def describe_cpu(cpu: dict) -> str:
  """One line for a `cpu_description()`: "AMD EPYC (avx, avx2, fma)"."""
  extensions = ", ".join(cpu.get("vector_extensions", [])) or "none listed"
  return f"{cpu.get('model')} ({extensions})"


def device_layout() -> dict:
  """The devices this process computes on: platform ("cpu", "gpu", ...),
  devices over all processes, and processes. Call it once JAX has started
  (it starts the backend, which fixes the number of CPU devices:
  `train.host_devices`)."""
  return {
      "platform": jax.default_backend(),
      "devices": jax.device_count(),
      "processes": jax.process_count(),
  }


def file_sha256(path: str) -> str | None:
  """Hex sha256 of the file's bytes, or None if there is no such file."""
  try:
    with open(path, "rb") as f:
      return hashlib.sha256(f.read()).hexdigest()
  except FileNotFoundError:
    return None


def installed_versions(packages=NUMERIC_PACKAGES) -> dict[str, str | None]:
  """{package: installed version, None if absent}."""
  versions = {}
  for package in packages:
    try:
      versions[package] = metadata.version(package)
    except metadata.PackageNotFoundError:
      versions[package] = None
  return versions


def pinned_versions(path: str = CONSTRAINTS_FILE) -> dict[str, str]:
  """{package: version} of the `name==version` lines of a constraints file
  (comments and blank lines skipped; names lower case, "_" as "-")."""
  pins = {}
  with open(path) as f:
    for line in f:
      line = line.split("#", 1)[0].strip()
      if not line:
        continue
      name, separator, version = line.partition("==")
      if not separator:
        raise ValueError(
            f"{path}: {line!r} is not an exact pin (name==version)"
        )
      pins[name.strip().lower().replace("_", "-")] = version.strip()
  return pins


def environment(constraints_file: str = CONSTRAINTS_FILE) -> dict:
  """The row's `environment` section (a fresh copy; computed once per process).

  Keys: constraints_sha256 (None where the file is absent, e.g. an installed
  copy without the repository), python, packages ({name: version}), off_pins
  (the packages whose installed version is not the pinned one) and cpu
  (`cpu_description`).
  """
  return copy.deepcopy(_environment(constraints_file))


@functools.lru_cache(maxsize=None)
def _environment(constraints_file: str) -> dict:
  packages = installed_versions()
  sha = file_sha256(constraints_file)
  pins = pinned_versions(constraints_file) if sha else {}
  return {
      "constraints_sha256": sha,
      "python": platform.python_version(),
      "packages": packages,
      "off_pins": sorted(
          name
          for name, version in packages.items()
          if name in pins and pins[name] != version
      ),
      "cpu": cpu_description(),
  }
