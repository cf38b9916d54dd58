"""No import runs back up the layers of the package.

Each top-level module or package of `bosa` sits on a floor; it may import only from lower floors.
Lazy imports inside functions count too.
"""

import ast
from pathlib import Path

import bosa

FLOORS = [
    {"errors", "paths"},
    {"files"},  # why a path is not a file, staging names that carry their writer's pid
    {"atomic"},
    {"checkpoint", "runlock", "nets", "a1", "progress", "plotting", "schema"},
    {"rates"},
    {"envs"},  # base envs (a1 among them) and dynamics shifts
    {"evaluate"},
    {"data"},  # Dataset, formats, validation, D_mix's assembly
    {"algos"},  # the contract, shared cores, dynamics models, one file per algorithm
    {"zoo"},  # zoo names, SAC behavior policies, collection
    {"engine"},  # the training loop, run folders, plans, and the reuse of finished phases
    {"results", "filter_audit"},  # the ledger, statistics, tables, figures, reports, the README block
    {"train", "render"},
    {"sweep", "bench"},
    {"demo"},  # prints the results ledger's numbers beside its own
    {"cli"},
]
FLOOR = {unit: i for i, units in enumerate(FLOORS) for unit in units}


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "bosa":
            if node.module == "bosa":
                yield from (a.name for a in node.names)
            else:
                yield node.module.split(".")[1]
        elif isinstance(node, ast.Import):
            yield from (a.name.split(".")[1] for a in node.names if a.name.startswith("bosa."))


def test_every_import_points_down():
    root = Path(bosa.__file__).parent
    up = []
    for path in sorted(root.rglob("*.py")):
        unit = path.relative_to(root).parts[0].removesuffix(".py")
        if unit == "__init__":
            continue
        assert unit in FLOOR, f"{unit} has no floor in FLOORS"
        for target in _imports(path):
            if target == "__version__" or target == unit:
                continue
            assert target in FLOOR, f"{path.relative_to(root)} imports bosa.{target}, which has no floor"
            if FLOOR[target] >= FLOOR[unit]:
                up.append(f"{path.relative_to(root)} -> bosa.{target}")
    assert not up, "imports that run up or sideways:\n" + "\n".join(up)
