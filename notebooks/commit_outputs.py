r"""Executes notebooks/quickstart.ipynb in place, so it is committed with outputs.

  python notebooks/commit_outputs.py

Runs every cell in a fresh python3 kernel started in notebooks/ (as Jupyter
would) with the notebook's own parameters, then shrinks the embedded PNGs
(at most MAX_IMAGE_WIDTH pixels wide, palette-quantised) and keeps of each
progress bar its final state (what a notebook viewer shows after "\r"), so
that the committed file stays well under a megabyte. A cell error stops it with the traceback and
leaves the file as it was.
"""

import base64
import io
import os
import sys

import nbclient
import nbformat
from PIL import Image

NOTEBOOK = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "quickstart.ipynb"
)
MAX_IMAGE_WIDTH = 640
CELL_TIMEOUT_S = 1800


def shrink_png(data: str) -> str:
  """A base64 PNG at most MAX_IMAGE_WIDTH wide, with a 256-colour palette."""
  image = Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")
  if image.width > MAX_IMAGE_WIDTH:
    height = round(image.height * MAX_IMAGE_WIDTH / image.width)
    image = image.resize((MAX_IMAGE_WIDTH, height), Image.LANCZOS)
  out = io.BytesIO()
  image.quantize(256).save(out, format="PNG", optimize=True)
  return base64.b64encode(out.getvalue()).decode()


def final_lines(text: str) -> str:
  """Text as a terminal leaves it: of each line, what the last "\r" left."""
  lines = []
  for line in text.split("\n"):
    shown = [part for part in line.split("\r") if part.strip()]
    lines.append(shown[-1] if shown else "")
  return "\n".join(lines)


def merged_streams(outputs: list) -> list:
  """Consecutive stream outputs of one name joined, bars at their final state."""
  merged = []
  for output in outputs:
    if (
        output.output_type == "stream"
        and merged
        and merged[-1].output_type == "stream"
        and merged[-1].name == output.name
    ):
      merged[-1].text += output.text
    else:
      merged.append(output)
  for output in merged:
    if output.output_type == "stream":
      output.text = final_lines(output.text)
  return merged


def tidy(notebook) -> None:
  """Smaller PNGs and final-state bars, in place."""
  for cell in notebook.cells:
    if cell.cell_type != "code":
      continue
    cell.outputs = merged_streams(cell.outputs)
    for output in cell.outputs:
      if "image/png" in output.get("data", {}):
        output.data["image/png"] = shrink_png(output.data["image/png"])


def main() -> None:
  notebook = nbformat.read(NOTEBOOK, as_version=4)
  nbclient.NotebookClient(
      notebook,
      timeout=CELL_TIMEOUT_S,
      kernel_name="python3",
      resources={"metadata": {"path": os.path.dirname(NOTEBOOK)}},
  ).execute()
  tidy(notebook)
  nbformat.write(notebook, NOTEBOOK)
  print(
      f"{NOTEBOOK}: {os.path.getsize(NOTEBOOK) / 1024:.0f} KiB", file=sys.stderr
  )


if __name__ == "__main__":
  main()
