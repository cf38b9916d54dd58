"""The code a pre-training phase computes with, hashed into its reuse key (`bosa.engine.reuse`).

Every module of bosa has a role (`ROLES`; a test fails while a module has none):

    compute    on every phase's compute path: hashed into every key
    algorithm  hashed into a phase's key only where it defines the phase's functions
               (`phase_modules`): editing IQL, or BOSA's losses, keeps BOSA's published ensembles
    driver     cannot change a phase's result once the data's sha256 is fixed: the command line,
               run drivers, results, sweeps, benchmarks, rendering, progress, rates, locks,
               evaluation in the env, and the zoo and data files (they only make the rows the
               data hash covers)

A module's code is its syntax tree without docstrings and without its imports of bosa modules
(the tree leaves out comments and layout already). The hash covers the sorted hashes of those
codes, never a module's name or path, so moving or renaming a module whose code is unchanged
keeps every key (its role moves with it in `ROLES`).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import inspect
import sys
from pathlib import Path
from types import ModuleType

import bosa
from bosa.algos.api import Phase

COMPUTE, ALGORITHM, DRIVER = "compute", "algorithm", "driver"
_ALGORITHMS = ("bc", "bcq", "bosa", "cql", "dara", "dynamics", "finetune", "iql", "mabe", "model_based", "mopo", "sac_core", "spot", "td3bc", "transition_filter")  # fmt: skip
_DRIVERS = (
    "a1", "bench", "cli", "demo", "errors", "evaluate", "files", "filter_audit", "plotting", "progress", "rates", "render", "runlock", "schema",
    "sweep", "train",
    "data", "data.augment", "data.formats", "data.oracle", "data.validate", "engine.plan",
    "results", "results.figures", "results.ledger", "results.readme", "results.reports", "results.runs", "results.stats", "results.suites", "results.tables",
    "zoo", "zoo.collect", "zoo.provenance", "zoo.reference", "zoo.sac", "zoo.vecenv",
)  # fmt: skip
_COMPUTE = (
    "atomic", "checkpoint", "envs", "nets", "paths", "algos.api", "algos.common", "data.dataset", "data.mix",
    "engine", "engine.chunk", "engine.config", "engine.fields", "engine.loop", "engine.phase_code", "engine.restore", "engine.reuse", "engine.rundir", "engine.tiers",
)  # fmt: skip
ROLES = {
    "bosa": COMPUTE,
    **{f"bosa.{m}": COMPUTE for m in _COMPUTE},
    "bosa.algos": ALGORITHM,  # the registry
    **{f"bosa.algos.{m}": ALGORITHM for m in _ALGORITHMS},
    **{f"bosa.{m}": DRIVER for m in _DRIVERS},
}


def modules(package: Path) -> dict[str, Path]:
    """Module name -> file of every module of `package` (a folder named like the package)."""
    found = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _is_bosa_import(node: ast.AST) -> bool:
    if isinstance(node, ast.ImportFrom):
        return node.level > 0 or (node.module or "").split(".")[0] == "bosa"
    return isinstance(node, ast.Import) and all(a.name.split(".")[0] == "bosa" for a in node.names)


def _code(path: Path) -> bytes:
    """A module's syntax tree without docstrings and imports of bosa modules: editing
    documentation, or where the modules it imports live, keeps published phases valid."""
    tree = ast.parse(path.read_bytes())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body and _is_docstring(body[0]):
            body = body[1:]
        node.body = [n for n in body if not _is_bosa_import(n)]
    return ast.dump(tree).encode()


def _is_docstring(node: ast.AST) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def code_hash(package: Path, algorithms: tuple[str, ...] = (), roles: dict[str, str] = ROLES) -> str:
    """sha256 of the code of `package`'s compute modules and of the algorithm modules named in
    `algorithms`; a module `roles` does not name counts as compute."""
    codes = sorted(
        hashlib.sha256(_code(path)).hexdigest()
        for name, path in modules(package).items()
        if roles.get(name, COMPUTE) == COMPUTE or (roles[name] == ALGORITHM and name in algorithms)
    )
    return hashlib.sha256("\n".join(codes).encode()).hexdigest()


@functools.cache
def installed_hash(algorithms: tuple[str, ...] = ()) -> str:
    """`code_hash` of the bosa this process runs."""
    return code_hash(Path(bosa.__file__).parent, algorithms)


def _module_of(f) -> str:
    """The module defining callable `f`: a function's, a bound method's, or a callable object's
    class's. (A closure's captured callables are not followed: reusable phases are built from
    module-level code and dataclasses, `common.cvae_phase` and `dynamics`, never closures.)"""
    f = getattr(f, "__func__", f)
    return f.__module__ if inspect.isfunction(f) else type(f).__module__


def phase_modules(phase: Phase, roles: dict[str, str] = ROLES) -> tuple[str, ...]:
    """The algorithm modules that define `phase`'s functions, with the algorithm modules those
    reference (`from bosa.algos import mopo`), transitively."""
    todo = [_module_of(f) for f in (phase.init, phase.update, phase.finish) if f is not None]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or roles.get(name) != ALGORITHM or name not in sys.modules:
            continue
        seen.add(name)
        for value in vars(sys.modules[name]).values():
            todo.append(value.__name__ if isinstance(value, ModuleType) else getattr(value, "__module__", None) or "")
    return tuple(sorted(seen))
