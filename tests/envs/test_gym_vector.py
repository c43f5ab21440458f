"""HMRCSGymVectorEnv: a gymnasium.vector.VectorEnv over worlds x robots (envs/gym_vector.py).

gymnasium's own checks that apply to a vector env, its vector wrappers (no warning, per-robot
episode statistics equal to the raw HMRCSVectorEnv's), NEXT_STEP autoreset, robots that
terminate before their world, reset options, errors, determinism and a CleanRL-style loop.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.spaces import MultiDiscrete
from gymnasium.utils import env_checker, passive_env_checker
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.vector import (
    ClipReward,
    DictInfoToList,
    NormalizeObservation,
    NormalizeReward,
    RecordEpisodeStatistics,
    RescaleObservation,
)

from hmrcs_marl.envs.gym_vector import HMRCSGymVectorEnv
from hmrcs_marl.envs.vector import HMRCSVectorEnv

# Two robots on parallel lanes, an obstacle 1 m ahead on each: under MT (order 0) a robot
# drives into it and collides on step 22; under OT (order 1) it goes round (tests/envs/
# test_env.py's head-on scene, shortened).
ROBOTS = [{"start": [0.0, 0.0], "target": [20.0, 0.0], "motion_offset": [0.0, 0.0],
           "motion_velocity": [0.5, 0.0]},
          {"start": [0.0, 10.0], "target": [20.0, 10.0], "motion_offset": [0.0, 10.0],
           "motion_velocity": [0.5, 0.0]}]
HEAD_ON = {"robots": ROBOTS, "obstacles": [{"position": [1.0, 0.0]}, {"position": [1.0, 10.0]}],
           "scenario__horizon": 30.0, "max_cycles": 50}
COLLIDES_ON = 22  # the step (1-based) a robot under MT collides
SEEDS = [5, 7, 9]


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    """gymnasium's checks and wrappers speak through warnings (a missing autoreset_mode, an
    observation outside its space, ...): here each one fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def _step(env, actions):
    return env.step(np.asarray(actions, dtype=np.int64).reshape(-1))


# ---------------------------------------------------------------------------- the API
def test_it_is_a_gymnasium_vector_env_over_worlds_times_robots():
    env = HMRCSGymVectorEnv(2, max_cycles=50)
    venv = HMRCSVectorEnv(2, max_cycles=50)
    assert isinstance(env, gymnasium.vector.VectorEnv)
    assert (env.num_worlds, env.num_robots, env.num_envs) == (2, 3, 6)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.render_mode is None and env.spec is None
    assert env.single_observation_space == venv.single_observation_space
    assert env.single_action_space == venv.single_action_space
    assert env.observation_space == batch_space(venv.single_observation_space, 6)
    assert env.observation_space.shape == (6, venv.single_observation_space.shape[0])
    assert env.action_space == MultiDiscrete([3] * 6)
    assert repr(env) == "HMRCSGymVectorEnv(paper_sim, num_worlds=2, num_robots=3, num_envs=6)"
    obs, infos = env.reset(seed=0)
    vobs, vinfos = venv.reset(seed=0)
    np.testing.assert_array_equal(obs, vobs.reshape(6, -1))  # row w * R + r
    for key, arr in vinfos.items():
        np.testing.assert_array_equal(infos[key], arr.reshape(6, *arr.shape[2:]))
    assert not infos["robot_terminated"].any() and not infos["padding"].any()
    state = env.state()
    assert state.shape == (6, env.single_state_space.shape[0])
    np.testing.assert_array_equal(state[3:], np.repeat(venv.state()[1:], 3, axis=0))
    assert all(row in env.single_state_space for row in state)
    env.close()
    assert env.closed


def test_gymnasium_s_env_checks_that_apply_to_a_vector_env_pass():
    """gymnasium 1.2.2 has no vector-env checker; these of gymnasium.utils.env_checker and
    passive_env_checker take a vector env as they take an env. (check_step_determinism and
    utils.env_match.check_environments_match do not: they test ``truncated is False`` and
    ``terminal_a == terminal_b`` on what a vector env gives as arrays; the determinism test
    below does their job with data_equivalence.)"""
    env = HMRCSGymVectorEnv(2, max_cycles=50)
    for space, kind in ((env.single_observation_space, "observation"),
                        (env.observation_space, "observation"),
                        (env.single_action_space, "action"), (env.action_space, "action")):
        check = (passive_env_checker.check_observation_space if kind == "observation"
                 else passive_env_checker.check_action_space)
        check(space)
        env_checker.check_space_limit(space, kind)  # (warns on infinite bounds: none)
    env_checker.check_reset_return_info_deprecation(env)
    env_checker.check_seed_deprecation(env)
    env_checker.check_reset_seed_determinism(env)  # also np_random through super().reset
    env_checker.check_reset_options(env)
    env_checker.check_reset_return_type(env)
    obs, infos = passive_env_checker.env_reset_passive_checker(env, seed=0)
    passive_env_checker.check_obs(obs, env.observation_space, "reset")
    obs, *_ = env.step(env.action_space.sample())
    passive_env_checker.check_obs(obs, env.observation_space, "step")


def test_gymnasium_s_vector_wrappers_take_it():
    env = HMRCSGymVectorEnv(2, max_cycles=20)
    # (RescaleObservation's bounds as float32: Python floats make gymnasium warn that the
    # float32 space's precision is lowered)
    rescaled = RescaleObservation(RecordEpisodeStatistics(env), min_obs=np.float32(0),
                                  max_obs=np.float32(1))
    wrapped = DictInfoToList(ClipReward(NormalizeReward(NormalizeObservation(rescaled)),
                                        min_reward=-5.0, max_reward=5.0))
    obs, infos = wrapped.reset(seed=0)
    assert isinstance(infos, list) and len(infos) == 6 and "padding" in infos[5]
    wrapped.action_space.seed(0)
    ended = 0
    for _ in range(42):  # two episodes of 20 steps, each followed by its autoreset step
        obs, rewards, terminated, truncated, infos = wrapped.step(wrapped.action_space.sample())
        assert obs.shape == (6, env.single_observation_space.shape[0])
        assert np.isfinite(obs).all() and (np.abs(rewards) <= 5.0).all()
        ended += int(np.sum(truncated))
        if truncated.any():
            assert all("episode" in info for info in infos)
    assert ended == 12


# ---------------------------------------------------------------------------- episodes
def test_episode_statistics_are_the_raw_vector_env_s_robot_returns():
    """RecordEpisodeStatistics over the gymnasium view reports, per robot and world episode,
    the sum of that robot's rewards in HMRCSVectorEnv (auto-reset) with the same seeds and the
    same actions at each step of each episode, and the world's episode length; every
    observation is the raw env's, bit for bit. World 0 ends early (both robots collide),
    world 1's robot_0 collides while robot_1 goes on, world 2 picks random orders."""
    B, R, T = 3, 2, HEAD_ON["max_cycles"]
    rng = np.random.default_rng(0)
    orders = np.zeros((B, R, T), dtype=np.int64)  # orders[w, r, k]: k-th step of an episode
    orders[1, 1] = 1
    orders[2] = rng.integers(0, 3, size=(R, T))

    def policy(k):
        return orders[np.arange(B)[:, None], np.arange(R)[None, :], k[:, None]]

    raw = HMRCSVectorEnv(B, **HEAD_ON)
    obs, _ = raw.reset(seed=SEEDS)
    k, ret = np.zeros(B, dtype=int), np.zeros((B, R))
    seen = [[obs[w]] for w in range(B)]
    raw_episodes: list[list] = [[] for _ in range(B)]
    for _ in range(110):
        obs, rewards, _, _, infos = raw.step(policy(k))
        k += 1
        ret += rewards
        for w in range(B):
            seen[w].append(infos["final_observation"][w] if infos["_final"][w] else obs[w])
            if infos["_final"][w]:
                raw_episodes[w].append((ret[w].copy(), k[w], np.stack(seen[w])))
                ret[w], k[w], seen[w] = 0.0, 0, [obs[w]]

    env = RecordEpisodeStatistics(HMRCSGymVectorEnv(B, **HEAD_ON))
    obs, _ = env.reset(seed=SEEDS)
    k, pending = np.zeros(B, dtype=int), np.zeros(B, dtype=bool)
    seen = [[o] for o in obs.reshape(B, R, -1)]
    episodes: list[list] = [[] for _ in range(B)]
    for _ in range(110):
        acts = policy(np.minimum(k, T - 1))
        acts[pending] = rng.integers(0, 3, size=(pending.sum(), R))  # ignored: autoreset
        obs, rewards, terminated, truncated, infos = _step(env, acts)
        assert obs in env.observation_space
        o = obs.reshape(B, R, -1)
        done = (terminated | truncated).reshape(B, R)
        assert (done.all(axis=1) == done.any(axis=1)).all()  # a world's rows end together
        assert not (terminated & truncated).any()
        for w in range(B):
            if pending[w]:  # the autoreset step: the next episode's first observation
                assert not rewards.reshape(B, R)[w].any()
                k[w], seen[w] = 0, [o[w]]
                continue
            k[w] += 1
            seen[w].append(o[w])
            if done[w].all():
                stats = {key: v.reshape(B, R)[w] for key, v in infos["episode"].items()}
                assert infos["_episode"].reshape(B, R)[w].all()
                episodes[w].append((stats["r"], stats["l"], np.stack(seen[w])))
        pending = done.all(axis=1)

    assert [len(e) for e in episodes] == [4, 2, 2]
    for w in range(B):
        for (r, length, stack), (raw_r, raw_length, raw_stack) in zip(episodes[w],
                                                                      raw_episodes[w]):
            np.testing.assert_array_equal(r, raw_r)  # (float64 sums, in the same order)
            assert (length == raw_length).all()
            np.testing.assert_array_equal(stack, raw_stack)
    assert episodes[0][0][1].tolist() == [COLLIDES_ON] * R and episodes[1][0][1][0] == T
    assert sorted(env.length_queue) == [COLLIDES_ON] * 8 + [T] * 8


def test_next_step_autoreset_returns_the_next_episode_s_start_and_ignores_the_action():
    """On the step after a world ends its rows hold the first observation and infos of its
    next episode (those HMRCSVectorEnv.reset() gives after the first; the DDM's own info key
    included), reward 0 and no flags; the actions there change nothing."""
    kw = {**HEAD_ON, "human": "ddm"}
    envs = [HMRCSGymVectorEnv(2, **kw) for _ in range(2)]
    acts = np.array([[0, 0], [1, 1]])  # world 0 collides, world 1 goes round
    for env in envs:
        env.reset(seed=SEEDS[:2])
        for t in range(1, COLLIDES_ON + 1):
            obs, rewards, terminated, truncated, infos = _step(env, acts)
            assert terminated[:2].all() == (t == COLLIDES_ON) and not truncated.any()
            assert not terminated[2:].any()
    last = obs
    outs = [_step(env, [[a, a], [1, 1]]) for env, a in zip(envs, (0, 2))]  # world 0 ignores
    assert data_equivalence(outs[0], outs[1], exact=True)
    obs, rewards, terminated, truncated, infos = outs[0]
    assert not rewards[:2].any() and not terminated.any() and not truncated.any()
    assert rewards[2:].all()
    raw = HMRCSVectorEnv(2, auto_reset=False, **kw)
    raw.reset(seed=SEEDS[:2])
    next_obs, next_infos = raw.reset()  # each world's second episode
    np.testing.assert_array_equal(obs[:2], next_obs[0])
    assert not np.array_equal(obs[:2], last[:2])
    assert "ddm_evidence" in infos
    for key, arr in next_infos.items():
        assert data_equivalence(infos[key][:2], arr[0], exact=True), key
    assert not infos["robot_terminated"].any() and not infos["padding"].any()
    assert (envs[0].venv.engine.world.step_count == [0, COLLIDES_ON + 1]).all()


def test_an_autoreset_step_s_infos_are_those_of_a_reset():
    """The operator's info keys too: the DDM's evidence, non-zero when the episodes are cut
    (both robots asking for help, WT), reads as after a reset on the autoreset step."""
    kw = {**HEAD_ON, "human": "ddm", "max_cycles": 8}
    env = HMRCSGymVectorEnv(2, **kw)
    env.reset(seed=SEEDS[:2])
    for _ in range(8):
        _, _, _, truncated, infos = _step(env, np.full(4, 2))
    assert truncated.all() and (infos["ddm_evidence"] != 0).all()
    obs, _, _, _, infos = _step(env, np.full(4, 2))
    raw = HMRCSVectorEnv(2, auto_reset=False, **kw)
    raw.reset(seed=SEEDS[:2])
    next_obs, next_infos = raw.reset()
    np.testing.assert_array_equal(obs, next_obs.reshape(4, -1))
    for key, arr in next_infos.items():
        assert data_equivalence(infos[key], arr.reshape(4, *arr.shape[2:]), exact=True), key
    # a partial reset (no engine step in between) likewise
    env.reset(seed=SEEDS[:2])
    for _ in range(7):
        _step(env, np.full(4, 2))
    obs, infos = env.reset(options={"reset_mask": np.array([True, True, False, False])})
    np.testing.assert_array_equal(obs[:2], next_obs[0])
    for key, arr in next_infos.items():
        assert data_equivalence(infos[key][:2], arr[0], exact=True), key
    assert (infos["ddm_evidence"][2:] != 0).all()


def test_a_robot_that_terminates_before_its_world_pads_its_row_until_the_world_ends():
    env = RecordEpisodeStatistics(HMRCSGymVectorEnv(2, **HEAD_ON))
    twin = HMRCSGymVectorEnv(2, **HEAD_ON)
    env.reset(seed=SEEDS[:2])
    twin.reset(seed=SEEDS[:2])
    acts = np.array([[1, 1], [0, 1]])  # world 1's robot_0 (row 2) collides, robot_1 goes on
    total = np.float64(0.0)  # (as the wrapper sums: float64 += float32)
    T = HEAD_ON["max_cycles"]
    for t in range(1, T + 1):
        obs, rewards, terminated, truncated, infos = _step(env, acts)
        other = acts.copy()
        other[1, 0] = 2  # a different order for row 2: ignored once its robot stopped
        twin_out = _step(twin, other if t > COLLIDES_ON else acts)
        if t > COLLIDES_ON:
            assert data_equivalence(twin_out[:4], (obs, rewards, terminated, truncated),
                                    exact=True)
        total += rewards[2]
        assert infos["robot_terminated"].tolist() == [False, False, t >= COLLIDES_ON, False]
        assert infos["padding"].tolist() == [False, False, t > COLLIDES_ON, False]
        if t > COLLIDES_ON:
            assert rewards[2] == 0.0
        if t < T:
            assert not terminated.any() and not truncated.any()
    assert terminated.tolist() == [False, False, True, False]  # the collided robot
    assert truncated.tolist() == [True, True, False, True]  # the others: cut at max_cycles
    assert infos["episode"]["r"][2] == total
    assert infos["episode"]["l"].tolist() == [T] * 4
    obs, rewards, terminated, truncated, infos = _step(env, acts)  # autoreset
    assert not infos["robot_terminated"].any() and not rewards.any()


# ---------------------------------------------------------------------------- reset
def test_reset_options_and_partial_resets():
    env = HMRCSGymVectorEnv(3, max_cycles=50)
    full, _ = env.reset(seed=0)
    for options in (None, {}, {"reset_mask": np.ones(9, dtype=bool)}):
        obs, _ = env.reset(seed=0, options=options)
        np.testing.assert_array_equal(obs, full)
    for _ in range(10):
        before, *_ = _step(env, np.ones(9))
    mask = np.zeros(9, dtype=bool)
    mask[3:6] = True  # world 1
    obs, infos = env.reset(options={"reset_mask": mask})
    raw = HMRCSVectorEnv(3, auto_reset=False, max_cycles=50)
    raw.reset(seed=0)
    second, _ = raw.reset()  # the next child of each world's root
    np.testing.assert_array_equal(obs[3:6], second[1])
    np.testing.assert_array_equal(obs[~mask], before[~mask])
    assert infos["mode"][3:6].tolist() == [-1] * 3 and (infos["mode"][~mask] >= 0).all()
    assert env.venv.engine.world.step_count.tolist() == [10, 0, 10]
    obs, _ = env.reset(seed=0, options={"reset_mask": mask})  # world 1 from seed 0's root
    np.testing.assert_array_equal(obs[3:6], full[3:6])
    stats = RecordEpisodeStatistics(env)
    stats.reset(seed=0)
    _step(stats, np.zeros(9))
    stats.reset(options={"reset_mask": mask})  # (the wrapper's own partial reset too)
    assert stats.episode_lengths.tolist() == [1, 1, 1, 0, 0, 0, 1, 1, 1]


@pytest.mark.parametrize("options, match", [
    ({"seed": 1}, r"unknown key\(s\) \['seed'\]; the known ones are \['reset_mask'\]"),
    ("reset_mask", "options: expected None or a dict, got str"),
    ({"reset_mask": np.ones(4, dtype=bool)}, r"shape \(6,\), got bool \(4,\)"),
    ({"reset_mask": np.ones(6, dtype=int)}, r"bool array of shape \(6,\), got int64"),
    ({"reset_mask": np.zeros(6, dtype=bool)}, "selects no sub-env"),
    ({"reset_mask": np.array([1, 1, 0, 0, 0, 0], dtype=bool)},
     r"whole worlds .*world 0's rows 0..2 read \[True, True, False\]"),
])
def test_bad_reset_options_are_named(options, match):
    env = HMRCSGymVectorEnv(2, max_cycles=50)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)


def test_seeds_per_world_or_per_sub_env_and_their_errors():
    env = HMRCSGymVectorEnv(2, scenario="paper_experiment", max_cycles=30)
    per_world, _ = env.reset(seed=[3, 4])
    per_env, _ = env.reset(seed=[3, 3, 3, 4, 4, 4])  # gymnasium's list: one per sub-env
    np.testing.assert_array_equal(per_world, per_env)
    with pytest.raises(ValueError, match=r"world 1 has 4 \(robot_0\) and 5 \(robot_2\)"):
        env.reset(seed=[3, 3, 3, 4, 4, 5])
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="call reset"):
        HMRCSGymVectorEnv(2).reset(options={"reset_mask": np.array([1, 1, 1, 0, 0, 0], bool)})


def test_bad_actions_and_arguments_are_named():
    env = HMRCSGymVectorEnv(2, max_cycles=50)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6, dtype=np.int64))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\).*got int64 \(2, 3\).*reshape\(-1\)"):
        env.step(np.zeros((2, 3), dtype=np.int64))
    with pytest.raises(ValueError, match=r"integer array .*got float64 \(6,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match=r"integer array .*got bool"):
        env.step(np.zeros(6, dtype=bool))
    bad = np.zeros(6, dtype=np.int64)
    bad[4] = 3
    with pytest.raises(ValueError, match=r"sub-env 4 \(world 1 robot_1\) must be in \[0, 3\), "
                                         r"got 3"):
        env.step(bad)
    bad[4] = -1
    with pytest.raises(ValueError, match=r"sub-env 4 \(world 1 robot_1\)"):
        env.step(bad)
    for key in ("trace_worlds", "auto_reset"):
        with pytest.raises(TypeError, match=key):
            HMRCSGymVectorEnv(2, **{key: [0] if key == "trace_worlds" else True})


def test_the_same_seed_gives_the_same_arrays_bit_for_bit():
    def run(seed):
        env = HMRCSGymVectorEnv(2, scenario="paper_experiment", max_cycles=30)
        env.action_space.seed(1)
        out = [env.reset(seed=seed)]
        for _ in range(65):  # two episodes and their autoreset steps, and more
            out.append(env.step(env.action_space.sample()))
            assert out[-1][0] in env.observation_space
        return out

    first = run(3)
    assert data_equivalence(first, run(3), exact=True)
    assert not data_equivalence([o[0] for o in first], [o[0] for o in run(4)])


# ---------------------------------------------------------------------------- loops
def test_a_cleanrl_style_random_policy_loop():
    """CleanRL's PPO rollout, with a random policy and NEXT_STEP's autoreset step kept out
    of the batch."""
    envs = NormalizeObservation(RecordEpisodeStatistics(HMRCSGymVectorEnv(2, max_cycles=20)))
    num_steps, N = 64, envs.num_envs
    D = envs.single_observation_space.shape[0]
    obs_buf = np.zeros((num_steps, N, D), dtype=np.float32)
    actions = np.zeros((num_steps, N), dtype=np.int64)
    rewards = np.zeros((num_steps, N), dtype=np.float32)
    dones = np.zeros((num_steps, N), dtype=bool)
    valid = np.zeros((num_steps, N), dtype=bool)
    rng = np.random.default_rng(0)
    next_obs, _ = envs.reset(seed=1)
    autoreset = np.zeros(N, dtype=bool)
    returns, lengths = [], []
    for step in range(num_steps):
        obs_buf[step] = next_obs
        actions[step] = rng.integers(0, envs.single_action_space.n, size=N)  # the "policy"
        next_obs, reward, terminated, truncated, infos = envs.step(actions[step])
        rewards[step], dones[step], valid[step] = reward, terminated, ~autoreset
        autoreset = terminated | truncated
        if "episode" in infos:
            returns.extend(infos["episode"]["r"][infos["_episode"]])
            lengths.extend(infos["episode"]["l"][infos["_episode"]])
    assert np.isfinite(obs_buf).all()
    assert lengths == [20] * (3 * N)  # episodes end on steps 20, 41 and 62
    assert np.flatnonzero(~valid.all(axis=1)).tolist() == [20, 41, 62]  # autoreset steps
    assert not rewards[~valid].any() and not dones.any()
    np.testing.assert_allclose(sorted(returns), sorted(envs.env.return_queue))
