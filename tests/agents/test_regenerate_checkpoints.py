"""Every shipped checkpoint is what its documented command makes, tensor for tensor.

The commands are :data:`hmrcs_marl.checkpoints.REGENERATE` (README.md and docs/trainers.md
quote them: tests/test_docs.py). Each runs here as typed, from the repository root, with only
its run folder moved under ``tmp_path``; every tensor and every plain field of the shipped file
must equal the run's (``torch.equal``), but the package version that wrote it.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from helpers import ROOT
from helpers.cli import run

from hmrcs_marl.checkpoints import REGENERATE, RLTS_PAPER_SIM, shipped_checkpoint

torch = pytest.importorskip("torch")

README = (ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")


def _regenerate(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run ``name``'s documented command with its run folder under ``tmp_path``; the path of
    the checkpoint it made."""
    command, made = REGENERATE[name]
    argv = shlex.split(command)
    assert argv[0] == "hmrcs" and argv.count("--out") == 1
    out = argv.index("--out") + 1
    run_folder = Path(argv[out])
    assert Path(made).parent == run_folder, (command, made)
    argv[out] = str(tmp_path / run_folder)
    monkeypatch.chdir(ROOT)  # the command's relative paths (a --config) are the repository's
    code, _, err = run(*argv[1:])
    assert code == 0, err
    return tmp_path / made


def _assert_same(shipped: object, made: object, where: str) -> None:
    if isinstance(shipped, torch.Tensor):
        assert isinstance(made, torch.Tensor), where
        assert shipped.dtype == made.dtype and shipped.shape == made.shape, where
        assert torch.equal(shipped, made), f"{where}: the tensor differs"
    elif isinstance(shipped, dict):
        assert isinstance(made, dict) and set(shipped) == set(made), where
        for key in shipped:
            if key != "package_version":
                _assert_same(shipped[key], made[key], f"{where}.{key}")
    elif isinstance(shipped, (list, tuple)):
        assert type(made) is type(shipped) and len(made) == len(shipped), where
        for n, (a, b) in enumerate(zip(shipped, made)):
            _assert_same(a, b, f"{where}[{n}]")
    else:
        assert shipped == made, f"{where}: {shipped!r} != {made!r}"


def _tensors(state: object) -> int:
    if isinstance(state, torch.Tensor):
        return 1
    if isinstance(state, dict):
        return sum(_tensors(v) for v in state.values())
    if isinstance(state, (list, tuple)):
        return sum(_tensors(v) for v in state)
    return 0


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(REGENERATE))
def test_the_shipped_checkpoint_is_what_its_documented_command_makes(name, tmp_path,
                                                                     monkeypatch):
    made = _regenerate(name, tmp_path, monkeypatch)
    shipped = torch.load(shipped_checkpoint(name), map_location="cpu", weights_only=True)
    again = torch.load(made, map_location="cpu", weights_only=True)
    assert _tensors(shipped) >= 10  # (weights, not an empty table)
    _assert_same(shipped, again, name)
    if name == RLTS_PAPER_SIM:
        # the README says what this run's TD loss (Fig. 12) does: the run's own numbers
        from hmrcs_marl.eval.figures.loss import read_td_loss, td_loss_summary

        summary = td_loss_summary(read_td_loss(made.parent / "td_loss.csv"))
        assert summary in " ".join(README.split()), summary
        # the README's word on best.pt: the snapshot the run's greedy evaluations picked
        import re

        said = re.search(r"`best\.pt`, chosen by the greedy evaluation's score.*?is step "
                         r"([\d ]+)'s", " ".join(README.split()))
        best = torch.load(made.parent / "best.pt", map_location="cpu", weights_only=True)
        assert said and int(said.group(1).replace(" ", "")) == best["env_steps"]
        # `hmrcs bench train` times the same training (its own copy of the settings)
        import dataclasses
        import json

        from hmrcs_marl.agents.train import TrainConfig
        from hmrcs_marl.eval.bench.train import SHIPPED_TRAINING

        bench = TrainConfig.from_dict(SHIPPED_TRAINING)
        config = json.loads((made.parent / "train_config.json").read_text())
        assert config == json.loads(json.dumps({**dataclasses.asdict(bench),
                                                "dqn": bench.dqn.to_dict()}))
