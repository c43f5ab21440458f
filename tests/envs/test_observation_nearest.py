"""The fixed-size ``nearest`` observation layout (``[observation] layout = "nearest"``): its size
does not grow with the scene, it stays inside its space, its masks count what the robot sees, it
matches a hand-computed case and a numpy reference, and it passes PettingZoo's API test."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from hmrcs_marl.config import ScenarioError, load_scenario, scenario_from_dict
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs._observations import NEAREST_BLOCKS, OBSERVATION_BLOCKS
from hmrcs_marl.envs.vector import HMRCSVectorEnv

NEAREST = {"observation__layout": "nearest"}


def _slots(obs: np.ndarray, env, block: str) -> np.ndarray:
    """``[..., k, 4]`` (x, y, distance, present) of a nearest block."""
    start = 0
    for name, size, _ in env.engine.layout:
        if name == block:
            return obs[..., start:start + size].reshape(*obs.shape[:-1], size // 4, 4)
        start += size
    raise KeyError(block)


def _reference(world, ko: int, kr: int, sensor_range: float) -> tuple[np.ndarray, np.ndarray]:
    """numpy's (argsort) ``[W, R, k, 4]`` slots of the obstacles and of the other robots."""
    p = world.est_position  # [W, R, 2]
    v = world.desired_velocity
    u = np.where((v ** 2).sum(-1, keepdims=True) > 1e-18, v, world.desired_position - p)
    n = np.sqrt((u ** 2).sum(-1, keepdims=True))
    u = np.where(n > 1e-12, u / np.where(n > 1e-12, n, 1.0), [1.0, 0.0])  # [W, R, 2]

    def slots(others: np.ndarray, present: np.ndarray, k: int) -> np.ndarray:
        # others [W, R, C, 2] positions, present [W, R, C]
        diff = p[:, :, None, :] - others  # p̂ − p_c
        d = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
        key = np.where(present, d, np.inf)
        order = np.argsort(key, axis=-1, kind="stable")[..., :k]
        rel = -np.take_along_axis(diff, order[..., None], axis=2)  # p_c − p̂ [W, R, k, 2]
        ux, uy = u[..., 0:1], u[..., 1:2]
        x = ux * rel[..., 0] + uy * rel[..., 1]
        y = ux * rel[..., 1] - uy * rel[..., 0]
        dd = np.take_along_axis(d, order, axis=-1)
        here = np.take_along_axis(key, order, axis=-1) < np.inf
        out = np.stack([np.clip(x, -sensor_range, sensor_range),
                        np.clip(y, -sensor_range, sensor_range), dd, here], -1)
        out = np.where(here[..., None], out, 0.0)
        pad = k - out.shape[2]  # fewer candidates than slots
        return np.pad(out, ((0, 0), (0, 0), (0, pad), (0, 0))).astype(np.float32)

    W, R = p.shape[:2]
    obstacles = np.broadcast_to(world.obstacles, (W, R, *world.obstacles.shape))
    robots = np.broadcast_to(p[:, None, :, :], (W, R, R, 2))
    robot_d = np.asarray(world.robot_distance)  # [W, R, R], inf on the diagonal
    return (slots(obstacles, np.asarray(world.obstacle_visible), ko),
            slots(robots, robot_d <= sensor_range, kr))


def test_the_size_is_fixed_whatever_the_scene():
    small = hmrcs_v0.parallel_env(scenario="paper_sim", **NEAREST)
    large = hmrcs_v0.parallel_env(scenario="fleet_100", **NEAREST)
    assert [n for n, _, _ in small.observation_layout] == list(NEAREST_BLOCKS)
    shape = small.observation_space("robot_0").shape
    # 2 + 1 + 2 + 1 + 5 modes + 2 (frame) + 4·8 + 4·4
    assert shape == large.observation_space("robot_99").shape == (61,)
    # the paper layout grows with the scene, and stays the default (fleet_100 ships the
    # nearest layout)
    assert hmrcs_v0.parallel_env(scenario="fleet_100").observation_space("robot_0").shape == (61,)
    paper = hmrcs_v0.parallel_env(scenario="fleet_100", observation__layout="paper")
    assert [n for n, _, _ in paper.observation_layout] == list(OBSERVATION_BLOCKS)
    assert paper.observation_space("robot_0").shape == (3 + 300 + 3 + 5 + 99,)
    k = hmrcs_v0.parallel_env(scenario="fleet_100", observation__nearest_obstacles=2,
                              observation__nearest_robots=0, **NEAREST)
    assert k.observation_space("robot_0").shape == (2 + 1 + 2 + 1 + 5 + 2 + 8,)


def _robot_0_near_robot_1():
    """paper_sim with the nearest layout, robot 0 starting 2 m left of obstacle (8.8, 6.2) and
    1.81 m from robot 1 (paper_sim's robots never come within sensor range of each other)."""
    raw = load_scenario("paper_sim").to_dict()
    raw["robots"][0]["start"] = [6.8, 6.2]
    raw["observation"] = {"layout": "nearest"}
    return scenario_from_dict(raw, "hand.toml")


def test_a_hand_computed_case_on_paper_sim():
    env = hmrcs_v0.parallel_env(scenario=_robot_0_near_robot_1())
    obs, _ = env.reset(seed=0)
    o = obs["robot_0"]
    ux, uy = 0.25 / np.hypot(0.25, 0.15), 0.15 / np.hypot(0.25, 0.15)  # along ρ̇_md
    np.testing.assert_allclose(o[11:13], [ux, uy], rtol=1e-6)  # the frame
    obstacles, robots = _slots(o, env, "nearest_obstacles"), _slots(o, env, "nearest_robots")
    # obstacle (8.8, 6.2): offset (2, 0) in the world → (2 ux, −2 uy) in the robot's frame
    np.testing.assert_allclose(obstacles[0], [2 * ux, -2 * uy, 2.0, 1.0], rtol=1e-6)
    assert (obstacles[1:] == 0).all()  # no other obstacle within 3 m (the next: 3.61 m)
    # robot 1 at (5, 6): offset (−1.8, −0.2); robot 2 at (4, 1) is 5.9 m away
    dx, dy = -1.8, -0.2
    np.testing.assert_allclose(robots[0], [ux * dx + uy * dy, ux * dy - uy * dx,
                                           np.hypot(dx, dy), 1.0], rtol=1e-5)
    assert (robots[1:] == 0).all()
    # the own blocks are the paper layout's: p̂, V, e, t, mode
    np.testing.assert_array_equal(o[:2], np.float32([6.8, 6.2]))
    assert o[2] > 0  # obstacle at 2 m < the influence radius: eq 10's potential
    np.testing.assert_allclose(o[3:5], [2.0 - 6.8, 8.0 - 6.2], rtol=1e-6)  # ρ_md(0) − p̂
    assert o[5] == 0 and (o[6:11] == 0).all()  # t = 0, no mode before the first step


@pytest.mark.parametrize("scenario", ["paper_sim", "near"])
def test_episode_inside_the_space_and_masks_count_what_is_seen(scenario):
    if scenario == "near":
        env = hmrcs_v0.parallel_env(scenario=_robot_0_near_robot_1())
    else:
        env = hmrcs_v0.parallel_env(scenario=scenario, **NEAREST)
    space = env.observation_space("robot_0")
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    sensor = env.scenario.sensing.sensor_range
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=2)
    seen_obstacles = seen_robots = steps = 0
    while env.agents:
        steps += 1
        world = env.engine.world
        for a, o in obs.items():
            assert space.contains(o), o[~((o >= space.low) & (o <= space.high))]
            r = env._index[a]
            mask_o = _slots(o, env, "nearest_obstacles")[:, 3]
            mask_r = _slots(o, env, "nearest_robots")[:, 3]
            n_o = int(world.obstacle_visible[0, r].sum())
            n_r = int((world.robot_distance[0, r] <= sensor).sum())
            assert mask_o.sum() == min(n_o, 8) and mask_r.sum() == min(n_r, 4)
            # present slots first, padding all 0
            assert (np.diff(mask_o) <= 0).all() and (np.diff(mask_r) <= 0).all()
            seen_obstacles += n_o
            seen_robots += n_r
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
    assert seen_obstacles > 0  # the masks were not all 0
    assert seen_robots > 0 or scenario == "paper_sim"
    assert steps > 100


def test_fleet_100_vector_env_matches_numpy_and_stays_inside_its_space():
    # 3 obstacle / 2 robot slots: robots in fleet_100 see more than that, so truncation and
    # the order (nearest first, ties by index) are checked against numpy's stable argsort
    venv = HMRCSVectorEnv(2, scenario="fleet_100", max_cycles=40, observation__nearest_obstacles=3,
                          observation__nearest_robots=2, **NEAREST)
    space = venv.single_observation_space
    eng = venv.engine
    sensor = eng.scenario.sensing.sensor_range
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    full = 0
    for _ in range(30):
        assert obs.shape == (2, 100, space.shape[0])
        assert ((obs >= space.low) & (obs <= space.high)).all()
        want_o, want_r = _reference(eng.world, 3, 2, sensor)
        got_o = _slots(obs, venv, "nearest_obstacles")
        np.testing.assert_allclose(got_o, want_o, atol=1e-6)
        np.testing.assert_allclose(_slots(obs, venv, "nearest_robots"), want_r, atol=1e-6)
        full += int((got_o[..., 3].sum(-1) == 3).sum())
        obs, *_ = venv.step(rng.integers(0, 3, (2, 100)))
    assert full > 0  # some robot saw more obstacles than it has slots


def test_parallel_api_with_the_nearest_layout():
    parallel_api_test(hmrcs_v0.parallel_env(scenario="paper_sim", **NEAREST), num_cycles=100)


def test_a_bad_layout_names_the_field():
    with pytest.raises(ScenarioError, match=r"observation\.layout: expected one of paper, "
                                            r"nearest, got 'nearby'"):
        load_scenario("paper_sim").replace(observation__layout="nearby")
    with pytest.raises(ScenarioError, match=r"observation\.nearest_robots"):
        load_scenario("paper_sim").replace(observation__nearest_robots=-1)
