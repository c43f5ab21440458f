"""hmrcs_v0 behaviour: determinism, the trap, infos, bad input."""

import numpy as np
import pytest

from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.human_models import OperatorCommand


def _actions(env, rng):
    return {a: int(rng.integers(3)) for a in env.agents}


@pytest.mark.parametrize("scenario", ["paper_sim", "paper_experiment"])
def test_two_instances_stepped_interleaved_are_identical(scenario):
    e1 = hmrcs_v0.parallel_env(scenario=scenario)
    e2 = hmrcs_v0.parallel_env(scenario=scenario)
    o1, _ = e1.reset(seed=11)
    o2, _ = e2.reset(seed=11)
    r1 = np.random.default_rng(5)
    r2 = np.random.default_rng(5)
    for _ in range(400):
        assert o1.keys() == o2.keys()
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])
        step1 = e1.step(_actions(e1, r1))
        step2 = e2.step(_actions(e2, r2))
        o1, o2 = step1[0], step2[0]
        assert step1[1:4] == step2[1:4]
        for a in step1[4]:
            np.testing.assert_array_equal(step1[4][a]["position"], step2[4][a]["position"])
            np.testing.assert_array_equal(step1[4][a]["estimated_position"],
                                          step2[4][a]["estimated_position"])
        if not e1.agents:
            break


def test_different_seeds_differ_when_noise_is_on():
    e1 = hmrcs_v0.parallel_env(scenario="paper_experiment")
    e2 = hmrcs_v0.parallel_env(scenario="paper_experiment")
    e1.reset(seed=1)
    e2.reset(seed=2)
    for _ in range(20):
        o1, *_ = e1.step({a: 0 for a in e1.agents})
        o2, *_ = e2.step({a: 0 for a in e2.agents})
    assert not np.array_equal(o1["robot_0"], o2["robot_0"])


def test_plain_ot_stalls_robot_1_in_the_o3_o7_gap():
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted",
                                human__reaction_delay=1000.0)
    env.reset(seed=0)
    for _ in range(600):  # 30 s, all robots on the plain OT stack
        _, _, _, _, infos = env.step({a: 1 for a in env.agents})
    p = infos["robot_1"]["position"]
    o3, o7 = np.array([8.8, 6.2]), np.array([8.8, 9.2])
    assert np.linalg.norm(p - np.array([7.805, 7.7])) < 0.05  # where both safety circles meet
    assert abs(np.linalg.norm(p - o3) - 1.8) < 0.01 and abs(np.linalg.norm(p - o7) - 1.8) < 0.01
    assert infos["robot_1"]["decision_information"] > 4.0  # it lags its motion task
    assert env.describe(infos["robot_1"])["intervention"] in ("idle", "deciding")


def test_infos_carry_the_documented_keys():
    env = hmrcs_v0.parallel_env()
    _, infos = env.reset(seed=0)
    _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    keys = {"mode", "position", "estimated_position", "desired_position", "tracking_error",
            "decision_information", "min_obstacle_distance", "nearest_detected_obstacle",
            "help_requested", "in_distress", "intervention", "interventions", "reloads",
            "waiting_s", "switches", "collided"}
    assert keys <= set(infos["robot_0"])
    assert env.describe(infos["robot_0"]) == {"mode": "MT", "intervention": "idle"}
    env.step({a: 2 for a in env.agents})
    _, _, _, _, infos = env.step({a: 2 for a in env.agents})
    assert env.describe(infos["robot_0"])["mode"] == "WT" and infos["robot_0"]["help_requested"]
    assert infos["robot_0"]["in_distress"]


@pytest.mark.parametrize(
    ("actions", "error", "message"),
    [
        ({"robot_0": 0, "robot_1": 0, "robot_2": 3}, ValueError, r"robot_2 .*\[0, 3\)"),
        ({"robot_0": 0, "robot_1": 0, "robot_2": -1}, ValueError, "robot_2"),
        ({"robot_0": 0, "robot_1": 0, "robot_2": 1.5}, ValueError, "robot_2"),
        ({"robot_0": 0, "robot_1": 0}, KeyError, "no action for live agent.*robot_2"),
        ({"robot_0": 0, "robot_1": 0, "robot_2": 0, "robot_9": 0}, KeyError, "robot_9"),
        ([0, 0, 0], TypeError, "dict"),
    ],
)
def test_bad_actions_raise_and_leave_the_env_usable(actions, error, message):
    env = hmrcs_v0.parallel_env()
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})
    before = env.engine.world.position.copy()
    with pytest.raises(error, match=message):
        env.step(actions)
    np.testing.assert_array_equal(env.engine.world.position, before)  # nothing happened
    obs, *_ = env.step({a: 0 for a in env.agents})
    assert set(obs) == set(env.possible_agents)


def test_step_after_the_end_raises():
    env = hmrcs_v0.parallel_env(max_cycles=3)
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: 0 for a in env.agents})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({})
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})  # usable again


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        hmrcs_v0.parallel_env().step({})


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        hmrcs_v0.parallel_env(render_mode="ansi")
    with pytest.raises(ValueError, match="max_cycles"):
        hmrcs_v0.parallel_env(max_cycles=0)
    with pytest.raises(ValueError, match="unknown model 'ddn'"):
        hmrcs_v0.parallel_env(human="ddn")
    with pytest.raises(TypeError, match="human"):
        hmrcs_v0.parallel_env(human=42)


class _BrokenOperator:
    name = "broken"

    def reset(self, scenario, num_worlds, num_robots, seeds):
        self.shape = (num_worlds, num_robots)

    def step(self, situation):
        cmd = OperatorCommand.idle(*self.shape)
        cmd.status = np.zeros((1, 2), dtype=np.int8)
        return cmd


def test_an_operator_answering_the_wrong_shape_is_named():
    env = hmrcs_v0.parallel_env(human=_BrokenOperator())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"operator 'broken': status has shape \(1, 2\)"):
        env.step({a: 0 for a in env.agents})


class _EagerOperator:
    """Answers HUMAN for every robot, in distress or not."""

    name = "eager"

    def reset(self, scenario, num_worlds, num_robots, seeds):
        self.shape = (num_worlds, num_robots)

    def step(self, situation):
        cmd = OperatorCommand.idle(*self.shape)
        cmd.status[:] = 2
        return cmd


def test_operator_only_takes_over_robots_in_distress():
    env = hmrcs_v0.parallel_env(human=_EagerOperator())
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"robot_0": 0, "robot_1": 0, "robot_2": 2})
    mode = {a: env.describe(infos[a])["mode"] for a in infos}
    assert mode["robot_0"] == "MT" and infos["robot_0"]["interventions"] == 0
    assert mode["robot_2"] == "HT" and infos["robot_2"]["interventions"] == 1


def test_fsa_dict_interface_survives_terminated_agents():
    env = hmrcs_v0.parallel_env()
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=0)
    acts = fsa.act(obs, infos)
    assert set(acts) == set(env.agents)
    del obs["robot_1"]
    assert set(fsa.act(obs, infos)) == {"robot_0", "robot_2"}


def _head_on(**overrides):
    """One robot driven by MT straight through an obstacle."""
    robots = [{"start": [0.0, 0.0], "target": [20.0, 0.0], "motion_offset": [0.0, 0.0],
               "motion_velocity": [0.5, 0.0]},
              {"start": [0.0, 10.0], "target": [20.0, 10.0], "motion_offset": [0.0, 10.0],
               "motion_velocity": [0.5, 0.0]}]
    return hmrcs_v0.parallel_env(robots=robots, obstacles=[{"position": [5.0, 0.0]}],
                                 scenario__horizon=30.0, **overrides)


def test_collision_terminates_the_robot_and_it_stops():
    env = _head_on()
    env.reset(seed=0)
    terminated_at = None
    for t in range(200):
        _, _, terms, _, infos = env.step({a: 0 for a in env.agents})  # MT: motion ≻ obstacle
        if terms.get("robot_0"):
            terminated_at = t
            assert infos["robot_0"]["collided"]
            assert infos["robot_0"]["min_obstacle_distance"] < 0.5
            break
    assert terminated_at is not None
    assert env.agents == ["robot_1"]
    frozen = env.engine.world.position[0, 0].copy()
    for _ in range(5):
        env.step({"robot_1": 0})
    np.testing.assert_array_equal(env.engine.world.position[0, 0], frozen)
    assert env.episode_metrics()["robot_0"]["collisions"] == 1


def test_collision_without_termination_is_counted():
    env = _head_on(episode__terminate_on_collision=False)
    env.reset(seed=0)
    for _ in range(200):
        _, _, terms, _, _ = env.step({a: 0 for a in env.agents})
        assert not any(terms.values())
    assert env.episode_metrics()["robot_0"]["collisions"] >= 1
    assert env.agents == ["robot_0", "robot_1"]


def test_reward_is_eq_24_to_26():
    env = _head_on(episode__terminate_on_collision=False)
    env.reset(seed=0)
    sc = env.scenario
    for _ in range(150):
        _, rewards, _, _, infos = env.step({a: 0 for a in env.agents})
        for a in env.agents:
            e = np.asarray(infos[a]["desired_position"]) - infos[a]["position"]
            expected = -15.0 * np.tanh(e @ e * sc.dt - sc.reward.k_r)
            if infos[a]["min_obstacle_distance"] < sc.safety.d_safe:
                expected -= 12.0
            assert rewards[a] == pytest.approx(expected, abs=1e-12)


def test_switch_penalty_extension_is_off_by_default_and_charges_mode_changes():
    base = hmrcs_v0.parallel_env()
    paid = hmrcs_v0.parallel_env(reward__switch_penalty=2.0)
    for e in (base, paid):
        e.reset(seed=0)
        e.step({a: 0 for a in e.agents})
    _, r0, *_ = base.step({"robot_0": 1, "robot_1": 0, "robot_2": 0})
    _, r1, *_ = paid.step({"robot_0": 1, "robot_1": 0, "robot_2": 0})
    assert r1["robot_0"] == pytest.approx(r0["robot_0"] - 2.0)
    assert r1["robot_1"] == r0["robot_1"]


def test_collision_penalty_extension_is_off_by_default_and_hits_the_colliding_step():
    for terminate in (True, False):
        base = _head_on(episode__terminate_on_collision=terminate)
        paid = _head_on(episode__terminate_on_collision=terminate,
                        reward__collision_penalty=500.0)
        assert base.scenario.reward.collision_penalty == 0.0
        base.reset(seed=0)
        paid.reset(seed=0)
        charged = []
        for t in range(200):
            acts = {a: 0 for a in base.agents}
            _, r0, _, _, i0 = base.step(acts)
            _, r1, *_ = paid.step(acts)
            assert set(r0) == set(r1)
            for a in r0:
                if r1[a] != r0[a]:
                    assert r1[a] == pytest.approx(r0[a] - 500.0)
                    charged.append((t, a, i0[a]["collided"]))
        assert len(charged) == 1  # once, on the step robot_0 collides
        assert charged[0][1:] == ("robot_0", True)


def test_reset_without_a_seed_goes_on_from_the_last_seeded_one():
    """reset(seed=0); reset(); reset() is the same three episodes every time (gymnasium's
    np_random goes on the same way), the unseeded ones differ from the first (paper_experiment:
    its UWB noise makes every episode's estimates its own); the same in the vector env."""
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    def episode_starts(env, k=3):  # the observations after 5 steps of each episode
        out = []
        for i in range(k):
            env.reset(seed=0) if i == 0 else env.reset()
            for _ in range(5):
                if isinstance(env, HMRCSVectorEnv):
                    obs = env.step(np.ones((2, 3), dtype=int))[0]
                else:
                    obs = env.step({a: 1 for a in env.agents})[0]
            out.append(np.stack([obs[a] for a in sorted(obs)]) if isinstance(obs, dict)
                       else obs)
        return out

    for make in (lambda: hmrcs_v0.parallel_env(scenario="paper_experiment"),
                 lambda: HMRCSVectorEnv(2, scenario="paper_experiment")):
        a, b = episode_starts(make()), episode_starts(make())
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2])


def test_a_named_human_gets_the_scenarios_operator_pool_an_object_does_not():
    from hmrcs_marl.human_models import ScriptedHuman
    from hmrcs_marl.human_models.pool import OperatorPool

    env = hmrcs_v0.parallel_env(human="scripted", operators__count=2,
                                operators__policy="most_urgent")
    assert isinstance(env.human, OperatorPool) and env.human.k == 2
    assert env.human.policy.name == "most_urgent"
    mine = ScriptedHuman()
    assert hmrcs_v0.parallel_env(human=mine, operators__count=2).human is mine
    assert not isinstance(hmrcs_v0.parallel_env(human="scripted").human, OperatorPool)
