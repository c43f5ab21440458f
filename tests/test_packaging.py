"""The wheel holds every subpackage and the scenario data (package_dir mapping)."""

import subprocess
import sys
import zipfile

import pytest


@pytest.mark.slow
def test_wheel_contains_subpackages_and_data(tmp_path):
    root = __file__.rsplit("/tests/", 1)[0]
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path), root], check=True)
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
    # no generic top-level names leak into site-packages
    tops = {n.split("/", 1)[0] for n in names}
    assert not tops & {"envs", "agents", "eval", "human_models", "tests"}
