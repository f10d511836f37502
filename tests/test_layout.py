"""The shape of the package: data flows one way, private names stay in their module, the stage
products are frozen."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from ofdpath.plan.products import Analysis, Plan, Program

PKG = Path(__file__).resolve().parents[1] / "src" / "ofdpath"
STAGES = ("surface", "field", "paths", "machine", "check")
# The package's own private modules, shared by the stages on purpose: the numba loader and the
# array aliases.
SHARED_PRIVATE = ("_jit", "_types")
APPLICATION = ("ofdpath.cli", "ofdpath.commands", "ofdpath.report", "ofdpath.batch",
               "ofdpath.progress")


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        yield ".".join(("ofdpath", *rel.parts)).removesuffix(".__init__"), path


def _imports(path: Path):
    """(imported module, names) of every import in the file, at any depth."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _under(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_the_layout_reads_as_the_pipeline():
    have = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert set(STAGES) | {"plan", "commands", "report"} <= have


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_never_reaches_into_the_planner_or_the_application(stage):
    # The planner is the only place where stages meet: no stage calls it (a track generator
    # never builds a program), and none reaches into the CLI, the commands or the report.
    bad = []
    for name, path in _modules():
        if not _under(name, [f"ofdpath.{stage}"]):
            continue
        for mod, _ in _imports(path):
            if _under(mod, ("ofdpath.plan", *APPLICATION)):
                bad.append(f"{name} imports {mod}")
    assert not bad, bad


def test_no_private_name_is_imported_from_another_module():
    root = PKG.parents[1]
    scripts = [(str(p.relative_to(root)), p)
               for d in ("tests", "bench") for p in (root / d).rglob("*.py")]
    bad = []
    for name, path in [*_modules(), *scripts]:
        for mod, names in _imports(path):
            if not mod.startswith("ofdpath") or mod == name:
                continue
            bad += [f"{name}: from {mod} import {n}" for n in names
                    if n.startswith("_") and not n.startswith("__") and n not in SHARED_PRIVATE]
    assert not bad, bad


def test_the_surface_is_read_before_anything_is_planned_on_it():
    # surface/ comes first: it needs nothing of the later stages.
    later = ("ofdpath.field", "ofdpath.paths", "ofdpath.machine", "ofdpath.check")
    bad = [f"{name} imports {mod}" for name, path in _modules()
           if _under(name, ["ofdpath.surface"])
           for mod, _ in _imports(path) if _under(mod, later)]
    assert not bad, bad


@pytest.mark.parametrize("product", [Analysis, Program, Plan])
def test_stage_products_are_frozen(product):
    assert dataclasses.is_dataclass(product) and product.__dataclass_params__.frozen
    field = dataclasses.fields(product)[0].name
    obj = object.__new__(product)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, field, None)
