"""Hard resets (``[episode] hard_reset_time``, the fleet-learning benchmark's t_R).

A robot that collides is not terminated: it stands still, in distress, until an operator has
taken it over (HUMAN) for that time; then it stands again where it was before the contact,
and its contact counts once. An operator pool gives such robots to free operators first and
frees the operator when the reset is done.
"""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from hmrcs_marl.config import ScenarioError, load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models.pool import find_pool

T_R = 2.0  # s: 40 steps at 20 Hz


def _mt_episode(**overrides):
    """paper_sim with every order MT (no avoidance: robot_2 drives into an obstacle), the
    scripted human; per step: robot_2's info and true position."""
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted", **overrides)
    _, infos = env.reset(seed=0)
    rows = [(infos["robot_2"], env.engine.world.position[0, 2].copy())]
    while env.agents:
        _, _, terms, _, infos = env.step({a: 0 for a in env.agents})
        if "robot_2" not in infos:
            break
        rows.append((infos["robot_2"], env.engine.world.position[0, 2].copy()))
    return env, rows


def test_hard_reset_time_is_validated_naming_the_field():
    sc = load_scenario("paper_sim")
    with pytest.raises(ScenarioError, match="episode.hard_reset_time"):
        sc.replace(episode__hard_reset_time=-1.0)
    with pytest.raises(ScenarioError, match="episode.hard_reset_time: needs "
                                            "episode.terminate_on_collision"):
        sc.replace(episode__hard_reset_time=1.0, episode__terminate_on_collision=False)
    assert sc.hard_reset_steps == 0
    assert sc.replace(episode__hard_reset_time=T_R).hard_reset_steps == 40
    assert sc.replace(episode__hard_reset_time=0.01).hard_reset_steps == 1  # (a whole step)


def test_without_hard_resets_the_robot_is_terminated():
    env, rows = _mt_episode()
    assert rows[-1][0]["collided"] and "robot_2" not in env.agents
    assert "awaiting_reset" not in rows[-1][0] and "hard_resets" not in rows[-1][0]


def test_a_robot_that_collides_stands_still_until_an_operator_resets_it():
    env, rows = _mt_episode(episode__hard_reset_time=T_R)
    assert "robot_2" in env.agents or env.engine.world.alive[0, 2]  # never terminated
    waiting = np.array([info["awaiting_reset"] for info, _ in rows])
    assert waiting.any() and not waiting[0]
    first = int(np.argmax(waiting))  # the step robot_2 collided
    end = first + int(np.argmax(~waiting[first:]))  # the step its reset was done
    info, at_contact = rows[first]
    assert info["collided"] and info["min_obstacle_distance"] < 0.5  # inside robot + obstacle
    # it stands still while it waits, in distress (the operator is asked), not terminated
    for info, p in rows[first:end]:
        assert np.array_equal(p, at_contact) and info["awaiting_reset"] and info["collided"]
    assert all(info["in_distress"] for info, _ in rows[first + 1:end])
    # the operator took it over (HUMAN) and spent T_R on it: 40 steps, at the end of the last
    # of which (row `end`) it was restored
    human = [info["intervention"] == 2 for info, _ in rows[first:end + 1]]
    assert sum(human) == 40 and human[-40:] == [True] * 40
    info, restored = rows[end]
    before = rows[first - 1][1]  # where it stood before the contact
    assert np.array_equal(restored, before) and not info["collided"]
    assert info["hard_resets"] == 1 and info["min_obstacle_distance"] >= 0.5
    # each contact counts once, however long the robot waits
    contacts = int(np.sum(waiting[1:] & ~waiting[:-1]))
    assert env.episode_metrics()["robot_2"]["collisions"] == contacts >= 1


def test_restore_restarts_the_positioning_filter_where_the_robot_stands():
    env, rows = _mt_episode(episode__hard_reset_time=T_R, uwb__enabled=True)
    waiting = np.array([info["awaiting_reset"] for info, _ in rows])
    assert waiting.any()
    first = int(np.argmax(waiting))
    end = first + int(np.argmax(~waiting[first:]))
    assert end > first
    info, restored = rows[end]
    # the estimate restarts at the restored place, then follows the next UWB fixes
    assert np.array_equal(np.asarray(rows[first - 1][1]), restored)
    assert np.hypot(*np.subtract(info["estimated_position"], restored)) < 0.5


@pytest.mark.parametrize("k", [1, 2])
def test_a_pool_resets_robots_first_and_frees_the_operator_after_each_reset(k):
    env = HMRCSVectorEnv(2, scenario="paper_sim", human="ddm", operators__count=k,
                         episode__hard_reset_time=1.0, auto_reset=False)
    _, infos = env.reset(seed=0)
    assert infos["awaiting_reset"].shape == infos["hard_resets"].shape == (2, 3)  # at reset
    for _ in range(2000):
        _, _, terminated, _, infos = env.step(np.zeros((2, 3), dtype=np.int64))
    assert not terminated.any()
    pool = find_pool(env.engine.operator)
    engine_resets = env.engine.hard_resets
    for w in range(2):
        assert pool.fleet_metrics(w)["hard_resets"] == engine_resets[w].sum() > 0
    # robot_0 and robot_2 both collide; with one operator the robot that keeps crashing does
    # not keep them: each reset frees the operator, and the other robot gets its reset
    assert (engine_resets[:, 0] > 0).all() and (engine_resets[:, 2] > 0).all()


def test_the_parallel_api_holds_with_hard_resets():
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted",
                                episode__hard_reset_time=0.5, max_cycles=60)
    parallel_api_test(env, num_cycles=60)
