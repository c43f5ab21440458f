"""Trained checkpoints shipped with the package.

``rlts_paper_sim.pt`` — the RLTS (three dueling DQNs) for paper_sim, regenerated (bit for bit
on the machine it was made on, ~1 min on 2 cores) by::

    hmrcs train --scenario paper_sim --human scripted --out runs/rlts --steps 3500 \\
        --worlds 16 --seed 2 --switch-penalty 3 --intervention-penalty 0 --double-dqn \\
        --learning-rate 3e-4 --eval-every 250 --stagger-starts --fsa-guidance 0.8 \\
        --safety-depth-penalty 100 --help-penalty 6 --tracking-penalty 3

and taking ``runs/rlts/checkpoint.pt`` (the step-3500 model; ``best.pt``, by the greedy
evaluation's total-count score, is the step-3250 one, which gives robot_1 one HT and robot_2
one). The penalties are training-only reward extensions (evaluation uses eq 24-26); the
depth-graded safety penalty makes squeezing through robot_1's 1.5 m trap gaps cost more than
waiting for the human, the FSA guidance puts the rule supervisor's way around single obstacles
into the replay. On seeds 0-9 with the DDM human: HT per robot (0, 2, 0), 0 collisions,
21 switches, mean tracking error 0.61 (the FSA: 224, 0.62); with the knowledge base robot_1
gets 1 HT and 1 KT, and 2 KT on a second run.

``ppo_paper_sim.pt`` — the PPO supervisor (:mod:`hmrcs_marl.agents.ppo`, rsl_rl's PPO) for
paper_sim, regenerated (bit for bit on the machine it was made on, ~2 min on 2 cores) by::

    hmrcs train --algo ppo --config hmrcs_marl/checkpoints/ppo_paper_sim.toml --out runs/ppo

and taking ``runs/ppo/supervisor.pt``; ``ppo_paper_sim.toml`` holds its settings (one order
per 10 steps, training-only reward extensions). On seeds 0-9 with the DDM human: 32.7
switches (the FSA: 224), 1.2 HT (the FSA: 2), 0 collisions, waiting 12.3 s (20.9 s).
"""

from importlib import resources
from pathlib import Path

__all__ = ["RLTS_PAPER_SIM", "PPO_PAPER_SIM", "PPO_PAPER_SIM_CONFIG", "shipped_checkpoint"]

RLTS_PAPER_SIM = "rlts_paper_sim.pt"
PPO_PAPER_SIM = "ppo_paper_sim.pt"
PPO_PAPER_SIM_CONFIG = "ppo_paper_sim.toml"


def shipped_checkpoint(name: str = RLTS_PAPER_SIM) -> Path:
    """Path of a shipped checkpoint."""
    ref = resources.files("hmrcs_marl.checkpoints") / name
    if not ref.is_file():
        raise FileNotFoundError(f"no shipped checkpoint {name!r}")
    return Path(str(ref))
