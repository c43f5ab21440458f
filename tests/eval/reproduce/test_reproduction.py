"""The paper's FSA result on fixed seeds: robot_1 (the paper's robot 2) needs the human at both
traps, the knowledge base is never used, nobody collides."""

import pytest
from helpers import ROOT

from hmrcs_marl.eval.runner import evaluate


@pytest.fixture(scope="module")
def sim_result():
    return evaluate("paper_sim", "fsa", "scripted", range(10))


def test_fsa_paper_sim_robot_1_needs_exactly_two_interventions(sim_result):
    for ep in sim_result["episodes"]:
        r1 = ep["robots"]["robot_1"]
        assert r1["interventions"] == 2, ep["seed"]
        assert r1["reloads"] == 0
        assert len(ep["waits"]["robot_1"]) == 2
        assert all(w > 0 for w in ep["waits"]["robot_1"])
        assert ep["total"]["collisions"] == 0
        # the other robots pass their single obstacles without help, as in the paper
        assert ep["robots"]["robot_0"]["interventions"] == 0
        assert ep["robots"]["robot_2"]["interventions"] == 0
        assert ep["total"]["min_obstacle_distance"] > 0.5


def test_fsa_chatters(sim_result):
    # no hysteresis: the FSA switches far more often than the paper's RLTS (4 switches)
    assert sim_result["summary"]["switches"] > 28


@pytest.mark.slow
def test_fsa_paper_experiment_robot_1_needs_exactly_two_interventions():
    res = evaluate("paper_experiment", "fsa", "scripted", range(5))
    for ep in res["episodes"]:
        assert ep["robots"]["robot_1"]["interventions"] == 2, ep["seed"]
        assert ep["robots"]["robot_1"]["reloads"] == 0
        assert ep["total"]["collisions"] == 0


@pytest.mark.slow
def test_shipped_rlts_checkpoint_beats_the_fsa_on_three_seeds():
    """Issue 4's result: far fewer switches (≤ ¼), no collision, tracking no worse, the same or
    fewer human interventions — same DDM human for both supervisors."""
    seeds = [0, 1, 2]
    fsa = evaluate("paper_sim", "fsa", "ddm", seeds)
    rlts = evaluate("paper_sim", "rlts", "ddm", seeds)
    for f, r in zip(fsa["episodes"], rlts["episodes"]):
        assert r["total"]["collisions"] == 0
        assert r["total"]["switches"] <= f["total"]["switches"] / 4
        assert r["total"]["mean_tracking_error"] <= f["total"]["mean_tracking_error"]
        assert r["total"]["interventions"] <= f["total"]["interventions"]


@pytest.mark.slow
def test_shipped_ppo_supervisor_meets_its_goal_against_the_fsa():
    """Issue 15's result for the PPO supervisor (rsl_rl): at most a quarter of the FSA's
    switches, no collision, no more human interventions — same DDM human, seed by seed."""
    seeds = [0, 1, 2]
    fsa = evaluate("paper_sim", "fsa", "ddm", seeds)
    ppo = evaluate("paper_sim", "ppo", "ddm", seeds)
    for f, p in zip(fsa["episodes"], ppo["episodes"]):
        assert p["total"]["collisions"] == 0
        assert p["total"]["switches"] <= f["total"]["switches"] / 4
        assert p["total"]["interventions"] <= f["total"]["interventions"]


@pytest.mark.slow
def test_shipped_rlts_holds_robot_1_at_its_traps_and_the_knowledge_base_reloads_the_second(
        tmp_path):
    """The shipped RLTS keeps d_safe at robot_1's two traps, as the FSA does (HT per robot
    (0, 2, 0), no collision); with the knowledge base robot_1 gets one HT (first trap) and one
    KT (second trap), and a second run on the same file reloads both. What the README says of
    its orders there is this run's trace: robot_1 is never in WT (it holds OT until the human
    takes over), robot_2 is, for the README's number of steps."""
    import re

    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.runner import evaluate_memory, trace_file

    readme = " ".join((ROOT / "docs" / "reproduction.md").read_text(
        encoding="utf-8").split())
    seeds = [0, 1]
    for human in ("ddm", "scripted"):
        traces = tmp_path / f"traces_{human}"
        res = evaluate("paper_sim", "rlts", human, seeds,
                       record_trace=traces if human == "ddm" else None)
        for ep in res["episodes"]:
            robots = ep["robots"]
            assert [robots[f"robot_{i}"]["interventions"] for i in range(3)] == [0, 2, 0]
            assert ep["total"]["collisions"] == 0
    wt = set()
    for seed in seeds:
        trace = load_trace(trace_file(tmp_path / "traces_ddm", seed))
        mode = trace["mode"][1:]  # row k: the mode of the step ending at t[k]
        k = trace.mode_names.index("WT")
        steps = tuple(int((mode[:, i] == k).sum()) for i in range(len(trace.robots)))
        assert trace["help_requested"][1:, 1].sum() == 0  # robot_1 never asks
        assert len(trace.events_of("take_over", "robot_1")) == 2
        wt.add(steps)
    ((r0, r1, r2),) = wt  # the same in both seeds
    assert r1 == 0
    said = re.search(r"robot_1 is never in WT.*?robot_2 asks for help \(WT\) for (\d+) steps",
                     readme)
    assert said, "the README does not say what the shipped RLTS's orders are at the traps"
    assert int(said.group(1)) == r2 and r0 == 0
    first, second = evaluate_memory("paper_sim", "rlts", "ddm", seeds, kb_dir=tmp_path / "kb")
    for ep1, ep2 in zip(first["episodes"], second["episodes"]):
        r1, r2 = ep1["robots"]["robot_1"], ep2["robots"]["robot_1"]
        assert (r1["interventions"], r1["reloads"], r1["failed_reloads"]) == (1, 1, 0)
        assert (r2["interventions"], r2["reloads"], r2["failed_reloads"]) == (0, 2, 0)
        assert ep1["total"]["collisions"] == 0 and ep2["total"]["collisions"] == 0
