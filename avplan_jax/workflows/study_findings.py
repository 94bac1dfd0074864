"""The study's six findings on one page: RESULTS/FINDINGS.md.

Each finding is read from the published sweep made for it (`SOURCES`) with the
same checks as that sweep's own report (`sweeps/findings.py`), so the page
repeats no number by hand: for each finding it gives the paper's claim, the
verdict, every check with its 95 % interval, and the rows it rests on. While
runs of the plan are missing it says how many, and calls every verdict
provisional. It is a view of the rows, remade by `python -m experiments.study
--rewrite_reports` and after every published part.
"""

from __future__ import annotations

import os
from typing import Mapping

from avplan_jax.evaluation import report
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups

FINDINGS_FILE = "FINDINGS.md"

# (finding, its check, the published sweep it is read from), in the paper's
# order. The fine-tuning finding is the grid's (the quantity sweep's
# fine-tuned 10x cells serve its own check (c), not this one).
SOURCES = (
    ("range", findings.range_finding, "quality_grid"),
    ("fov", findings.fov_finding, "quality_grid"),
    ("geometry", findings.geometry_finding, "geometric"),
    ("finetune", findings.finetune_finding, "quality_grid"),
    ("quantity", findings.quantity_finding, "quantity_quality"),
    ("influence", findings.influence_finding, "influence"),
)


def source_sweeps() -> list[str]:
  """The published sweeps the page reads, each once, in `SOURCES` order."""
  return list(dict.fromkeys(sweep for _, _, sweep in SOURCES))


def read_findings(
    results_root: str,
) -> list[tuple[findings.Finding, str, int]]:
  """(finding, source sweep, rows it was read from) for each of the six,
  each judged by the criteria edition of its sweep's rows
  (`findings.rows_edition`)."""
  rows_of = {
      sweep: results.read_rows(os.path.join(results_root, sweep))
      for sweep in source_sweeps()
  }
  out = []
  for _, check, sweep in SOURCES:
    rows = rows_of[sweep]
    finding = check(
        run_groups.group_by_setting(rows), findings.rows_edition(rows)
    )
    out.append((finding, sweep, len(rows)))
  return out


def _progress_lines(
    counts: Mapping[str, int], planned: Mapping[str, int] | None
) -> list[str]:
  if planned is None:
    return []
  missing = {
      sweep: planned[sweep] - counts.get(sweep, 0)
      for sweep in source_sweeps()
      if planned.get(sweep, 0) > counts.get(sweep, 0)
  }
  if not missing:
    return ["Every run of the study's plan has its row.", ""]
  # Only the sweeps the page reads: a plan's other sweeps (the second
  # edition's data_scaling) have no rows here to count.
  read = source_sweeps()
  done = sum(min(counts.get(s, 0), planned.get(s, 0)) for s in read)
  total = sum(planned.get(s, 0) for s in read)
  return [
      f"**Provisional: {done} of {total} runs of the plan "
      "are published** (missing: "
      + ", ".join(f"{sweep} {n}" for sweep, n in missing.items())
      + "). A verdict can change when they are in.",
      "",
  ]


def models_line(results_root: str) -> str:
  """How many distinct models the source sweeps' rows trained, all sweeps
  together (`run_groups.distinct_models`)."""
  rows = [
      row
      for sweep in source_sweeps()
      for row in results.read_rows(os.path.join(results_root, sweep))
  ]
  return models_sentence(len(rows), *run_groups.distinct_models(rows))


def models_sentence(rows: int, models: int, copied: int, again: int) -> str:
  """The page's sentence for `rows` rows holding `models` models, where
  `again` rows evaluate a model another row evaluates, `copied` of them
  because they were copied from another sweep."""
  line = (
      f"The {rows} rows of these sweeps hold {models} distinct trained models"
  )
  if not again:
    return line + "."
  if copied == again:
    how = "all copied from another sweep"
  elif not copied:
    how = "each re-evaluating another sweep's model"
  else:
    how = (
        f"{copied} of them copied from another sweep, the rest "
        "re-evaluating another sweep's models"
    )
  return line + (
      f": {again} rows evaluate a model another row evaluates ({how}), "
      "and are no new models."
  )


# Said on the page while its rows come from the first edition's code.
FIRST_EDITION_NOTE = (
    "These rows are the study's first edition: they predate the second "
    "edition's change of code (new rasters and targets, and a config identity "
    "without the logging and checkpoint cadence), so they are kept as made and "
    "checked for their integrity only (`avplan_jax/sweeps/results.py`, "
    "`EDITION`)."
)


def edition_line(results_root: str) -> str:
  """`FIRST_EDITION_NOTE` if a source sweep's row was made by the first
  edition's code (`results.row_edition`), else ""."""
  for sweep in source_sweeps():
    for row in results.read_rows(os.path.join(results_root, sweep)):
      if results.row_edition(row) == results.FIRST_EDITION:
        return FIRST_EDITION_NOTE
  return ""


def render_findings(
    read: list[tuple[findings.Finding, str, int]],
    planned: Mapping[str, int] | None = None,
    models: str = "",
    code_edition: str = "",
) -> str:
  """The page's markdown text.

  Args:
    read: `read_findings` of the folder holding the published sweeps.
    planned: runs the study's plan holds per published sweep (None: the page
      does not say whether the study is complete).
    models: `models_line` of that folder ("" = not said).
    code_edition: `edition_line` of that folder ("" = not said).
  """
  counts = {sweep: rows for _, sweep, rows in read}
  out = [
      "# The study's findings",
      "",
      'Chen et al., "What data do we need for training an AV motion planner?" '
      "(ICRA 2021), checked on the study's rows published under `results/` "
      "(`configs/presets/study.py`). Written from the rows by `python -m "
      "experiments.study --rewrite_reports`; the criteria are fixed in "
      "`avplan_jax/sweeps/findings.py`. Each sweep's `report.md` has its "
      "scale, precision and every cell.",
      "",
  ]
  edition = max(finding.edition for finding, _, _ in read)
  if edition != findings.FIRST_EDITION:
    out += [
        findings.criteria_note(edition)
        + " The new criteria: "
        + " ".join(findings.EDITION_2_CRITERIA.values()),
        "",
    ]
  if models:
    out += [models, ""]
  out += _progress_lines(counts, planned)
  if code_edition:
    out += [code_edition, ""]
  out += [
      "| # | finding | the paper | verdict here | read from |",
      "|---|---|---|---|---|",
  ]
  for number, (finding, sweep, rows) in enumerate(read, start=1):
    verdict = finding.verdict or "not testable"
    out.append(
        f"| {number} | {finding.title} | {finding.claim} | {verdict} | "
        f"[{sweep}]({sweep}/report.md), {rows} rows |"
    )
  out.append("")
  for number, (finding, _, _) in enumerate(read, start=1):
    out += finding.section(number, "##", claim=False)
  return "\n".join(out)


def write_findings(
    results_root: str, planned: Mapping[str, int] | None = None
) -> str | None:
  """Writes RESULTS/FINDINGS.md (atomically); returns its path, or None if
  no source sweep has rows."""
  read = read_findings(results_root)
  if not any(rows for _, _, rows in read):
    return None
  text = render_findings(
      read, planned, models_line(results_root), edition_line(results_root)
  )
  return report.write_text(text, os.path.join(results_root, FINDINGS_FILE))
