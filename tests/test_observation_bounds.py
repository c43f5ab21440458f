"""Every observation block has finite bounds, and observations stay inside them."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv


@pytest.mark.parametrize(("scenario", "human"), [("paper_sim", "scripted"),
                                                 ("paper_sim", "ddm"),
                                                 ("paper_experiment", "scripted"),
                                                 ("paper_experiment", "ddm")])
def test_whole_episodes_stay_inside_the_finite_space(scenario, human):
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human)
    space = env.observation_space("robot_0")
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=2)
    steps = 0
    while env.agents:
        for a, o in obs.items():
            assert space.contains(o), (steps, a, o[~((o >= space.low) & (o <= space.high))])
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
        steps += 1
    assert steps == env.scenario.num_steps


def test_the_vector_env_stays_inside_its_space():
    venv = HMRCSVectorEnv(8, scenario="paper_experiment", human="ddm")
    space = venv.single_observation_space
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(400):
        assert ((obs >= space.low) & (obs <= space.high)).all()
        obs, *_ = venv.step(rng.integers(0, 3, (8, 3)))


def test_bounds_hold_even_where_the_estimate_runs_wild():
    # fixes of 2 km noise and 10 km outliers: the filter's estimate leaves any workspace;
    # the observation is clipped to the documented bounds
    env = hmrcs_v0.parallel_env(scenario="paper_experiment", uwb__noise_std=2000.0,
                                uwb__outlier_rate=0.5, uwb__outlier_std=1e4, uwb__gate=1e6,
                                max_cycles=200)
    space = env.observation_space("robot_0")
    obs, _ = env.reset(seed=0)
    hit = False
    while env.agents:
        for o in obs.values():
            assert space.contains(o)
            hit |= bool(((o == space.low) | (o == space.high))[:2].any())
        obs, *_ = env.step({a: 0 for a in env.agents})
    assert hit


@pytest.mark.parametrize("scenario", ["paper_sim", "paper_experiment"])
def test_api_tests_give_no_warning_about_bounds(scenario):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(hmrcs_v0.parallel_env(scenario=scenario), num_cycles=100)
        api_test(parallel_to_aec(hmrcs_v0.parallel_env(scenario=scenario)), num_cycles=100)
    about_bounds = [str(w.message) for w in caught
                    if "infinity" in str(w.message) or "bound" in str(w.message)]
    assert about_bounds == []


def test_supersuit_normalize_obs_accepts_the_env():
    # SuperSuit refused the env while its bounds were infinite (supersuit is in the dev extra)
    import supersuit

    env = supersuit.normalize_obs_v0(hmrcs_v0.parallel_env(scenario="paper_experiment"))
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        assert all(((o >= 0) & (o <= 1)).all() for o in obs.values())
        obs, *_ = env.step({a: int(rng.integers(0, 3)) for a in env.agents})
