"""Trained checkpoints shipped with the package, and the one command that makes each.

:data:`REGENERATE` maps each shipped file to the ``hmrcs`` command that regenerates it (its
documented command: docs/reproduction.md and docs/trainers.md quote these strings, checked by
``tests/test_docs.py``) and the file of the run folder it is, tensor for tensor
(``tests/agents/test_regenerate_checkpoints.py`` runs each command and compares with
``torch.equal``; bit for bit on the machine that made them, a few minutes on 2 cores).

``rlts_paper_sim.pt`` — the RLTS (three dueling DQNs) for paper_sim: the step-3500 model of
its run (``checkpoint.pt``; ``best.pt`` is the greedy evaluation's pick). The penalties are
training-only reward extensions (evaluation uses eq 24-26); the depth-graded safety penalty
makes squeezing through robot_1's 1.5 m trap gaps cost more than waiting for the human, the
FSA guidance puts the rule supervisor's way around single obstacles into the replay.

``ppo_paper_sim.pt`` — the PPO supervisor (:mod:`hmrcs_marl.agents.ppo`, rsl_rl's PPO) for
paper_sim, its run's ``supervisor.pt``; ``ppo_paper_sim.toml`` holds its settings (one order
per 10 steps, training-only reward extensions).

``ppo_any_scene.pt`` — a PPO supervisor for any scene: trained on a generated scene
(``lanes_training.toml``, 12 robots in lanes with traps; its header gives the command that
writes it) in the fixed-size ``nearest`` observation layout, which the file records, so it runs
on paper_sim, paper_experiment and fleet_100 alike (the runners build its env in that
layout); ``ppo_any_scene.toml`` holds its settings. ``--supervisor ppo_any``.

What each gives on paper_sim is docs/reproduction.md's Table 2 (``hmrcs reproduce``).
"""

from importlib import resources
from pathlib import Path

__all__ = ["RLTS_PAPER_SIM", "PPO_PAPER_SIM", "PPO_PAPER_SIM_CONFIG", "PPO_ANY_SCENE",
           "PPO_ANY_SCENE_CONFIG", "REGENERATE", "shipped_checkpoint"]

RLTS_PAPER_SIM = "rlts_paper_sim.pt"
PPO_PAPER_SIM = "ppo_paper_sim.pt"
PPO_PAPER_SIM_CONFIG = "ppo_paper_sim.toml"
PPO_ANY_SCENE = "ppo_any_scene.pt"
PPO_ANY_SCENE_CONFIG = "ppo_any_scene.toml"

#: Each shipped checkpoint → (the command that regenerates it, run from the repository root;
#: the file of its run folder that is the checkpoint).
REGENERATE: dict[str, tuple[str, str]] = {
    RLTS_PAPER_SIM: (
        "hmrcs train --scenario paper_sim --human scripted --out runs/rlts --steps 3500 "
        "--worlds 16 --seed 2 --switch-penalty 3 --intervention-penalty 0 --double-dqn "
        "--learning-rate 3e-4 --eval-every 250 --stagger-starts --fsa-guidance 0.8 "
        "--safety-depth-penalty 100 --help-penalty 6 --tracking-penalty 3",
        "runs/rlts/checkpoint.pt"),
    PPO_PAPER_SIM: (
        "hmrcs train --algo ppo --config hmrcs_marl/checkpoints/ppo_paper_sim.toml "
        "--out runs/ppo",
        "runs/ppo/supervisor.pt"),
    PPO_ANY_SCENE: (
        "hmrcs train --algo ppo --config hmrcs_marl/checkpoints/ppo_any_scene.toml "
        "--out runs/ppo_any_scene",
        "runs/ppo_any_scene/supervisor.pt"),
}


def shipped_checkpoint(name: str = RLTS_PAPER_SIM) -> Path:
    """Path of a shipped checkpoint."""
    ref = resources.files("hmrcs_marl.checkpoints") / name
    if not ref.is_file():
        raise FileNotFoundError(f"no shipped checkpoint {name!r}")
    return Path(str(ref))
