"""A careless caller gets a clear error naming the argument and what was expected."""

import numpy as np
import pytest

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv

SEED_EXPECTED = "seed: expected None, a non-negative integer"


def _single():
    return hmrcs_v0.parallel_env(max_cycles=5)


def _vector():
    return HMRCSVectorEnv(2, max_cycles=5)


@pytest.mark.parametrize("make", [_single, _vector])
@pytest.mark.parametrize(("seed", "error"), [(-1, ValueError), (5.0, TypeError),
                                             ("42", TypeError), (True, TypeError),
                                             (np.bool_(True), TypeError),
                                             (object(), TypeError)])
def test_bad_seeds_are_named(make, seed, error):
    env = make()
    with pytest.raises(error, match=SEED_EXPECTED):
        env.reset(seed=seed)


def test_bad_per_world_seeds_are_named():
    env = _vector()
    with pytest.raises(ValueError, match="seed: expected 2 per-world seeds, got 3"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"seed\[1\]: expected a non-negative integer"):
        env.reset(seed=[1, -2])
    with pytest.raises(TypeError, match=r"seed\[0\]: expected a non-negative integer"):
        env.reset(seed=[1.5, 2])
    with pytest.raises(TypeError, match=r"seed\[1\]: expected a non-negative integer"):
        env.reset(seed=[1, True])


def test_good_seeds_still_work():
    env = _vector()
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=list(np.random.SeedSequence(3).spawn(2)))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    _single().reset(seed=[np.uint8(7)])


def test_a_bool_action_is_refused():
    env = _single()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action for robot_0 must be an integer"):
        env.step({a: True for a in env.agents})
    with pytest.raises(ValueError, match="action for robot_0 must be an integer"):
        env.step({a: np.bool_(False) for a in env.agents})
    venv = _vector()
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be an integer array"):
        venv.step(np.ones((2, 3), dtype=bool))


@pytest.mark.parametrize("bad", [True, 0, -3, 2.5, "10"])
def test_a_bad_max_cycles_is_refused(bad):
    with pytest.raises(ValueError, match="max_cycles: expected a positive integer"):
        hmrcs_v0.parallel_env(max_cycles=bad)
    with pytest.raises(ValueError, match="max_cycles: expected a positive integer"):
        HMRCSVectorEnv(2, max_cycles=bad)


def test_num_worlds_true_is_refused():
    with pytest.raises(ValueError, match="num_worlds: expected a positive integer"):
        HMRCSVectorEnv(True)


@pytest.mark.parametrize("value", [np.float32(2.0), np.float64(2.0), np.int64(2), 2.0])
def test_numpy_scalar_overrides_are_numbers(value):
    env = hmrcs_v0.parallel_env(safety__d_safe=value)
    assert env.scenario.safety.d_safe == 2.0
    venv = HMRCSVectorEnv(2, safety__d_safe=value)
    assert venv.scenario.safety.d_safe == 2.0


def test_numpy_values_inside_override_tables_are_numbers():
    robots = [{"start": np.array([0.0, 0.0], dtype=np.float32), "target": [20.0, 0.0],
               "motion_offset": [0.0, 0.0], "motion_velocity": [np.float32(0.5), 0.0]}]
    env = hmrcs_v0.parallel_env(robots=robots, obstacles=[{"position": [5.0, 3.0]}],
                                scenario__horizon=30.0)
    assert env.scenario.robots[0].motion_velocity[0] == 0.5


def test_render_before_reset_says_reset():
    env = hmrcs_v0.parallel_env(render_mode="rgb_array")
    with pytest.raises(RuntimeError, match=r"call reset\(\) before render\(\)"):
        env.render()


@pytest.mark.parametrize("bad", [None, 3, ["paper_sim"]])
def test_a_bad_scenario_argument_is_named(bad):
    with pytest.raises(TypeError, match="scenario: expected a scenario name, a path or a "
                                        "Scenario"):
        hmrcs_v0.parallel_env(scenario=bad)
    with pytest.raises(TypeError, match="scenario: expected a scenario name, a path or a "
                                        "Scenario"):
        HMRCSVectorEnv(2, scenario=bad)


def test_step_before_reset_says_reset_not_ended():
    env = hmrcs_v0.parallel_env()
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step({})
