"""``hmrcs bench train``: the wall time of training the shipped checkpoint from scratch (or,
``algo="ppo"``, the shipped PPO supervisor), and its result against the FSA evaluated in the
same run (DDM human).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from typing import Any

from hmrcs_marl.checkpoints import PPO_PAPER_SIM_CONFIG, shipped_checkpoint
from hmrcs_marl.eval.bench.common import GOALS, require_peer
from hmrcs_marl.eval.runner import evaluate

__all__ = ["bench_train", "bench_train_ppo", "run", "SHIPPED_TRAINING", "QUICK_TRAINING"]


#: The training command that regenerates the shipped checkpoint (see hmrcs_marl.checkpoints).
SHIPPED_TRAINING = {"scenario": "paper_sim", "human": "scripted", "num_worlds": 16,
                    "total_steps": 3500, "switch_penalty": 3.0, "intervention_penalty": 0.0,
                    "eval_every": 250, "seed": 2, "stagger_starts": True, "fsa_guidance": 0.8,
                    "safety_depth_penalty": 100.0, "help_penalty": 6.0,
                    "tracking_penalty": 3.0,
                    "dqn": {"double_dqn": True, "learning_rate": 3e-4}}
"""The shipped checkpoint's ``hmrcs train`` command (``hmrcs_marl/checkpoints``); its model is
the final ``checkpoint.pt``."""


#: ``bench train --quick``: the shipped command cut to a few steps, short evaluation episodes.
QUICK_TRAINING = {**SHIPPED_TRAINING, "num_worlds": 2, "total_steps": 20, "max_cycles": 40,
                  "eval_every": 0, "dqn": {**SHIPPED_TRAINING["dqn"], "hidden_dims": (16, 16),
                                           "learning_starts": 8, "batch_size": 8}}
QUICK_EVAL_CYCLES = 200


def bench_train(seeds: tuple[int, ...] = (0, 1, 2), quick: bool = False) -> dict[str, float]:
    """Wall time of training the RLTS from scratch (the shipped checkpoint's command) and
    whether the result meets issue 4's goal against the FSA evaluated in the same run (DDM
    human): at most a quarter of the FSA's switches, no collision, tracking no worse, no more
    interventions. ``quick``: :data:`QUICK_TRAINING`, evaluated on the first 200 steps."""
    # lazy: torch is the [rl] extra
    from hmrcs_marl.agents.dqn import DQNAgents
    from hmrcs_marl.agents.train import TrainConfig, train

    def train_and_load(out: str) -> Any:
        train(TrainConfig.from_dict(QUICK_TRAINING if quick else SHIPPED_TRAINING), out,
              progress=False)
        agents = DQNAgents.load(f"{out}/checkpoint.pt")
        agents.explore = False
        return agents

    return _against_the_fsa(train_and_load, seeds, quick, tracking_goal=True)


def bench_train_ppo(seeds: tuple[int, ...] = (0, 1, 2), quick: bool = False
                    ) -> dict[str, float]:
    """Wall time of training the PPO supervisor from scratch (the shipped
    ``ppo_paper_sim.toml``) and whether the result meets its goal against the FSA evaluated in
    the same run (DDM human): at most a quarter of the FSA's switches, no collision, no more
    interventions. ``quick``: 2 iterations of 2 worlds, evaluated on the first 200 steps."""
    # lazy: torch and rsl_rl are the [rl] extra
    from hmrcs_marl.agents.ppo import PPOConfig, PPOSupervisor, train_ppo

    cfg = PPOConfig.from_toml(shipped_checkpoint(PPO_PAPER_SIM_CONFIG))
    if quick:
        cfg = dataclasses.replace(cfg, num_worlds=2, iterations=2, num_steps_per_env=4,
                                  max_cycles=40)
    return _against_the_fsa(lambda out: PPOSupervisor.load(train_ppo(cfg, out)), seeds, quick,
                            tracking_goal=False)


def _against_the_fsa(train_and_load: Any, seeds: tuple[int, ...], quick: bool,
                     tracking_goal: bool) -> dict[str, float]:
    """Time ``train_and_load(folder) -> supervisor``, then evaluate it and the FSA on the same
    seeds (DDM human; ``quick``: the first 200 steps) and check the goal."""
    episode = {"max_cycles": QUICK_EVAL_CYCLES} if quick else {}
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        supervisor = train_and_load(out)
        wall = time.perf_counter() - t
        ours = evaluate("paper_sim", supervisor, "ddm", list(seeds), **episode)["summary"]
    fsa = evaluate("paper_sim", "fsa", "ddm", list(seeds), **episode)["summary"]
    met = (ours["collisions"] == 0
           and GOALS["train_switches"].met(ours["switches"] / max(fsa["switches"], 1e-12))
           and ours["interventions"] <= fsa["interventions"]
           and (not tracking_goal or ours["mean_tracking_error"] <= fsa["mean_tracking_error"]))
    return {"wall_s": wall, "goal_s": GOALS["train"].bound, "met": float(met),
            "ours_switches": ours["switches"], "fsa_switches": fsa["switches"],
            "ours_tracking": ours["mean_tracking_error"],
            "fsa_tracking": fsa["mean_tracking_error"],
            "ours_interventions": ours["interventions"], "fsa_interventions": fsa["interventions"]}


def run(quick: bool = False, algo: str = "dqn") -> int:
    """``hmrcs bench train [--algo ppo]``: train, evaluate against the FSA, print."""
    require_peer("train", "torch", "rsl_rl", "tensorboard")
    ppo = algo == "ppo"
    seeds = (0,) if quick else (0, 1, 2)
    res = (bench_train_ppo if ppo else bench_train)(seeds=seeds, quick=quick)
    what = ("quick smoke run (200-step episodes)" if quick
            else "ppo_paper_sim.toml" if ppo else "the shipped checkpoint's command")
    if ppo:
        what = f"PPO, {what}"
    ratio = (res["ours_switches"] / res["fsa_switches"] if res["fsa_switches"]
             else float("nan"))
    print(f"training from scratch ({what}): {res['wall_s']:.0f} s "
          f"wall, {res['wall_s'] / GOALS['train'].bound:.2f} of the {GOALS['train'].text}")
    print(f"result vs FSA (same run, DDM human, seeds {','.join(map(str, seeds))}): switches "
          f"{res['ours_switches']:.0f} vs {res['fsa_switches']:.0f} "
          f"(ratio {ratio:.2f}, {GOALS['train_switches'].text}), "
          f"tracking {res['ours_tracking']:.2f} vs {res['fsa_tracking']:.2f} m, "
          f"interventions {res['ours_interventions']:.0f} vs {res['fsa_interventions']:.0f}: "
          f"{'goal met' if res['met'] else 'goal NOT met'}")
    return 0
