"""Table 2 metrics: a wait no take-over ends still counts; totals follow the metric list."""

import numpy as np
import pytest

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.metrics import episode_total, summarize
from hmrcs_marl.human_models import ScriptedHuman
from hmrcs_marl.human_models.base import DECIDING, IDLE, OperatorCommand
from hmrcs_marl.metrics import METRIC_KEYS, METRICS


class NeverAnswers:
    """Considers every robot in distress and never takes one over."""

    name = "never"

    def reset(self, scenario, num_worlds, num_robots, seeds):
        pass

    def reset_worlds(self, worlds, seeds):
        pass

    def step(self, s):
        status = np.where(s.in_distress, DECIDING, IDLE).astype(np.int8)
        return OperatorCommand(status, np.zeros(s.position.shape), np.zeros(s.position.shape))


def test_a_request_nobody_answers_waits_until_the_episode_ends():
    steps = 60
    env = hmrcs_v0.parallel_env(human=NeverAnswers(), max_cycles=steps)
    env.reset(seed=0)
    while env.agents:  # robot_0 asks for help (WT) from the first step on
        _, _, _, _, infos = env.step({a: 2 if a == "robot_0" else 0 for a in env.agents})
    duration = steps * env.scenario.dt
    assert infos["robot_0"]["waiting_s"] == pytest.approx(duration)
    assert infos["robot_0"]["unanswered_distress_s"] == pytest.approx(duration)
    m = env.episode_metrics()
    assert m["robot_0"]["waiting_s"] == pytest.approx(duration)
    assert m["robot_0"]["unanswered_distress_s"] == pytest.approx(duration)
    assert m["robot_1"]["unanswered_distress_s"] == 0.0
    total = episode_total(m, duration)
    assert total["unanswered_distress_s"] == pytest.approx(duration)
    assert total["waiting_s"] == pytest.approx(duration)
    assert summarize([{"total": total}])["unanswered_distress_s"] == pytest.approx(duration)


def test_the_vector_env_reports_the_unanswered_wait():
    venv = HMRCSVectorEnv(2, human=NeverAnswers(), max_cycles=30, auto_reset=False)
    venv.reset(seed=0)
    acts = np.zeros((2, 3), dtype=np.int64)
    acts[1, 2] = 2
    for _ in range(30):
        *_, infos = venv.step(acts)
    want = np.zeros((2, 3))
    want[1, 2] = 30 * venv.scenario.dt
    np.testing.assert_allclose(infos["unanswered_distress_s"], want)
    np.testing.assert_allclose(infos["waiting_s"], want)


def test_a_robot_that_crashes_while_waiting_waits_until_its_end():
    # robot_0 starts 1 m ahead of its motion task, so its tracking error stays above the
    # alert level (1 mm) until it hits the obstacle on its path
    robots = [{"start": [0.0, 0.0], "target": [20.0, 0.0], "motion_offset": [-1.0, 0.0],
               "motion_velocity": [0.5, 0.0]},
              {"start": [0.0, 10.0], "target": [20.0, 10.0], "motion_offset": [0.0, 10.0],
               "motion_velocity": [0.5, 0.0]}]
    env = hmrcs_v0.parallel_env(robots=robots, obstacles=[{"position": [5.0, 0.0]}],
                                scenario__horizon=30.0, decision__alert_level=1e-3,
                                human=NeverAnswers())
    env.reset(seed=0)
    onset = end = None
    for k in range(300):
        _, _, terms, _, infos = env.step({a: 0 for a in env.agents})  # MT: into the obstacle
        if onset is None and infos["robot_0"]["in_distress"]:
            onset = k * env.scenario.dt  # the step's start
        if terms.get("robot_0"):
            end = (k + 1) * env.scenario.dt
            break
    assert onset is not None and end is not None and end > onset
    for _ in range(20):
        env.step({"robot_1": 0})
    m = env.episode_metrics()["robot_0"]
    assert m["unanswered_distress_s"] == pytest.approx(end - onset)
    assert m["waiting_s"] == pytest.approx(end - onset)


def test_a_wait_a_take_over_ends_is_not_unanswered():
    env = hmrcs_v0.parallel_env(human=ScriptedHuman(threshold=0.0), max_cycles=200)
    env.reset(seed=0)
    helped = False
    while env.agents:
        acts = {a: 2 if a == "robot_0" and not helped else 0 for a in env.agents}
        _, _, _, _, infos = env.step(acts)
        helped |= infos["robot_0"]["interventions"] > 0
    c = env.engine.counters
    assert len(c.waits[0][0]) == 1
    assert infos["robot_0"]["waiting_s"] == c.waits[0][0][0] == pytest.approx(1.0)
    assert infos["robot_0"]["unanswered_distress_s"] == 0.0


def test_metric_keys_are_the_metric_list_and_totals_follow_each_aggregate():
    assert METRIC_KEYS == tuple(m.name for m in METRICS)
    assert "unanswered_distress_s" in METRIC_KEYS
    robots = {
        "a": {"switches": 3, "switch_hz": 0.0, "interventions": 1, "reloads": 0,
              "failed_reloads": 0, "waiting_s": 1.5, "unanswered_distress_s": 0.5,
              "collisions": 0, "min_obstacle_distance": 2.0, "mean_tracking_error": 0.2,
              "max_tracking_error": 1.0, "time_to_target": 40.0},
        "b": {"switches": 1, "switch_hz": 0.0, "interventions": 2, "reloads": 1,
              "failed_reloads": 1, "waiting_s": 2.0, "unanswered_distress_s": 0.0,
              "collisions": 1, "min_obstacle_distance": 1.0, "mean_tracking_error": 0.4,
              "max_tracking_error": 3.0, "time_to_target": 50.0},
    }
    total = episode_total(robots, duration_s=8.0)
    assert set(total) == set(METRIC_KEYS)
    assert total == pytest.approx({
        "switches": 4, "switch_hz": 0.5, "interventions": 3, "reloads": 1, "failed_reloads": 1,
        "waiting_s": 3.5, "unanswered_distress_s": 0.5, "collisions": 1,
        "min_obstacle_distance": 1.0, "mean_tracking_error": 0.3, "max_tracking_error": 3.0,
        "time_to_target": 50.0})
    robots["b"]["time_to_target"] = None
    assert episode_total(robots, 8.0)["time_to_target"] is None
    m = hmrcs_v0.parallel_env(max_cycles=2)
    m.reset(seed=0)
    assert tuple(m.episode_metrics()["robot_0"]) == METRIC_KEYS
