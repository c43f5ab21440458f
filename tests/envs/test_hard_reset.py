"""Hard resets (``[episode] hard_reset_time``, the fleet-learning benchmark's t_R).

A robot that collides is not terminated: it stands still, in distress, until an operator has
taken it over (HUMAN) for that time; then it stands again where it last stood safe, and its
contact counts once. Without a pool each robot's own operator resets it at once; a pool gives
such robots to free operators first and frees the operator when the reset is done.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.scenes import robot
from pettingzoo.test import parallel_api_test

from hmrcs_marl.config import ScenarioError, load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models.pool import find_pool

T_R = 2.0  # s: 40 steps at 20 Hz


def _mt_episode(human="scripted", **overrides):
    """paper_sim with every order MT (no avoidance: robot_2 drives into an obstacle); per
    step: robot_2's info, true position, and whether it stood safe (outside d_safe of every
    obstacle and robot_d_safe of every robot)."""
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human=human, **overrides)
    _, infos = env.reset(seed=0)
    w, safety = env.engine.world, env.scenario.safety

    def row(info):
        safe = (w.min_obstacle_distance[0, 2] >= safety.d_safe
                and w.nearest_robot_distance[0, 2] >= safety.robot_d_safe)
        return info, w.position[0, 2].copy(), bool(safe)

    rows = [row(infos["robot_2"])]
    while env.agents:
        _, _, terms, _, infos = env.step({a: 0 for a in env.agents})
        if "robot_2" not in infos:
            break
        rows.append(row(infos["robot_2"]))
    return env, rows


def _first_wait(rows):
    """(the step robot_2 first collided, the step its reset was done)."""
    waiting = np.array([info["awaiting_reset"] for info, _, _ in rows])
    assert waiting.any() and not waiting[0]
    first = int(np.argmax(waiting))
    return first, first + int(np.argmax(~waiting[first:]))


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
    assert sc.replace(episode__hard_reset_time=1e-12).hard_reset_steps == 1  # (never 0)


def test_without_hard_resets_the_robot_is_terminated():
    env, rows = _mt_episode()
    assert rows[-1][0]["collided"] and "robot_2" not in env.agents
    assert "awaiting_reset" not in rows[-1][0] and "hard_resets" not in rows[-1][0]


@pytest.mark.parametrize("human", ["scripted", "ddm"])
def test_a_robot_that_collides_stands_still_until_its_operator_resets_it(human):
    env, rows = _mt_episode(human, episode__hard_reset_time=T_R)
    assert env.engine.world.alive[0, 2]  # never terminated
    waiting = np.array([info["awaiting_reset"] for info, _, _ in rows])
    first, end = _first_wait(rows)  # the step robot_2 collided, the step its reset was done
    info, at_contact, _ = rows[first]
    assert info["collided"] and info["min_obstacle_distance"] < 0.5  # inside robot + obstacle
    # it stands still while it waits, in distress (the operator is asked), not terminated
    for info, p, _ in rows[first:end]:
        assert np.array_equal(p, at_contact) and info["awaiting_reset"] and info["collided"]
    assert all(info["in_distress"] for info, _, _ in rows[first + 1:end])
    # its own operator (no pool) took it over at once, whatever the model would have decided,
    # and spent T_R on it: 40 HUMAN steps, at the end of the last of which (row `end`) it was
    # put back where it last stood safe
    assert end - first == 40
    assert all(info["intervention"] == 2 for info, _, _ in rows[first + 1:end + 1])
    info, restored, _ = rows[end]
    last_safe = max(t for t in range(first) if rows[t][2])
    assert np.array_equal(restored, rows[last_safe][1]) and not info["collided"]
    assert info["hard_resets"] == 1 and info["min_obstacle_distance"] >= 1.8  # d_safe
    # each contact counts once, however long the robot waits
    contacts = int(np.sum(waiting[1:] & ~waiting[:-1]))
    assert env.episode_metrics()["robot_2"]["collisions"] == contacts >= 1


def test_restore_restarts_the_positioning_filter_where_the_robot_stands():
    env, rows = _mt_episode(episode__hard_reset_time=T_R, uwb__enabled=True)
    first, end = _first_wait(rows)
    assert end > first
    info, restored, _ = rows[end]
    # the estimate restarts at the restored place, then follows the next UWB fixes
    assert np.hypot(*np.subtract(info["estimated_position"], restored)) < 0.5
    kf = env.engine.world.kf
    assert kf.P.shape[-2:] == (4, 4)  # (the batched filter: its covariance restarts too)


def test_two_robots_that_collided_with_each_other_come_back_together():
    sc = load_scenario("paper_sim").replace(
        robots=[robot((0.0, 0.0), (0.5, 0.0)), robot((10.0, 0.0), (-0.5, 0.0))],
        obstacles=[{"position": [5.0, 30.0]}], episode__hard_reset_time=0.5)
    env = hmrcs_v0.parallel_env(scenario=sc, human="ddm", operators__count=1, max_cycles=400)
    env.reset(seed=0)
    w = env.engine.world
    while not w.awaiting_reset.all():  # head on (MT orders): they touch
        env.step({a: 0 for a in env.agents})
    while w.awaiting_reset.any():  # one operator resets one of them; both come back
        env.step({a: 2 for a in env.agents})  # (then WT: they hold)
    assert env.engine.hard_resets[0].tolist() in ([1, 0], [0, 1])
    assert w.nearest_robot_distance[0, 0] >= sc.safety.robot_d_safe
    for _ in range(20):  # held apart: no new contact
        env.step({a: 2 for a in env.agents})
    assert env.engine.counters.collisions[0].tolist() == [1, 1]
    assert not w.awaiting_reset.any()


@pytest.mark.slow
def test_the_knowledge_base_memorizes_no_reset_and_reloads_on_no_waiting_robot():
    """FSA orders, robot_2 always MT (it keeps hitting o5): the person's take-overs at the
    traps are memorized and reloaded; the resets (T_R · F = 20 steps of holding) are not, and
    no memory is reloaded on a robot that waits for its reset (about 10 s)."""
    from hmrcs_marl.agents.fsa import FSASupervisor
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.human_models.pool import OperatorPool

    kb = KnowledgeBaseAgent(OperatorPool(1, "scripted"), store=None,
                            config={"epochs": 20, "hidden_units": 16})  # (a quick LSTM)
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human=kb, episode__hard_reset_time=1.0)
    sup = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=0)
    sup.reset()
    w = env.engine.world
    memory_on_a_waiting_robot = 0
    while env.agents:
        orders = sup.act(obs, infos)
        orders["robot_2"] = 0
        waiting = w.awaiting_reset.copy()
        obs, _, _, _, infos = env.step(orders)
        memory_on_a_waiting_robot += sum(waiting[0, int(a[-1])] and infos[a]["intervention"] == 3
                                         for a in infos)
    assert env.engine.hard_resets[0, 2] >= 2
    events = kb.episode_events()
    memorized = [e for e in events if e["event"] == "memorized"]
    assert memorized and all(e["steps"] != 20 for e in memorized)
    assert any(e["event"] == "reload" for e in events)
    assert memory_on_a_waiting_robot == 0


def test_a_nan_reference_is_refused_by_the_grid_naming_the_robot():
    from hmrcs_marl.world import World

    sc = load_scenario("paper_sim").replace(sensing__index="grid")
    world = World(sc, 2)
    world.reset()
    world.est_position = world.est_position.copy()
    world.est_position[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"world 1, robot 2: position .* is not finite"):
        world.sense()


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
