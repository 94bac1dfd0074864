"""The README and the docs/ pages link only to files and headings that exist."""

import glob
import os
import re

import pytest

REPOSITORY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# [text](target) and ![alt](target); a target ends at whitespace or ")".
MARKDOWN_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
CODE_BLOCK = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def pages():
  """The README and every docs/*.md page, as paths relative to the repo."""
  found = ["README.md"]
  for path in sorted(glob.glob(os.path.join(REPOSITORY, "docs", "*.md"))):
    found.append(os.path.relpath(path, REPOSITORY))
  return found


def relative_links(text):
  """Link targets in markdown `text` that point into the repository.

  Code blocks and inline code are left out (their brackets are code), and so
  are absolute URLs and mail links.
  """
  prose = INLINE_CODE.sub("", CODE_BLOCK.sub("", text))
  targets = MARKDOWN_LINK.findall(prose)
  return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def heading_anchors(text):
  """GitHub's anchors for the headings of markdown `text`.

  GitHub lower-cases a heading, drops what is not a letter, digit, space,
  hyphen or underscore, and turns spaces into hyphens.
  """
  anchors = set()
  for line in CODE_BLOCK.sub("", text).splitlines():
    match = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
    if match:
      title = match.group(1).lower()
      anchors.add(re.sub(r"[^\w\- ]", "", title).replace(" ", "-"))
  return anchors


def read(relative_path):
  with open(os.path.join(REPOSITORY, relative_path), encoding="utf-8") as f:
    return f.read()


def test_links_are_found_outside_code_only():
  text = (
      "[a](docs/a.md) ![b](img/b.gif) [web](https://x.org) [h](#top)\n"
      "`[not](code.md)`\n```\n[not](block.md)\n```\n"
  )
  assert relative_links(text) == ["docs/a.md", "img/b.gif", "#top"]
  assert heading_anchors("## Real Lyft L5 data\n# A, b: c\n") == {
      "real-lyft-l5-data",
      "a-b-c",
  }


@pytest.mark.parametrize("page", pages())
def test_every_relative_link_resolves(page):
  text = read(page)
  folder = os.path.dirname(os.path.join(REPOSITORY, page))
  broken = []
  for target in relative_links(text):
    path, _, anchor = target.partition("#")
    if path:
      resolved = os.path.normpath(os.path.join(folder, path))
      if not os.path.exists(resolved):
        broken.append(
            f"{target}: no file {os.path.relpath(resolved, REPOSITORY)}"
        )
        continue
      if not anchor or not resolved.endswith(".md"):
        continue
      anchors = heading_anchors(read(os.path.relpath(resolved, REPOSITORY)))
    else:
      anchors = heading_anchors(text)
    if anchor and anchor not in anchors:
      broken.append(f"{target}: no heading #{anchor}")
  assert not broken, f"{page}: " + "; ".join(broken)


def test_the_readme_links_to_every_docs_page():
  linked = {
      os.path.normpath(t.partition("#")[0])
      for t in relative_links(read("README.md"))
  }
  unlinked = [p for p in pages()[1:] if p not in linked]
  assert not unlinked, f"docs pages the README does not link: {unlinked}"
