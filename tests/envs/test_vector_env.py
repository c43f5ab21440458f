"""HMRCSVectorEnv: the same core as hmrcs_v0, B worlds at once."""

import numpy as np
import pytest

from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv

KEYS = ("position", "estimated_position", "decision_information", "interventions",
        "waiting_s", "switches")


def _single_run(scenario, human, seed, steps):
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human, max_cycles=steps)
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=seed)
    out = []
    while env.agents:
        acts = fsa.act(obs, infos)
        obs, rew, term, trunc, infos = env.step(acts)
        out.append(({a: obs[a] for a in obs}, rew, {a: infos[a] for a in infos}, acts))
    return out, env


def _vector_run(scenario, human, seeds, steps):
    venv = HMRCSVectorEnv(len(seeds), scenario=scenario, human=human, max_cycles=steps,
                          auto_reset=False)
    fsa = FSASupervisor(venv.scenario)
    obs, infos = venv.reset(seed=list(seeds))
    out = []
    for _ in range(steps):
        near = infos["nearest_detected_obstacle"]
        acts = fsa.act_batch(infos["estimated_position"], near, infos["decision_information"])
        obs, rew, term, trunc, infos = venv.step(acts)
        out.append((obs, rew, infos, acts))
    return out, venv


@pytest.mark.parametrize(("scenario", "human"), [("paper_sim", "ddm"),
                                                 ("paper_experiment", "scripted")])
def test_one_world_equals_hmrcs_v0_over_a_whole_episode(scenario, human):
    steps = 2000
    single, env = _single_run(scenario, human, 7, steps)
    vector, _ = _vector_run(scenario, human, [7], steps)
    assert len(single) == len(vector) == steps
    names = env.possible_agents
    for (obs, rew, infos, acts), (vobs, vrew, vinfos, vacts) in zip(single, vector):
        for r, a in enumerate(names):
            assert acts[a] == vacts[0, r]
            np.testing.assert_array_equal(obs[a], vobs[0, r])
            assert np.float32(rew[a]) == vrew[0, r]
            for key in KEYS:
                np.testing.assert_array_equal(infos[a][key], vinfos[key][0, r])
            assert infos[a]["mode"] == vinfos["mode"][0, r]  # the same codes
            assert infos[a]["intervention"] == vinfos["intervention"][0, r]


def test_each_of_eight_worlds_equals_its_own_single_world_run():
    seeds, steps = [3, 1, 4, 1, 5, 9, 2, 6], 800  # past robot_1's first take-over
    vector, _ = _vector_run("paper_experiment", "ddm", seeds, steps)
    assert (vector[-1][2]["interventions"][:, 1] >= 1).all()  # the DDM has acted everywhere
    for w, seed in enumerate(seeds):
        single, env = _single_run("paper_experiment", "ddm", seed, steps)
        for (obs, rew, infos, _), (vobs, vrew, vinfos, _) in zip(single, vector):
            for r, a in enumerate(env.possible_agents):
                np.testing.assert_array_equal(obs[a], vobs[w, r])
                assert np.float32(rew[a]) == vrew[w, r]
                np.testing.assert_array_equal(infos[a]["position"], vinfos["position"][w, r])


def test_auto_reset_starts_the_next_episode_of_that_world_only():
    venv = HMRCSVectorEnv(3, max_cycles=5)
    obs, _ = venv.reset(seed=0)
    first = obs.copy()
    for _ in range(5):
        obs, _, _, trunc, infos = venv.step(np.zeros((3, 3), dtype=np.int64))
    assert trunc.all() and infos["_final"].all()
    assert not np.array_equal(infos["final_observation"], obs)
    np.testing.assert_array_equal(obs[:, :, :2], first[:, :, :2])  # back at the start
    assert (venv.engine.world.step_count == 0).all()


def test_bad_actions_are_named():
    venv = HMRCSVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        venv.step(np.zeros((3, 3), dtype=np.int64))
    bad = np.zeros((2, 3), dtype=np.int64)
    bad[1, 2] = 5
    with pytest.raises(ValueError, match="world 1 robot_2"):
        venv.step(bad)
    with pytest.raises(ValueError, match="num_worlds"):
        HMRCSVectorEnv(0)


def test_reset_worlds_starts_the_episode_the_auto_reset_would():
    """reset_worlds([w]) is the auto-reset's step: world w's next episode from the next child
    of its root, the other worlds untouched; infos() reads the state after it."""
    auto = HMRCSVectorEnv(2, max_cycles=5)
    by_hand = HMRCSVectorEnv(2, max_cycles=5, auto_reset=False)
    with pytest.raises(RuntimeError, match="call reset\\(\\) before reset_worlds"):
        by_hand.reset_worlds([0])
    auto.reset(seed=4)
    by_hand.reset(seed=4)
    zeros = np.zeros((2, 3), dtype=np.int64)
    for _ in range(5):
        obs_a, *_ = auto.step(zeros)  # the 5th step ends both worlds and resets them
        by_hand.step(zeros)
    by_hand.reset_worlds([0, 1])
    assert np.array_equal(obs_a, by_hand.engine.observations())
    assert all(np.array_equal(v, by_hand.infos()[k]) for k, v in auto.infos().items())
    for _ in range(3):
        a, *_ = auto.step(zeros)
        b, *_ = by_hand.step(zeros)
        assert np.array_equal(a, b)
