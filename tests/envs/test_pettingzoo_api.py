"""PettingZoo compliance of hmrcs_v0 on both paper scenarios."""

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)
from pettingzoo.utils.conversions import parallel_to_aec

import hmrcs_marl  # noqa: F401  (registers the env)
from hmrcs_marl.envs import hmrcs_v0

SCENARIOS = ["paper_sim", "paper_experiment"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api(scenario):
    parallel_api_test(hmrcs_v0.parallel_env(scenario=scenario), num_cycles=300)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_seed(scenario):
    parallel_seed_test(lambda: hmrcs_v0.parallel_env(scenario=scenario))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_aec_api(scenario):
    api_test(hmrcs_v0.env(scenario=scenario), num_cycles=300)
    # parallel_api_test never checks that observations lie in the space: the AEC test does
    api_test(parallel_to_aec(hmrcs_v0.parallel_env(scenario=scenario)), num_cycles=300)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.filterwarnings("error")  # every warning of state_test is a failure here
def test_state(scenario):
    state_test(hmrcs_v0.env(scenario=scenario), hmrcs_v0.parallel_env(scenario=scenario),
               num_cycles=300)


def test_state_holds_every_robots_true_position_and_the_vector_env_agrees():
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    env = hmrcs_v0.parallel_env()
    venv = HMRCSVectorEnv(1)
    env.reset(seed=4)
    venv.reset(seed=[4])
    assert env.state_space == venv.single_state_space
    for _ in range(50):
        env.step({a: 1 for a in env.agents})
        venv.step(np.ones((1, 3), dtype=np.int64))
    state = env.state()
    np.testing.assert_array_equal(state, venv.state()[0])
    per_robot = (state.size - 1) // 3
    for r in range(3):
        np.testing.assert_array_equal(
            state[1 + r * per_robot:3 + r * per_robot],
            env.engine.world.position[0, r].astype(np.float32))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_render(scenario):
    render_test(lambda render_mode=None: hmrcs_v0.env(scenario=scenario, render_mode=render_mode))


def test_max_cycles():
    max_cycles_test(hmrcs_v0)


def test_rgb_frame_shows_something():
    env = hmrcs_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # not a blank canvas


def test_registry_make():
    par = pettingzoo.make("parallel", "hmrcs_marl/HMRCS-v0", scenario="paper_experiment")
    assert isinstance(par, hmrcs_v0.HMRCSParallelEnv)
    assert par.scenario.name == "paper_experiment"
    aec = pettingzoo.make("aec", "hmrcs_marl/HMRCS-v0")
    aec.reset(seed=1)
    assert aec.agents == ["robot_0", "robot_1", "robot_2"]


def test_observations_in_space_over_an_episode():
    env = hmrcs_v0.parallel_env(scenario="paper_experiment")
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), (a, o)
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
        steps += 1
    assert steps == env.scenario.num_steps


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["paper", "nearest"])
def test_a_hundred_robot_fleet_passes_the_api_tests(layout):
    """fleet_100 (100 robots, 300 obstacles) with either observation layout: the parallel,
    AEC (observations inside their spaces) and state tests, a few dozen cycles each."""
    kwargs = dict(scenario="fleet_100", max_cycles=25, observation__layout=layout)

    def make():
        return hmrcs_v0.parallel_env(**kwargs)

    parallel_api_test(make(), num_cycles=25)
    api_test(parallel_to_aec(make()), num_cycles=25)
    state_test(hmrcs_v0.env(**kwargs), make(), num_cycles=25)
    env = make()
    assert len(env.possible_agents) == 100
    assert env.observation_space("robot_0").shape == ((410,) if layout == "paper" else (61,))


@pytest.mark.parametrize("make", [hmrcs_v0.env, hmrcs_v0.raw_env])
def test_aec_step_none_for_a_live_agent_is_refused_naming_it(make):
    # None is the action of a terminated or truncated agent only (PettingZoo's API); it was
    # accepted for live agents and failed later, at the last agent's turn, naming another
    env = make(max_cycles=2)
    env.reset(seed=0)
    assert env.agent_selection == "robot_0"
    with pytest.raises(ValueError, match=r"step\(None\) for robot_0, which is neither "
                                         r"terminated nor truncated"):
        env.step(None)
    assert env.agent_selection == "robot_0"  # nothing was taken
    env.step(0)
    with pytest.raises(ValueError, match=r"step\(None\) for robot_1"):
        env.step(None)
    # a bad order is refused at its own agent's turn too, naming it
    with pytest.raises(ValueError, match=r"action for robot_1 must be an integer in \[0, 3\)"):
        env.step(7)
    env.step(1)
    env.step(2)
    for _ in range(3):  # the second cycle: every robot is then truncated
        env.step(0)
    assert all(env.truncations.values())
    while env.agents:  # None for a dead agent: accepted
        env.step(None)
