"""Module docstrings say what a module is for and why, in at most 20 lines.

Long derivations and format details belong next to the function they explain.
Every module under avplan_jax/, benchmarks/, experiments/ and configs/ is
parsed (not imported).
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_LINES = 20


def docstring_lines(path: pathlib.Path) -> int:
  """Lines of the module docstring (0 without one)."""
  doc = ast.get_docstring(ast.parse(path.read_text(), str(path)))
  return len(doc.splitlines()) if doc else 0


def test_module_docstrings_are_short():
  long = [
      f"{path.relative_to(ROOT)}: {n} lines"
      for top in ("avplan_jax", "benchmarks", "configs", "experiments")
      for path in sorted((ROOT / top).rglob("*.py"))
      if (n := docstring_lines(path)) > MAX_LINES
  ]
  assert not long, (
      f"module docstrings over {MAX_LINES} lines (move the details to the "
      "function they explain):\n" + "\n".join(long)
  )


def test_the_count_is_of_the_docstring_text(tmp_path):
  path = tmp_path / "m.py"
  path.write_text('"""One.\n\nTwo\nthree.\n"""\n\nX = 1\n')
  assert docstring_lines(path) == 4
  path.write_text("X = 1\n")
  assert docstring_lines(path) == 0
