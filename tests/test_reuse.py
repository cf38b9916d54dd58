"""The code hash of a pre-training phase's reuse key: every module has a role, the hash covers
what computes a phase, and a pure rename or move keeps every key."""

import shutil
from pathlib import Path

import bosa
from bosa import algos
from bosa.engine import phase_code
from bosa.engine.phase_code import ALGORITHM, COMPUTE, DRIVER, ROLES

FILTER = "bosa.algos.transition_filter"


def _copy(tmp_path) -> Path:
    package = tmp_path / "bosa"
    shutil.copytree(Path(bosa.__file__).parent, package, ignore=shutil.ignore_patterns("policies", "__pycache__"))
    return package


def _keys(package, roles=ROLES, transition=(FILTER,)):
    """(the hash every phase starts from, BOSA's transition phase's)."""
    return phase_code.code_hash(package, (), roles), phase_code.code_hash(package, transition, roles)


def test_every_module_has_a_role():
    found = set(phase_code.modules(Path(bosa.__file__).parent))
    assert not found - set(ROLES), f"modules without a role in bosa.engine.phase_code.ROLES: {sorted(found - set(ROLES))}"
    assert not set(ROLES) - found, f"roles of modules that no longer exist: {sorted(set(ROLES) - found)}"
    assert set(ROLES.values()) == {COMPUTE, ALGORITHM, DRIVER}


def test_the_phase_modules_are_the_algorithm_code_a_phase_runs():
    behavior, transition = algos.get("bosa").pretrain(algos.get("bosa").Config())
    assert phase_code.phase_modules(behavior) == () and phase_code.phase_modules(transition) == (FILTER,)
    mabe_prior = algos.get("mabe").pretrain(algos.get("mabe").Config())[1]
    assert phase_code.phase_modules(mabe_prior) == ("bosa.algos.dynamics", "bosa.algos.mabe", "bosa.algos.model_based", "bosa.algos.sac_core")  # and what mabe imports


def test_the_code_hash_covers_what_computes_a_phase(tmp_path):
    package = _copy(tmp_path)
    edit = lambda rel: (package / rel).write_text((package / rel).read_text() + "\nEDITED = 1\n")  # a code change
    before = _keys(package)
    for rel in ("cli.py", "results/reports.py", "results/ledger.py", "engine/plan.py", "zoo/collect.py", "a1.py", "algos/iql.py"):  # drivers, the A1 env, other algorithms
        edit(rel)
    assert _keys(package) == before
    source = (package / "algos/transition_filter.py").read_text()  # documentation of the hashed code
    (package / "algos/transition_filter.py").write_text(source.replace('"""', '"""Reworded. ', 1).replace("\nimport ", "\n# a comment\n\nimport ", 1))
    edit("algos/bosa.py")  # BOSA's losses and defaults: outside its ensemble's key
    assert _keys(package) == before
    edit("algos/transition_filter.py")  # BOSA's filter changes its transition phase, not the behavior CVAE
    after_bosa = _keys(package)
    assert after_bosa[0] == before[0] and after_bosa[1] != before[1]
    edit("nets.py")  # shared code changes both
    after_nets = _keys(package)
    assert after_nets[0] != after_bosa[0] and after_nets[1] != after_bosa[1]
    (package / "new_module.py").write_text("X = 1\n")  # a module without a role is hashed
    assert _keys(package)[0] != after_nets[0]


def test_a_pure_rename_or_move_keeps_every_key(tmp_path):
    """BOSA's filter moved into a package of its own and `nets` renamed: the importers change
    only their import lines, the roles follow the modules, and no key changes."""
    package = _copy(tmp_path)
    before = _keys(package)
    (package / "algos" / "filters").mkdir()
    (package / "algos" / "filters" / "__init__.py").write_text('"""Filters of source rows."""\n')
    (package / "algos/transition_filter.py").rename(package / "algos" / "filters" / "transition.py")
    (package / "nets.py").rename(package / "networks.py")
    for path in package.rglob("*.py"):
        text = path.read_text()
        text = text.replace("from bosa.algos.transition_filter import", "from bosa.algos.filters.transition import")
        text = text.replace("from bosa import nets\n", "from bosa import networks as nets\n")
        path.write_text(text)
    moved = "bosa.algos.filters.transition"
    roles = {**{k: v for k, v in ROLES.items() if k not in (FILTER, "bosa.nets")}, moved: ALGORITHM, "bosa.algos.filters": ALGORITHM, "bosa.networks": COMPUTE}
    assert set(phase_code.modules(package)) == set(roles)
    assert _keys(package, roles, (moved,)) == before
