"""The layers of ``.importlinter`` cover the whole package: every core module is named in the
core contract (a new module outside the layers is checked too), and no module imports another
module's private names. ``make layers`` runs import-linter itself. In tests/, no test module
imports another (what they share is in tests/helpers/)."""

import ast
import configparser

from helpers import ROOT

LAYERS = ("cli", "eval", "agents", "envs", "human_models")
FOLDERS = {"agents": "agents", "envs": "envs", "human_models": "human_models", "eval": "eval"}


def _contracts() -> configparser.ConfigParser:
    config = configparser.ConfigParser()
    config.read(ROOT / ".importlinter", encoding="utf-8")
    return config


def test_the_layers_contract_names_the_layers_in_order():
    layers = _contracts()["importlinter:contract:layers"]["layers"].split()
    assert tuple(layers) == LAYERS


def test_every_core_module_is_in_the_core_contract():
    listed = set(_contracts()["importlinter:contract:core"]["source_modules"].split())
    core = set()
    for p in (ROOT / "hmrcs_marl").iterdir():
        name = p.stem if p.suffix == ".py" else p.name
        if name in LAYERS or name.startswith("__") or not (
                p.suffix == ".py" or (p / "__init__.py").exists()):
            continue
        core.add(f"hmrcs_marl.{name}")
    assert core == listed, f"not listed: {sorted(core - listed)}; gone: {sorted(listed - core)}"


def _modules():
    for folder in ("hmrcs_marl", *FOLDERS.values()):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_no_module_imports_another_modules_private_names():
    found = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: "
                                     f"from {node.module} import {alias.name}")
    assert not found, "\n".join(found)


def test_no_test_module_imports_another_test_module():
    """What test files share lives in tests/helpers/ and tests/conftest.py: a test module is
    never imported by another (nor by a helper)."""
    found = []
    tests = ROOT / "tests"
    for path in sorted([*tests.rglob("test_*.py"), *(tests / "helpers").rglob("*.py")]):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                if any(part.startswith("test_") for part in name.split(".")):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: imports {name}")
    assert not found, "\n".join(found)
