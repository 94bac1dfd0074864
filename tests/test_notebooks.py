"""Executes the notebooks end to end on tiny settings (nbclient, kernel python3).

Each notebook's cell tagged "parameters" is replaced by tiny values (tmp_path
workdirs, a 2-scene world, a 32 x 32 raster, a width-4 model, 1 epoch) and every
cell is run in a fresh kernel started in notebooks/, as Jupyter would; any cell
error fails the test with its traceback. The checks then read what the notebook
left on disk and printed.
"""

import ast
import json
import math
import os
import subprocess
import sys

import nbclient
import nbformat
import pytest

from tests import sweep_rows

NOTEBOOKS = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "notebooks"
)
CELL_TIMEOUT_S = 300
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# The tiny knobs of tests/workflows/test_sweep_runner.py, as notebook
# parameters.
TINY_QUICKSTART = """\
WORKDIR = {workdir!r}
DATA_ROOT = {data_root!r}
TRAIN_HOURS = 0.007  # 2 scenes
VAL_HOURS = 0.007
FRAME_STRIDE = 8
MAX_AGENTS = 16
MAX_LANES = 24
RASTER_SIZE = (32, 32)
PIXEL_SIZE = 3.5
MODEL_WIDTH = 4
EPOCHS = 1
BATCH_SIZE = 16
LEARNING_RATE = 2e-3
WARMUP_STEPS = 1
LOG_EVERY_STEPS = 1
TRAIN_RANGE_M = float("inf")
TRAIN_FOV_DEG = 360.0
EVAL_BATCH_SIZE = 32
CLOSED_LOOP_SCENES = 1
CLOSED_LOOP_BATCH = 1
INFLUENCE_SAMPLES = 4
SHOW_SCENE = 1
SHOW_FRAME = 30
CHEAP_RANGE_M = 20.0
CHEAP_FOV_DEG = 70.0
SEED = 0
"""

TINY_PAPER_FIGURES = """\
SWEEP_WORKDIR = {workdir!r}
OUTPUT_DIR = {output_dir!r}
HEATMAP_METRIC = "fde"
"""


def _read(name: str) -> nbformat.NotebookNode:
  return nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)


def _parameters_cell(notebook, name: str):
  tagged = [
      c
      for c in notebook.cells
      if "parameters" in c.get("metadata", {}).get("tags", [])
  ]
  assert len(tagged) == 1, f"{name}: {len(tagged)} cells tagged 'parameters'"
  return tagged[0]


def _assigned_names(source: str) -> list[str]:
  """Names assigned at the top level of `source`, in order."""
  return [
      target.id
      for node in ast.parse(source).body
      if isinstance(node, ast.Assign)
      for target in node.targets
  ]


def execute_with_parameters(
    name: str, parameters: str
) -> nbformat.NotebookNode:
  """Runs notebook `name` with its parameters cell replaced; returns it executed.

  The replacement must set exactly the knobs the notebook's cell sets, so a knob
  added to the notebook cannot silently run at its full-size default here.
  """
  notebook = _read(name)
  cell = _parameters_cell(notebook, name)
  assert _assigned_names(parameters) == _assigned_names(cell.source), name
  cell.source = parameters
  client = nbclient.NotebookClient(
      notebook,
      timeout=CELL_TIMEOUT_S,
      kernel_name="python3",
      resources={"metadata": {"path": NOTEBOOKS}},
  )
  client.execute()  # raises CellExecutionError (with the traceback) on an error
  return notebook


def _outputs(notebook, output_type: str) -> list:
  return [
      o
      for c in notebook.cells
      if c.cell_type == "code"
      for o in c.outputs
      if o.output_type == output_type
  ]


def _printed(notebook) -> str:
  return "".join(
      o.text for o in _outputs(notebook, "stream") if o.name == "stdout"
  )


def _display_mimes(notebook) -> list[str]:
  return [mime for o in _outputs(notebook, "display_data") for mime in o.data]


def _is_png(path: str) -> bool:
  with open(path, "rb") as f:
    return f.read(len(PNG_MAGIC)) == PNG_MAGIC


def test_paper_figures_committed_without_outputs():
  notebook = _read("paper_figures.ipynb")
  nbformat.validate(notebook)
  assert notebook.metadata.kernelspec.name == "python3"
  code = [c for c in notebook.cells if c.cell_type == "code"]
  assert code and all(
      c.outputs == [] and c.execution_count is None for c in code
  )
  _parameters_cell(notebook, "paper_figures.ipynb")


MAX_COMMITTED_BYTES = 1_000_000


def test_quickstart_committed_with_the_outputs_of_one_clean_run():
  # A reader sees what the notebook shows without running it: every code cell
  # ran once, in order, in one kernel, without an error, and the file is small.
  path = os.path.join(NOTEBOOKS, "quickstart.ipynb")
  assert os.path.getsize(path) < MAX_COMMITTED_BYTES
  notebook = _read("quickstart.ipynb")
  nbformat.validate(notebook)
  assert notebook.metadata.kernelspec.name == "python3"
  code = [c for c in notebook.cells if c.cell_type == "code"]
  assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
  assert not _outputs(notebook, "error")
  assert _display_mimes(notebook).count("image/png") == 8
  assert "open loop:   ADE" in _printed(notebook)
  assert "planner of step" in _printed(notebook)
  _parameters_cell(notebook, "quickstart.ipynb")


def _setup_cell(**assignments) -> str:
  """The quickstart's setup cell with its REPO_URL / CLONE_DIR lines replaced."""
  cell = _read("quickstart.ipynb").cells[2]
  assert cell.source.startswith("# Finds the checkout"), cell.source[:80]
  lines = cell.source.splitlines()
  for name, value in assignments.items():
    index = next(
        i for i, line in enumerate(lines) if line.startswith(f"{name} = ")
    )
    lines[index] = f"{name} = {value!r}"
    if lines[index + 1].startswith("    "):  # a continued assignment
      del lines[index + 1]
  return "\n".join(lines)


def _run_cell(source: str, cwd) -> subprocess.CompletedProcess:
  return subprocess.run(
      [sys.executable, "-c", source],
      cwd=cwd,
      text=True,
      capture_output=True,
      timeout=120,
  )


def test_colab_setup_clones_repo_url_from_a_clean_folder(tmp_path):
  # A clean runtime: no checkout around the working folder. The cell clones
  # REPO_URL (here this checkout) and puts the clone on sys.path; it installs
  # only on Colab.
  repo = os.path.dirname(NOTEBOOKS)
  clone = tmp_path / "clone"
  done = _run_cell(
      _setup_cell(REPO_URL=repo, CLONE_DIR=str(clone))
      + "\nprint('on path:', sys.path[0])",
      cwd=tmp_path,
  )
  assert done.returncode == 0, done.stderr
  assert f"avplan_jax checkout: {clone}" in done.stdout
  assert f"on path: {clone}" in done.stdout
  assert (clone / "configs" / "base.py").is_file()
  # Run again (a rerun of the cell): the clone is reused.
  again = _run_cell(
      _setup_cell(REPO_URL=repo, CLONE_DIR=str(clone)), cwd=tmp_path
  )
  assert again.returncode == 0 and "Cloning" not in again.stderr


def test_colab_setup_without_repo_url_says_what_to_set(tmp_path):
  done = _run_cell(_setup_cell(CLONE_DIR=str(tmp_path / "clone")), cwd=tmp_path)
  assert done.returncode != 0
  assert "set REPO_URL in this cell to the Git URL" in done.stderr
  assert not (tmp_path / "clone").exists()


@pytest.fixture(scope="module")
def quickstart_run(tmp_path_factory):
  root = tmp_path_factory.mktemp("quickstart")
  workdir = str(root / "run")
  notebook = execute_with_parameters(
      "quickstart.ipynb",
      TINY_QUICKSTART.format(workdir=workdir, data_root=str(root / "data")),
  )
  return workdir, notebook


def test_quickstart_trains_and_logs(quickstart_run):
  workdir, notebook = quickstart_run
  assert not _outputs(notebook, "error")
  # 2 scenes x 31 samples (frames 0, 8, ..., 240) = 62; batches of 16, the last
  # partial one dropped: 3 steps, each logged, the last one checkpointed.
  assert os.listdir(os.path.join(workdir, "checkpoints")) == ["3"]
  with open(os.path.join(workdir, "metrics.jsonl")) as f:
    records = [json.loads(line) for line in f]
  train = [r for r in records if r["phase"] == "train"]
  assert [r["step"] for r in train] == [1, 2, 3]
  assert all(math.isfinite(r["loss"]) for r in train)
  with open(os.path.join(workdir, "config.json")) as f:
    saved = json.load(f)
  assert saved["raster"]["size"] == [32, 32] and saved["model"]["width"] == 4


def test_quickstart_evaluates_with_influence(quickstart_run):
  workdir, notebook = quickstart_run
  output_dir = os.path.join(workdir, "eval", "step_3")
  with open(os.path.join(output_dir, "metrics.json")) as f:
    metrics = json.load(f)
  # Every 8th validation frame (the quickstart preset's open-loop stride)
  # of the 2 scenes, but the last of each (no future).
  assert metrics["open_loop"]["num_samples"] == 2 * len(range(0, 247, 8))
  assert (
      math.isfinite(metrics["open_loop"]["ade"])
      and metrics["open_loop"]["ade"] > 0
  )
  assert metrics["closed_loop"]["num_scenes"] == 1
  assert metrics["influence"]["num_agents"] > 0
  for picture in (
      "step_error.png",
      "closed_loop_outcomes.png",
      "influence_histograms.png",
      "influence_samples/sample_0.png",
  ):
    assert _is_png(os.path.join(output_dir, picture))
  printed = _printed(notebook)
  assert f"step 3: {output_dir}" in printed
  assert "open loop:   ADE" in printed and "influence:" in printed


def test_quickstart_describes_and_pictures_the_data(quickstart_run):
  workdir, notebook = quickstart_run
  printed = _printed(notebook)
  assert any(line.split() == ["scenes", "2"] for line in printed.splitlines())
  assert "brake_for_leader" in printed
  assert _is_png(os.path.join(workdir, "pictures", "scene1_frame30.png"))
  # The scene, the raster pair, the loss curves, the four evaluation figures
  # (step error, closed-loop outcomes, influence histograms, most influenced
  # sample) and the Planner API's plans over their raster.
  assert _display_mimes(notebook).count("image/png") == 8


def test_quickstart_drives_the_planner_through_its_python_api(quickstart_run):
  _, notebook = quickstart_run
  printed = _printed(notebook)
  # The tiny run's last checkpoint is step 3; the planner predicts 12 poses.
  assert "planner of step 3: 12 poses" in printed
  moved = float(printed.split("moves the last one by ")[1].split(" m")[0])
  assert math.isfinite(moved) and moved >= 0.0


@pytest.fixture(scope="module")
def paper_figures_run(tmp_path_factory):
  workdir = tmp_path_factory.mktemp("sweep")
  # A range x FoV grid where only 20 m is worse (3 seeds) and one noisy cell: the
  # rows of tests/workflows/test_sweep_report.py, whose verdicts that test
  # checks.
  rows = sweep_rows.grid_rows(
      lambda r, f: 2.0 if r == 20.0 else 1.0,
      lambda r, f: 0.0625 if r == 20.0 else 0.03125,
      seed_offsets=(-0.0625, 0.0, 0.0625),
  )
  rows.append(
      sweep_rows.row("noisy", 0, 1.0625, 0.03125, iou=0.1, rotation_deg=30.0)
  )
  sweep_rows.write_rows(workdir, rows)
  output_dir = workdir.parent / f"{workdir.name}_figures"
  notebook = execute_with_parameters(
      "paper_figures.ipynb",
      TINY_PAPER_FIGURES.format(
          workdir=str(workdir), output_dir=str(output_dir)
      ),
  )
  return str(workdir), str(output_dir), notebook


def test_paper_figures_writes_figures_and_report(paper_figures_run):
  workdir, output_dir, notebook = paper_figures_run
  assert not _outputs(notebook, "error")
  # The sweep folder is only read: it still holds its rows alone.
  assert os.listdir(workdir) == ["results"]
  assert sorted(os.listdir(os.path.join(output_dir, "figures"))) == [
      "geometric_noise.png",
      "grid_ade.png",
      "grid_collision_rate.png",
      "notebook_grid_fde.png",
      "step_error.png",
  ]
  assert all(
      _is_png(os.path.join(output_dir, "figures", name))
      for name in os.listdir(os.path.join(output_dir, "figures"))
  )
  with open(os.path.join(output_dir, "report.md")) as f:
    report_text = f.read()
  assert "| 1 | Range | reproduced |" in report_text.splitlines()
  assert "## Figures" in report_text
  assert "](figures/grid_ade.png)" in report_text
  rows_dir = os.path.relpath(os.path.join(workdir, "results"), output_dir)
  assert f"`{rows_dir}/` (relative to this report)" in report_text


def test_paper_figures_shows_table_figures_and_report(paper_figures_run):
  _, _, notebook = paper_figures_run
  printed = _printed(notebook)
  assert "49 runs in 17 cells" in printed
  # One summary line per cell, e.g. "r20_f70" with its 3 seeds.
  assert any(
      line.split()[:2] == ["r20_f70", "3"] for line in printed.splitlines()
  )
  # The 4 figures of write_all_figures and the extra FDE heatmap.
  assert _display_mimes(notebook).count("image/png") == 5
  shown = [
      o.data["text/markdown"]
      for o in _outputs(notebook, "display_data")
      if "text/markdown" in o.data
  ]
  report_shown = [text for text in shown if text.startswith("# Sweep report:")]
  assert len(report_shown) == 1
  assert "| 1 | Range | reproduced |" in report_shown[0]
  assert "## Figures" not in report_shown[0]
