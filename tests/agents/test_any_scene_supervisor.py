"""A learned supervisor for any scene: the shipped any-scene PPO (``--supervisor ppo_any``),
trained on a generated scene in the fixed-size ``nearest`` layout, runs on paper_sim,
paper_experiment and fleet_100 alike; the runners build its env in the layout its file
records, and a file from before that record runs in the scenario's own layout."""

from __future__ import annotations

import json

import pytest
from helpers.cli import run

from hmrcs_marl.agents.registry import make_supervisor, scenario_for
from hmrcs_marl.config import load_scenario
from hmrcs_marl.eval.runner import evaluate

torch = pytest.importorskip("torch")


def test_the_any_scene_supervisor_carries_its_layout_and_the_runner_uses_it():
    paper = load_scenario("paper_sim")
    sup = make_supervisor("ppo_any", paper)
    assert sup.observation == {"layout": "nearest", "nearest_obstacles": 8, "nearest_robots": 4}
    own = scenario_for(sup, paper)
    assert own.observation.layout == "nearest" and paper.observation.layout == "paper"
    assert own.robots == paper.robots and own.obstacles == paper.obstacles  # only the layout
    fleet = load_scenario("fleet_100")
    assert scenario_for(sup, fleet) is fleet  # (already in its layout)
    # the per-step env the runner builds for it: the nearest layout's observation size
    result = evaluate("paper_sim", sup, seeds=[0], max_cycles=50)
    assert result["supervisor"] == "PPOSupervisor"


def test_a_supervisor_file_without_the_record_runs_in_the_scenario_s_layout(tmp_path):
    from hmrcs_marl.checkpoints import shipped_checkpoint

    state = torch.load(shipped_checkpoint("ppo_paper_sim.pt"), map_location="cpu",
                       weights_only=True)
    assert state["observation"]["layout"] == "paper"
    del state["observation"]  # as files written before it was recorded
    old = tmp_path / "old.pt"
    torch.save(state, old)
    sup = make_supervisor(f"ppo:{old}", load_scenario("paper_sim"))
    assert sup.observation is None
    a = evaluate("paper_sim", f"ppo:{old}", seeds=[0], max_cycles=200)
    b = evaluate("paper_sim", "ppo", seeds=[0], max_cycles=200)
    assert a["episodes"] == b["episodes"]
    with pytest.raises(ValueError, match="the supervisor was made for 21"):
        make_supervisor("ppo", load_scenario("fleet_100"))  # the paper layout: 3 robots' size


@pytest.mark.slow
def test_the_any_scene_supervisor_beats_the_fsa_on_every_shipped_scene():
    """docs/reproduction.md's table of the any-scene PPO: on paper_sim and paper_experiment
    (seeds 0-2) and fleet_100 (seed 0), no collision, fewer switches and no more
    interventions than the FSA."""
    for scenario, seeds in (("paper_sim", [0, 1, 2]), ("paper_experiment", [0, 1, 2]),
                            ("fleet_100", [0])):
        fsa = evaluate(scenario, "fsa", seeds=seeds)["summary"]
        ppo = evaluate(scenario, "ppo_any", seeds=seeds)["summary"]
        assert ppo["collisions"] == 0, scenario
        assert ppo["switches"] < fsa["switches"] / 3, (scenario, ppo, fsa)
        assert ppo["interventions"] <= fsa["interventions"], (scenario, ppo, fsa)


def test_hmrcs_eval_runs_the_any_scene_supervisor_on_the_fleet():
    code, out, err = run("eval", "--scenario", "fleet_100", "--supervisor", "ppo_any",
                         "--seeds", "0", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["supervisor"] == "ppo_any" and len(result["episodes"][0]["robots"]) == 100
