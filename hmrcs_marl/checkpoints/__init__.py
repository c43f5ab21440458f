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
"""

from importlib import resources
from pathlib import Path

__all__ = ["RLTS_PAPER_SIM", "shipped_checkpoint"]

RLTS_PAPER_SIM = "rlts_paper_sim.pt"


def shipped_checkpoint(name: str = RLTS_PAPER_SIM) -> Path:
    """Path of a shipped checkpoint."""
    ref = resources.files("hmrcs_marl.checkpoints") / name
    if not ref.is_file():
        raise FileNotFoundError(f"no shipped checkpoint {name!r}")
    return Path(str(ref))
