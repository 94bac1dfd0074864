"""Imports run one way: a lower layer never imports a higher one.

Every module under avplan_jax/, benchmarks/, experiments/ and configs/ is
parsed (not imported), and each import of a project module, at the top or
inside a function, is checked against the layer map below. Rooms split into
sub-packages (pipeline, synthetic) have a map of their own (`INSIDE`). The
layer map allows any import within a layer, so the modules' own import graph
(the same imports, module to module) is also checked for cycles: two modules
of one package must not import each other, even where one does it inside a
function.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROJECT = ("avplan_jax", "benchmarks", "configs", "experiments", "tests")

# The main stack, top first: a layer may import any layer below it.
STACK = (
    "experiments",
    "avplan_jax.workflows",  # whole jobs that write files: provision, evaluate,
    #                          run a sweep or the study, reports
    "avplan_jax.plots",  # every figure: of sweep rows, rasters, scenes, metrics
    "avplan_jax.sweeps",  # sweep plans, result rows, intervals, findings
    "avplan_jax.evaluation",  # metrics (reads checkpoints through train)
    "avplan_jax.train",
    "avplan_jax.model",
    "avplan_jax.pipeline",  # on-device degrade / perturb / rasterize
    "avplan_jax.data",
    "avplan_jax.physics",  # IDM and box overlap, in numpy or jnp (xp)
    "avplan_jax.geometry",
    "avplan_jax.host_geometry",  # numpy lengths and box corners, no JAX
)
# Beside the stack: what each may import (and nothing else of the project).
SIDE = {
    # A source of scenes beside data (the synthetic world).
    "avplan_jax.synthetic": (
        "avplan_jax.data",
        "avplan_jax.physics",
        # numpy only: the generator runs without JAX (tests/test_cli.py)
        "avplan_jax.host_geometry",
    ),
    # Fixtures (hand-made scenes) for the tests and benchmarks only; they are
    # built from the data model's records.
    "avplan_jax.testing": ("avplan_jax.data.structs",),
    # Configs are data; presets are built with the override and plan helpers.
    "configs": ("avplan_jax.config_overrides", "avplan_jax.sweeps"),
    "avplan_jax.config_overrides": (),
    "avplan_jax.config_identity": (),
    # The stop exception of interrupted training, which every command turns
    # into one line and exit status 128 + signal (train/interruption.py
    # imports only the standard library).
    "avplan_jax.cli": (
        "avplan_jax.compilation_cache",
        "avplan_jax.config_identity",
        "avplan_jax.train.interruption",
    ),
    # The persistent XLA compilation cache the commands turn on (jax only).
    "avplan_jax.compilation_cache": (),
    "avplan_jax": (),  # the package's __init__
}
# Who may import the side layers, beyond the stack rule.
USERS = {
    "avplan_jax.synthetic": (
        "experiments",
        "avplan_jax.workflows",
        "avplan_jax.plots",  # a synthetic scene's buildings, for its animation
        "benchmarks",
    ),
    # (tests are not checked: they may import anything of the project.)
    "avplan_jax.testing": ("benchmarks",),
    # train/run_config.py resolves saved run configs against configs/base.py.
    "configs": (
        "experiments",
        "avplan_jax.workflows",
        "avplan_jax.train",
        "benchmarks",
    ),
    "avplan_jax.cli": ("experiments", "benchmarks"),
    "avplan_jax.compilation_cache": ("avplan_jax.cli",),
    # Config tools sit below every layer that reads a config.
    "avplan_jax.config_overrides": ("*",),
    "avplan_jax.config_identity": ("*",),
}


# Rooms split into sub-packages: the sibling sub-packages each one may import.
# Every module may import its own sub-package and the room's top-level modules
# (synthetic/counter_random.py); those import no sub-package: they are the
# room's ground floor. What a room imports outside itself is the layer map's.
INSIDE = {
    # Three steps, each on its own, run in this order by train/inputs.py.
    "avplan_jax.pipeline": {
        "sensors": (),  # degrade, masking, the commodity sensor models
        "perturb": (),  # the ego perturbation and its kinematic fit
        "raster": (),  # the bird's-eye-view raster
    },
    # The synthetic world, top first: each room may import the rooms below it.
    "avplan_jax.synthetic": {
        "dataset": ("perception", "simulation", "traffic", "city"),
        "perception": ("simulation", "traffic", "city"),
        "simulation": ("traffic", "city"),
        "traffic": ("city",),
        "city": (),
    },
}


def layer_of(module: str) -> str:
  """'avplan_jax.data.structs' -> 'avplan_jax.data'; 'configs.base' -> 'configs'."""
  parts = module.split(".")
  if parts[0] == "avplan_jax" and len(parts) > 1:
    return "avplan_jax." + parts[1]
  return parts[0]


def may_import(importer: str, module: str) -> bool:
  """Whether a module of layer `importer` may import project module `module`."""
  target = layer_of(module)
  if target == importer:
    return True
  if importer == "benchmarks":
    return target != "tests"
  if target in ("tests", "benchmarks", "experiments"):
    return False
  if target in USERS and ("*" in USERS[target] or importer in USERS[target]):
    return True
  if importer in SIDE:
    return any(
        module == a or module.startswith(a + ".") or target == a
        for a in SIDE[importer]
    )
  if target in SIDE:
    return False
  return STACK.index(target) > STACK.index(importer)


def part_of(module: str) -> str | None:
  """'avplan_jax.synthetic.city.city_map' -> 'city'; None outside a sub-package."""
  room, parts = layer_of(module), module.split(".")
  if room in INSIDE and len(parts) > 2 and parts[2] in INSIDE[room]:
    return parts[2]
  return None


def may_import_inside(importer: str, module: str) -> bool:
  """Whether module `importer` may import `module`, by the map of their room.

  Always True for modules of two different rooms (the layer map decides).
  """
  room = layer_of(importer)
  if room not in INSIDE or layer_of(module) != room:
    return True
  mine, theirs = part_of(importer), part_of(module)
  if theirs is None:  # the room's top-level modules (and its __init__)
    return True
  if mine is None:
    return False
  return theirs == mine or theirs in INSIDE[room][mine]


def _resolve(module: str, name: str, root: pathlib.Path = ROOT) -> str:
  """`from module import name`: the submodule module.name if there is one."""
  path = root.joinpath(*f"{module}.{name}".split("."))
  if path.with_suffix(".py").exists() or (path / "__init__.py").exists():
    return f"{module}.{name}"
  return module


def project_imports(
    path: pathlib.Path, root: pathlib.Path = ROOT, project=PROJECT
):
  """[(line, module)] of the project modules a file imports."""
  found = []
  for node in ast.walk(ast.parse(path.read_text(), str(path))):
    if isinstance(node, ast.Import):
      names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
      names = [_resolve(node.module, a.name, root) for a in node.names]
    else:
      continue
    found += [(node.lineno, n) for n in names if n.split(".")[0] in project]
  return found


def modules(
    root: pathlib.Path = ROOT,
    tops=("avplan_jax", "benchmarks", "configs", "experiments"),
):
  """[(path, dotted module name)] of every checked file."""
  for top in tops:
    for path in sorted((root / top).rglob("*.py")):
      parts = path.relative_to(root).with_suffix("").parts
      yield path, ".".join(p for p in parts if p != "__init__")


def test_every_layer_is_in_the_map():
  known = set(STACK) | set(SIDE) | {"benchmarks"}
  for _, module in modules():
    assert layer_of(module) in known, f"{module}: add its layer to the map"


def test_every_sub_package_is_in_the_map():
  for room, parts in INSIDE.items():
    folder = ROOT.joinpath(*room.split("."))
    found = {p.parent.name for p in folder.glob("*/__init__.py")}
    assert found == set(parts), f"{room}: sub-packages {sorted(found)}"


def test_no_import_runs_upwards():
  wrong = []
  for path, module in modules():
    importer = layer_of(module)
    for line, target in project_imports(path):
      if not may_import(importer, target):
        wrong.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
  assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


def test_no_import_runs_upwards_inside_a_room():
  wrong = []
  for path, module in modules():
    for line, target in project_imports(path):
      if not may_import_inside(module, target):
        wrong.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
  assert not wrong, "imports against the rooms' maps:\n" + "\n".join(wrong)


def import_graph(root: pathlib.Path = ROOT, tops=None) -> dict[str, set[str]]:
  """{module: the checked modules it imports}, top-level and in-function alike.

  An edge goes to the module an import names (`from a.b import c` names a.b.c
  where that is a module, else a.b); importing a.b.c also runs a/b/__init__.py,
  but that is an edge only where an import names a.b itself.
  """
  tops = tops or ("avplan_jax", "benchmarks", "configs", "experiments")
  found = dict(
      (module, project_imports(path, root, tops))
      for path, module in modules(root, tops)
  )
  return {
      module: {t for _, t in imports if t in found and t != module}
      for module, imports in found.items()
  }


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
  """One cycle [a, b, ..., a] through each set of modules that import each other.

  Tarjan's strongly connected components: a component of more than one module
  is a set where each one imports (through the others) every other one.
  """
  index, low, stack, on_stack, components = {}, {}, [], set(), []

  def visit(module):
    index[module] = low[module] = len(index)
    stack.append(module)
    on_stack.add(module)
    for target in sorted(graph[module]):
      if target not in index:
        visit(target)
        low[module] = min(low[module], low[target])
      elif target in on_stack:
        low[module] = min(low[module], index[target])
    if low[module] == index[module]:
      component = set()
      while module not in component:
        member = stack.pop()
        on_stack.discard(member)
        component.add(member)
      if len(component) > 1:
        components.append(component)

  for module in sorted(graph):
    if module not in index:
      visit(module)
  return [_cycle_in(graph, component) for component in components]


def _cycle_in(graph: dict[str, set[str]], component: set[str]) -> list[str]:
  """A shortest cycle through the first module of a component, [start, ..., start]."""
  start = min(component)
  came_from = {}  # module -> the module that imports it on the way from start
  frontier = [start]
  while start not in came_from:
    reached = []
    for module in frontier:
      for target in sorted(graph[module] & component):
        if target not in came_from:
          came_from[target] = module
          reached.append(target)
    frontier = reached
  path = [start]
  while len(path) == 1 or path[-1] != start:
    path.append(came_from[path[-1]])
  return path[::-1]


# Cycles known and not yet broken, each with the reason it stays: none.
ALLOWED_CYCLES: tuple[frozenset[str], ...] = ()


def test_no_import_cycle():
  cycles = [
      " -> ".join(cycle)
      for cycle in import_cycles(import_graph())
      if frozenset(cycle) not in ALLOWED_CYCLES
  ]
  assert not cycles, "modules that import each other:\n" + "\n".join(cycles)


def test_a_cycle_inside_a_package_is_found(tmp_path):
  package = tmp_path / "pkg"
  package.mkdir()
  (package / "__init__.py").write_text("")
  (package / "a.py").write_text("from pkg import b\n")
  (package / "b.py").write_text(
      "def f():\n  from pkg import c  # inside a function\n"
  )
  (package / "c.py").write_text("import pkg.a\n")
  (package / "d.py").write_text("from pkg import a\n")  # into it, not in it
  graph = import_graph(tmp_path, ("pkg",))
  assert graph["pkg.d"] == {"pkg.a"}
  assert import_cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]
  (package / "c.py").write_text("")
  assert import_cycles(import_graph(tmp_path, ("pkg",))) == []


@pytest.mark.parametrize(
    "importer, module, allowed",
    [
        ("avplan_jax.workflows", "avplan_jax.synthetic.dataset.generate", True),
        ("avplan_jax.data", "avplan_jax.synthetic.dataset.generate", False),
        ("avplan_jax.synthetic", "avplan_jax.physics.idm", True),
        ("avplan_jax.evaluation", "avplan_jax.physics.separating_axes", True),
        ("avplan_jax.physics", "avplan_jax.data.structs", False),
        ("avplan_jax.physics", "avplan_jax.synthetic.traffic.vehicles", False),
        ("avplan_jax.evaluation", "avplan_jax.plots.eval_plots", False),
        ("avplan_jax.plots", "avplan_jax.sweeps.results", True),
        ("avplan_jax.plots", "avplan_jax.synthetic.city.city_builder", True),
        ("avplan_jax.plots", "avplan_jax.workflows.evaluate", False),
        ("avplan_jax.sweeps", "avplan_jax.plots.sweep_figures", False),
        ("avplan_jax.sweeps", "avplan_jax.plots.eval_plots", False),
        ("avplan_jax.train", "avplan_jax.evaluation.open_loop", False),
        ("benchmarks", "tests.scene_factory", False),
        ("benchmarks", "avplan_jax.testing.scene_factory", True),
        ("avplan_jax.data", "avplan_jax.testing.scene_factory", False),
        ("avplan_jax.synthetic", "avplan_jax.testing.scene_factory", False),
        ("experiments", "avplan_jax.testing.scene_factory", False),
        ("avplan_jax.testing", "avplan_jax.data.structs", True),
        ("avplan_jax.testing", "avplan_jax.data.loader", False),
        ("benchmarks", "avplan_jax.workflows.provision", True),
        ("configs", "avplan_jax.sweeps.parts", True),
        ("configs", "avplan_jax.workflows.study", False),
    ],
)
def test_the_map_says_what_the_layers_mean(importer, module, allowed):
  assert may_import(importer, module) == allowed


@pytest.mark.parametrize(
    "importer, module, allowed",
    [
        (
            "avplan_jax.synthetic.traffic.vehicles",
            "avplan_jax.synthetic.city.city_map",
            True,
        ),
        (
            "avplan_jax.synthetic.city.city_map",
            "avplan_jax.synthetic.traffic.vehicles",
            False,
        ),
        (
            "avplan_jax.synthetic.perception.perception",
            "avplan_jax.synthetic.simulation.simulator",
            True,
        ),
        (
            "avplan_jax.synthetic.simulation.simulator",
            "avplan_jax.synthetic.dataset.writer",
            False,
        ),
        (
            "avplan_jax.synthetic.traffic.leaders",
            "avplan_jax.synthetic.traffic.network",
            True,
        ),
        (
            "avplan_jax.synthetic.simulation.expert",
            "avplan_jax.synthetic.counter_random",
            True,
        ),
        (
            "avplan_jax.synthetic.counter_random",
            "avplan_jax.synthetic.city.city_map",
            False,
        ),
        (
            "avplan_jax.pipeline.raster.rasterize",
            "avplan_jax.pipeline.raster.raster_params",
            True,
        ),
        (
            "avplan_jax.pipeline.raster.rasterize",
            "avplan_jax.pipeline.sensors.degrade",
            False,
        ),
        (
            "avplan_jax.pipeline.sensors.sensor_timeline",
            "avplan_jax.pipeline.perturb.perturb",
            False,
        ),
        (
            "avplan_jax.pipeline.perturb.perturb",
            "avplan_jax.pipeline.raster.rasterize",
            False,
        ),
        # Across rooms the layer map decides (train may import the pipeline).
        (
            "avplan_jax.train.inputs",
            "avplan_jax.pipeline.sensors.degrade",
            True,
        ),
        (
            "avplan_jax.synthetic.traffic.boxes",
            "avplan_jax.physics.separating_axes",
            True,
        ),
    ],
)
def test_the_rooms_maps_say_what_they_mean(importer, module, allowed):
  assert may_import_inside(importer, module) == allowed


def _private_uses(tree: ast.Module) -> list[str]:
  """`module._name` uses where `module` is an imported avplan_jax module."""
  modules = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
        "avplan_jax"
    ):
      modules.update(a.asname or a.name for a in node.names)
    elif isinstance(node, ast.Import):
      modules.update(
          a.asname for a in node.names if a.name.startswith("avplan_jax")
      )
  return [
      f"{node.value.id}.{node.attr} (line {node.lineno})"
      for node in ast.walk(tree)
      if isinstance(node, ast.Attribute)
      and isinstance(node.value, ast.Name)
      and node.value.id in modules
      and node.attr.startswith("_")
      and not node.attr.startswith("__")
      # NamedTuple methods (`_replace`, `_asdict`) are public API.
      and node.attr not in ("_replace", "_asdict", "_fields", "_make")
  ]


def test_no_private_name_is_used_across_modules():
  found = []
  for package in ("avplan_jax", "benchmarks", "experiments", "configs"):
    for path in sorted((ROOT / package).rglob("*.py")):
      for use in _private_uses(ast.parse(path.read_text())):
        found.append(f"{path.relative_to(ROOT)}: {use}")
  assert not found, "private names used from another module:\n" + "\n".join(
      found
  )


def _doc_table(text: str, heading: str) -> list[list[str]]:
  """Rows (cells, back-quotes stripped) of the first table after `heading`."""
  lines = text[text.index(heading) :].splitlines()
  start = next(i for i, line in enumerate(lines) if line.startswith("|"))
  rows = []
  for line in lines[start + 2 :]:  # past the header and its |---| line
    if not line.startswith("|"):
      break
    rows.append(
        [c.strip().replace("`", "") for c in line.strip("|").split("|")]
    )
  return rows


def _names(cell: str) -> set[str]:
  return set() if cell == "(nothing)" else {n.strip() for n in cell.split(",")}


def test_the_architecture_page_matches_the_layer_map():
  text = (ROOT / "docs" / "architecture.md").read_text()
  stack = _doc_table(text, "| layer | room |")
  assert [row[1] for row in stack] == list(STACK)
  assert [row[0] for row in stack] == [str(i + 1) for i in range(len(STACK))]
  side = {row[0]: row for row in _doc_table(text, "| side room |")}
  assert sorted(side) == sorted(SIDE)
  for room, (_, may, users) in side.items():
    assert _names(may) == set(SIDE[room]), room
    assert _names(users) == set(USERS.get(room, ())), room
  inside = _doc_table(text, "| room | sub-package |")
  assert [(row[0], row[1]) for row in inside] == [
      (room, part) for room, parts in INSIDE.items() for part in parts
  ]
  for room, part, may, _ in inside:
    assert _names(may) == set(INSIDE[room][part]), (room, part)


def test_the_page_check_reads_its_tables():
  page = (
      "## Rooms\n\n| layer | room | holds |\n|---|---|---|\n"
      "| 1 | `a.b` | x |\n| 2 | `c` | y |\n\nafter\n"
      "| side room | may import | may be imported by |\n|---|---|---|\n"
      "| `s` | `a.b`, `c` | (nothing) |\n"
  )
  assert _doc_table(page, "| layer | room |") == [
      ["1", "a.b", "x"],
      ["2", "c", "y"],
  ]
  [row] = _doc_table(page, "| side room |")
  assert (_names(row[1]), _names(row[2])) == ({"a.b", "c"}, set())
