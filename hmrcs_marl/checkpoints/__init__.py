"""Trained checkpoints shipped with the package.

``rlts_paper_sim.pt`` — the RLTS (three dueling DQNs) for paper_sim, regenerated (bit for bit
on the machine it was made on, ~1 min on 2 cores) by::

    hmrcs train --scenario paper_sim --human scripted --out runs/rlts --steps 5000 \\
        --worlds 16 --switch-penalty 3 --intervention-penalty 2000 --double-dqn \\
        --learning-rate 3e-4 --eval-every 2500 --seed 2

and taking ``runs/rlts/best.pt`` (the greedy evaluation's best; here the step-5000 model).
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
