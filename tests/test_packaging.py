"""The wheel holds every subpackage and the scenario data (package_dir mapping)."""

import subprocess
import sys
import zipfile

import pytest


@pytest.mark.slow
def test_wheel_contains_subpackages_and_data(tmp_path):
    import shutil

    root = __file__.rsplit("/tests/", 1)[0]
    # from a copy without build/: setuptools would put a stale build/lib's files in the wheel
    src = tmp_path / "src"
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "runs", "__pycache__", "*.egg-info", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path), str(src)], check=True)
    (wheel,) = tmp_path.glob("hmrcs_marl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for module in ("hmrcs_marl/__init__.py", "hmrcs_marl/world.py", "hmrcs_marl/nsbc.py",
                   "hmrcs_marl/agents/fsa.py", "hmrcs_marl/envs/hmrcs_v0.py",
                   "hmrcs_marl/human_models/scripted.py", "hmrcs_marl/eval/runner.py",
                   "hmrcs_marl/scenarios/paper_sim.toml",
                   "hmrcs_marl/scenarios/paper_experiment.toml",
                   "hmrcs_marl/agents/dqn.py", "hmrcs_marl/envs/vector.py",
                   "hmrcs_marl/checkpoints/rlts_paper_sim.pt"):
        assert module in names, module
    # every package of the tree is in the wheel (setup.cfg lists them one by one)
    from pathlib import Path

    for folder, prefix in (("hmrcs_marl", "hmrcs_marl"), ("agents", "hmrcs_marl/agents"),
                           ("envs", "hmrcs_marl/envs"), ("eval", "hmrcs_marl/eval"),
                           ("human_models", "hmrcs_marl/human_models")):
        for init in (Path(root) / folder).rglob("__init__.py"):
            inside = init.relative_to(Path(root) / folder).as_posix()
            assert f"{prefix}/{inside}" in names, f"{prefix}/{inside}: not in the wheel"
    # no generic top-level names leak into site-packages
    tops = {n.split("/", 1)[0] for n in names}
    assert not tops & {"envs", "agents", "eval", "human_models", "tests"}


def _setup_cfg():
    import configparser
    from pathlib import Path

    cfg = configparser.ConfigParser()
    cfg.read(Path(__file__).parents[1] / "setup.cfg")
    return cfg


def _requirements(text, extras=None):
    """Name → requirement; ``hmrcs-marl[X]`` (a self-reference) expands to extra X's."""
    from packaging.requirements import Requirement

    out = {}
    for r in map(Requirement, filter(None, text.splitlines())):
        if r.name == "hmrcs-marl":
            for extra in r.extras:
                out.update(_requirements(extras[extra], extras))
        else:
            out[r.name.lower()] = r
    return out


def test_core_install_leaves_learning_to_the_rl_extra():
    cfg = _setup_cfg()
    core = _requirements(cfg["options"]["install_requires"])
    assert set(core) >= {"numpy", "numba", "gymnasium", "pettingzoo", "filterpy", "matplotlib",
                         "tqdm"}
    rl = {"torch", "rsl-rl-lib", "tensorboard"}
    assert not rl & set(core)
    extras = cfg["options.extras_require"]
    assert set(_requirements(extras["rl"], extras)) == rl
    assert rl <= set(_requirements(extras["all"], extras))
    assert rl <= set(_requirements(extras["dev"], extras))  # make test installs everything


def test_dev_extra_ranges_the_peers_to_the_tested_major_versions():
    """A new major version of a benchmark peer cannot break `make test` unseen; the installed
    (tested) versions are inside the ranges."""
    from importlib.metadata import version

    extras = _setup_cfg()["options.extras_require"]
    dev = _requirements(extras["dev"], extras)
    for name in ("mpe2", "vmas", "pettingzoo", "supersuit"):
        spec = dev[name].specifier
        assert any(s.operator in ("<", "~=", "==") for s in spec), (name, str(spec))
        assert spec.contains(version(name)), (name, str(spec), version(name))
