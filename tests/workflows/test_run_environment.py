"""The pins the study runs from (constraints.txt) and what rows record of them."""

import ast
import hashlib
import pathlib

import pytest

from avplan_jax.workflows import run_environment

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _setup_requirements(name):
  """The requirement strings of setup.py's list `name` (parsed, not run)."""
  tree = ast.parse((ROOT / "setup.py").read_text())
  for node in tree.body:
    if isinstance(node, ast.Assign) and node.targets[0].id == name:
      return [element.value for element in node.value.elts]
  raise AssertionError(f"setup.py has no {name}")


def _name(requirement):
  for separator in "<>=!~; [":
    requirement = requirement.split(separator, 1)[0]
  return requirement.strip().lower().replace("_", "-")


def test_every_requirement_of_setup_is_pinned_exactly():
  pins = run_environment.pinned_versions(str(ROOT / "constraints.txt"))
  for name in ("INSTALL_REQUIRES", "TEST_REQUIRES"):
    for requirement in _setup_requirements(name):
      assert _name(requirement) in pins, requirement
  for package in run_environment.NUMERIC_PACKAGES:
    assert package in pins, package
  assert all(version and version[0].isdigit() for version in pins.values())


def test_the_constraints_file_is_found_and_hashed():
  assert pathlib.Path(run_environment.CONSTRAINTS_FILE) == (
      ROOT / "constraints.txt"
  )
  sha = hashlib.sha256((ROOT / "constraints.txt").read_bytes()).hexdigest()
  environment = run_environment.environment()
  assert environment["constraints_sha256"] == sha
  assert set(environment["packages"]) == set(run_environment.NUMERIC_PACKAGES)
  # A copy: a caller that edits its row leaves the next row's alone.
  environment["packages"]["jax"] = "edited"
  assert run_environment.environment()["packages"]["jax"] != "edited"


def test_versions_off_the_pins_are_named(tmp_path):
  jax = run_environment.installed_versions(("jax",))["jax"]
  pins = tmp_path / "constraints.txt"
  pins.write_text(f"# a comment\nnumpy==0.0.1  # old\n\njax=={jax}\n")
  environment = run_environment.environment(str(pins))
  assert environment["off_pins"] == ["numpy"]
  assert run_environment.environment(str(tmp_path / "none.txt")) == {
      **environment,
      "constraints_sha256": None,
      "off_pins": [],
  }
  pins.write_text("numpy>=1\n")
  with pytest.raises(ValueError, match="not an exact pin"):
    run_environment.pinned_versions(str(pins))


def test_the_cpu_is_read_from_cpuinfo(tmp_path):
  cpuinfo = tmp_path / "cpuinfo"
  cpuinfo.write_text(
      "processor\t: 0\nmodel name\t: AMD EPYC 7B13\n"
      "flags\t\t: fpu sse4_2 avx avx2 fma sha_ni\n\n"
      "processor\t: 1\nmodel name\t: AMD EPYC 7B13\nflags\t\t: fpu\n"
  )
  cpu = run_environment.cpu_description(str(cpuinfo))
  assert cpu == {
      "model": "AMD EPYC 7B13",
      "vector_extensions": ["sse4_2", "avx", "avx2", "fma"],
  }
  assert run_environment.describe_cpu(cpu) == (
      "AMD EPYC 7B13 (sse4_2, avx, avx2, fma)"
  )
  # No cpuinfo (not Linux): the platform's name for it, no extensions.
  missing = run_environment.cpu_description(str(tmp_path / "none"))
  assert missing["model"] and missing["vector_extensions"] == []
  assert run_environment.environment()["cpu"] == (
      run_environment.cpu_description()
  )
