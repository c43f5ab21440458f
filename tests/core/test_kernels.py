"""The compiled kernels of the world's step equal the numpy formulas they replace, bit for bit
(values; the sign of a zero aside): each against its reference in :mod:`hmrcs_marl.reference`."""

import numpy as np
import pytest

from hmrcs_marl import reference
from hmrcs_marl._kernels import fuse_rows_then_2d, obstacle_rows, rows, sense_geometry


def _geometry(W, R, O, seed, exact):
    rng = np.random.default_rng(seed)
    est = rng.uniform(-4, 4, (W, R, 2))
    true = est if exact else est + rng.normal(0, 0.3, (W, R, 2))
    obstacles = rng.uniform(-4, 4, (O, 2))
    obstacles[0] = est[0, 0]  # an obstacle at a robot's estimate: d = 0 (the 1e-3 floor)
    detected = rng.random((O, W, R)) < 0.5
    return est, true, obstacles, detected


def _sense(est, true, obstacles, detected, exact, sensor_range=3.0, gain=1.5, influence=2.0,
           activation=1.5, robot_activation=1.2):
    W, R, _ = est.shape
    O, WR, C = len(obstacles), W * R, len(obstacles) + R
    cx, cy, cd = np.empty((3, C, WR))
    true_d = cd[:O] if exact else np.empty((O, WR))
    visible = np.empty((O, WR), dtype=bool)
    potential, nearest, nearest_detected = np.empty(WR), np.empty(WR), np.empty(WR)
    near, candidates = np.empty(WR, dtype=bool), np.empty(WR, dtype=np.int64)
    nearest_robot, nearest_visible = np.empty(WR), np.empty(WR)
    det = detected.reshape(O, WR).copy()
    ex, ey = np.ascontiguousarray(est.reshape(WR, 2).T)
    px, py = np.ascontiguousarray(true.reshape(WR, 2).T)
    sense_geometry(ex, ey, px, py, obstacles[:, 0].copy(), obstacles[:, 1].copy(), det,
                   sensor_range, gain, influence, activation, robot_activation, exact, cx, cy,
                   cd, true_d, visible, potential, nearest, nearest_detected, near, candidates,
                   nearest_robot, nearest_visible)
    return (cx, cy, cd, true_d, visible, potential, nearest, det, nearest_detected, near,
            candidates, nearest_robot, nearest_visible)


@pytest.mark.parametrize("O", [3, 8, 13, 21])  # sequential sum; 8 running sums; + the rest
@pytest.mark.parametrize("exact", [True, False])
def test_sense_geometry_equals_numpy(O, exact):
    W, R = 5, 3
    est, true, obstacles, detected = _geometry(W, R, O, O, exact)
    (cx, cy, cd, true_d, visible, potential, nearest, det, nearest_detected, near,
     candidates, nearest_robot, nearest_visible) = _sense(est, true, obstacles, detected, exact)
    want = reference.sensing(est, true, obstacles, detected.transpose(1, 2, 0), 3.0, 1.5, 2.0,
                             1.5, 1.2)
    om = lambda a: a.reshape(-1, W, R).transpose(1, 2, 0)  # noqa: E731  [O, WR] → [W, R, O]
    assert np.array_equal(om(cx[:O]), want.obstacle_dx)
    assert np.array_equal(om(cy[:O]), want.obstacle_dy)
    assert np.array_equal(om(cd[:O]), want.obstacle_distance)
    assert np.array_equal(om(true_d), want.true_obstacle_distance)
    assert np.array_equal(om(det), want.detected)
    assert np.array_equal(om(visible), want.visible)
    assert np.array_equal(nearest.reshape(W, R), want.min_distance)
    assert np.array_equal(nearest_detected.reshape(W, R), want.nearest_detected)
    assert np.array_equal(nearest_visible.reshape(W, R), want.nearest_visible)
    assert np.isfinite(want.nearest_visible).any()
    assert np.array_equal(near.reshape(W, R), want.near_obstacle) and want.near_obstacle.any()
    assert not want.near_obstacle.all()
    # eq 10 in numpy's order, bit for bit (the reference sums a contiguous row)
    assert np.array_equal(potential.reshape(W, R), want.potential)
    assert want.potential.any()
    # the robots as candidates: p̂_i − p̂_j, inf for a robot and itself
    assert np.array_equal(om(cd[O:]), want.robot_distance)  # [W, R, R]: [w, i, j]
    assert np.array_equal(nearest_robot.reshape(W, R), want.nearest_robot)
    assert np.array_equal(candidates.reshape(W, R), want.candidates) and want.candidates.any()


@pytest.mark.parametrize("k", [1, 3, 12])
def test_obstacle_rows_equal_the_stable_numpy_selection(k):
    W, R, O = 40, 3, 8
    est, true, obstacles, detected = _geometry(W, R, O, 7, True)
    cx, cy, cd, *_ = _sense(est, true, obstacles, detected, True)
    C = O + R
    cx, cy, cd = (a.reshape(C, W, R) for a in (cx, cy, cd))
    cd[2, :20] = cd[5, :20] = 1.0  # ties, broken by candidate index
    det = detected | (np.arange(O)[:, None, None] % 2 == 0)
    needs = np.random.default_rng(1).random((W, R)) < 0.8
    d_safe = np.concatenate([np.full(O, 1.0), np.full(R, 0.6)])
    kk = min(k, C)
    out = np.full((4, W, R, kk), np.nan)
    candidates = ((cd[:O] < 2.5) & det).sum(0) + (cd[O:] < 1.2).sum(0)  # as sense_geometry's
    assert (candidates == 0).any()
    flat = out.reshape(4, W * R, kk)
    count = obstacle_rows(*(a.reshape(-1, W * R) for a in (cx, cy, cd, det)),
                          candidates.reshape(-1), needs.reshape(-1), 2.5, 1.2, d_safe, 0.7,
                          *flat).reshape(W, R)
    want = reference.obstacle_rows(cx, cy, cd, det, needs, 2.5, 1.2, d_safe, 0.7, kk)
    assert np.array_equal(count, want[0]) and count.max() >= min(kk, 2) and not count[~needs].any()
    rows = count > 0  # (undefined elsewhere)
    for got, ref in zip(out, want[1:]):
        assert np.array_equal(got[rows], ref[rows])


def test_fuse_rows_then_2d_equals_fuse_planar():
    rng = np.random.default_rng(4)
    W, R, k = 50, 3, 3
    angle = rng.uniform(-np.pi, np.pi, (W, R, k))
    angle[:10, :, 1] = angle[:10, :, 0]  # parallel rows: a singular stack
    angle[10:20, :, 1] = angle[10:20, :, 0] + 1e-4  # nearly parallel: damped
    row_x, row_y = np.cos(angle), np.sin(angle)
    sigma = rng.normal(0, 0.5, (W, R, k))
    vel_x, vel_y = row_x * sigma, row_y * sigma
    count = rng.integers(1, k + 1, (W, R))
    for a in (row_x, row_y, vel_x, vel_y):
        a[np.arange(k) >= count[..., None]] = 0.0  # inactive rows are zero
    has_2d = rng.random((W, R)) < 0.8
    v2d = rng.normal(0, 0.3, (W, R, 2)) * has_2d[..., None]
    fused = rng.random((W, R)) < 0.9
    v = v2d.copy()
    WR = W * R
    fuse_rows_then_2d(count.reshape(WR), *(a.reshape(WR, k) for a in (row_x, row_y, vel_x,
                                                                       vel_y)),
                      fused.reshape(WR), has_2d.reshape(WR), v.reshape(WR, 2))
    # reference: fuse_planar on [W, R, k + 1] slots (rows, then the 2-D task)
    want = reference.fuse_rows_then_2d(count, row_x, row_y, vel_x, vel_y, has_2d, v2d)
    assert np.array_equal(v[fused], want[fused])
    assert np.array_equal(v[~fused], v2d[~fused])  # unmarked robots untouched
    assert not np.array_equal(v[fused], v2d[fused])


def test_observations_equal_the_numpy_layout():
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    env = HMRCSVectorEnv(6, scenario="paper_sim", human="scripted")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(400):  # near the first obstacles: some visible, some not
        obs, *_ = env.step(rng.integers(0, env.single_action_space.n, (6, env.num_robots)))
    eng, w = env.engine, env.engine.world
    blk, rng_s = eng._block, eng.scenario.sensing.sensor_range
    want = np.empty_like(obs)
    want[..., blk["position"]] = w.est_position
    want[..., blk["potential"].start] = w.potential
    want[..., blk["obstacle_distance"]] = np.where(w.obstacle_visible, w.obstacle_distance,
                                                   rng_s)
    want[..., blk["tracking_error"]] = w.tracking_error
    want[..., blk["time"].start] = np.minimum(w.time / eng.scenario.scenario.horizon, 1.0)[:, None]
    want[..., blk["mode"]] = np.eye(len(eng.scenario.mode_names))[eng.prev_mode]
    R = env.num_robots
    others = np.minimum(w.robot_distance[:, ~np.eye(R, dtype=bool)], rng_s)
    want[..., blk["robot_distance"]] = others.reshape(6, R, R - 1)
    assert np.array_equal(eng.observations(), want)  # (inside the bounds: no clip)
    assert w.obstacle_visible.any() and not w.obstacle_visible.all()
    # outside the bounds, position, potential and tracking error are clipped to them
    w.est_position[0, 0] = [1e9, -1e9]
    w.potential[0, 1] = 1e30
    w.tracking_error[0, 2] = [-1e9, 1e9]
    obs = eng.observations()
    low, high = eng.obs_low, eng.obs_high
    assert obs[0, 0, 0] == high[0] and obs[0, 0, 1] == low[1]
    assert obs[0, 1, blk["potential"].start] == high[blk["potential"].start]
    e = blk["tracking_error"].start
    assert obs[0, 2, e] == low[e] and obs[0, 2, e + 1] == high[e + 1]
    assert ((obs >= low) & (obs <= high)).all()
    assert np.array_equal(obs[1:], want[1:])


def test_the_observation_kernel_takes_its_offsets_from_the_layout():
    from hmrcs_marl.config import load_scenario
    from hmrcs_marl.envs._observations import (
        OBSERVATION_BLOCKS,
        observation_layout,
        observation_offsets,
    )

    sc = load_scenario("paper_sim")
    layout = observation_layout(sc)
    offsets = observation_offsets(layout)
    sizes = dict((name, size) for name, size, _ in layout)
    assert offsets[-1] == sum(sizes.values()) == 21
    assert [int(b) for b in np.diff(offsets)] == [sizes[n] for n in OBSERVATION_BLOCKS]
    with pytest.raises(ValueError, match="observation layout: expected blocks"):
        observation_offsets(layout[::-1])


def test_task_velocity_2d_equals_the_task_formulas():
    from hmrcs_marl._kernels import task_velocity_2d
    from hmrcs_marl.config import load_scenario
    from hmrcs_marl.world import BANK_TASKS, World

    world = World(load_scenario("paper_sim"), 8)
    world.reset()
    rng = np.random.default_rng(5)
    world.hold_anchor = rng.normal(size=(8, 3, 2))
    ref_pos, ref_vel = rng.normal(size=(8, 3, 2)), rng.normal(size=(8, 3, 2))
    slot = rng.integers(0, 5, (8, 3))
    g = world.scenario.gains
    v = np.full((8, 3, 2), np.nan)
    task_velocity_2d(slot.reshape(-1), *(a.reshape(-1, 2) for a in (
        world.desired_velocity, world.tracking_error, world.est_position, world.hold_anchor,
        ref_pos, ref_vel)), g.motion, g.hold, g.human, g.memory, rows(v))
    want = reference.task_velocity_2d(slot, world.desired_velocity, world.tracking_error,
                                      world.est_position, world.hold_anchor, ref_pos, ref_vel,
                                      g.motion, g.hold, g.human, g.memory)
    assert np.array_equal(v, want)
    assert len(np.unique(slot)) == 5
    assert BANK_TASKS == ("null", "motion", "hold", "human", "memory")


@pytest.mark.parametrize("disturbed", [False, True])
def test_integrate_equals_numpy(disturbed):
    from hmrcs_marl._kernels import integrate

    rng = np.random.default_rng(6)
    W, R, max_speed, alpha, dt = 10, 3, 0.5, 0.3, 0.05
    v_d = rng.normal(0, 0.6, (W, R, 2))  # some above the speed limit
    v_d[0, 0] = 0.0
    velocity, position = rng.normal(0, 0.3, (W, R, 2)), rng.normal(size=(W, R, 2))
    alive = rng.random((W, R)) < 0.8
    w = rng.normal(0, 0.02, (W, R, 2)) if disturbed else np.empty((0, 0, 2))
    want_v, want_p = reference.integrate(v_d, alive, w if disturbed else None, max_speed,
                                         alpha, dt, velocity, position)
    speed = np.sqrt(v_d[..., 0] ** 2 + v_d[..., 1] ** 2)
    new_position = np.empty_like(position)
    integrate(v_d.reshape(-1, 2), alive.reshape(-1), w.reshape(-1, 2), max_speed, alpha, dt,
              rows(velocity), position.reshape(-1, 2), rows(new_position))
    assert np.array_equal(velocity, want_v) and np.array_equal(new_position, want_p)
    assert (speed > max_speed).any() and not alive.all()


@pytest.mark.parametrize("exact", [True, False])
def test_motion_reference_equals_numpy(exact):
    from hmrcs_marl._kernels import motion_reference

    rng = np.random.default_rng(8)
    W, R, horizon = 7, 3, 10.0
    time = np.linspace(8.0, 12.0, W)  # before, at and after the horizon
    offset, velocity = rng.normal(size=(R, 2)), rng.normal(size=(R, 2))
    est, true = rng.normal(size=(W, R, 2)), rng.normal(size=(W, R, 2))
    dp, dv, te = np.empty((3, W, R, 2))
    di, tte = np.empty((W, R)), np.full((W, R), np.nan)
    motion_reference(time, horizon, offset, velocity, rows(est), rows(true), exact, rows(dp),
                     rows(dv), rows(te), rows(di), rows(tte))
    want_dp, want_dv, want_te, want_di, want_tte = reference.motion_task(
        time, horizon, offset, velocity, est, true)
    assert np.array_equal(dp, want_dp) and np.array_equal(dv, want_dv)
    assert np.array_equal(te, want_te) and (dv[-1] == 0).all() and (dv[0] != 0).all()
    assert np.array_equal(di, want_di)
    assert np.isnan(tte).all() if exact else np.array_equal(tte, want_tte)


def test_update_counters_and_distress_clock_equal_numpy():
    from hmrcs_marl._kernels import update_counters
    from hmrcs_marl.metrics import distress_clock

    rng = np.random.default_rng(9)
    W, R = 12, 3
    alive, collided = rng.random((W, R)) < 0.8, rng.random((W, R)) < 0.3
    error, position = rng.random((W, R)), rng.normal(0, 0.4, (W, R, 2))
    target, time = np.zeros((R, 2)), np.arange(W) * 0.05
    ttt = np.where(rng.random((W, R)) < 0.5, 1.0, np.nan)
    counts = [np.zeros((W, R), np.int64), rng.random((W, R)), rng.random((W, R)),
              np.zeros((W, R), np.int64), ttt.copy()]
    before_sum, before_max = counts[1].copy(), counts[2].copy()
    open_since = np.where(rng.random((W, R)) < 0.5, rng.random((W, R)) * 0.1, np.nan)
    unanswered = rng.random((W, R))
    want = reference.update_counters(alive, collided, error, position, target, time, open_since,
                                     *counts, unanswered)
    want_unanswered = want[-1]
    update_counters(alive.reshape(-1), collided.reshape(-1), error.reshape(-1),
                    rows(position), target, time, rows(open_since),
                    *(rows(c) for c in counts), rows(unanswered))
    assert np.array_equal(unanswered, want_unanswered)
    assert (want_unanswered[alive] > 0).any() and (want_unanswered[alive] == 0).any()
    for got, ref in zip(counts, want[:5]):
        assert np.array_equal(got, ref, equal_nan=True)
    e = np.where(alive, error, 0.0)
    at = np.sqrt(position[..., 0] ** 2 + position[..., 1] ** 2) < 0.5
    assert (e > before_max).any() and (np.isnan(ttt) & at).any() and before_sum.any()
    # the clock
    t = time
    since = np.where(rng.random((W, R)) < 0.5, 0.2, np.nan)
    in_distress, takes, under = (rng.random((W, R)) < p for p in (0.6, 0.3, 0.3))
    want_wait, want_since = reference.distress_clock(t, in_distress, takes, under, since)
    wait = np.empty((W, R))
    distress_clock(t, in_distress.reshape(-1), takes.reshape(-1), under.reshape(-1),
                   rows(since), rows(wait))
    assert np.array_equal(wait, want_wait, equal_nan=True)
    assert np.array_equal(since, want_since, equal_nan=True)
    assert not np.isnan(want_wait).all() and not np.isnan(want_since).all()


def test_rows_is_a_view_or_an_error():
    a = np.zeros((4, 3, 2))
    rows(a)[5] = 1.0  # world 1, robot 2
    assert a[1, 2].tolist() == [1.0, 1.0] and a.sum() == 2.0
    with pytest.raises(ValueError):
        rows(np.zeros((3, 4, 2)).transpose(1, 0, 2))  # no view merges these axes


def test_detour_velocity_equals_the_numpy_formula():
    from hmrcs_marl.human_models.composed import unit
    from hmrcs_marl.human_models.scripted import DetourControl

    rng = np.random.default_rng(10)
    n, O, speed, clearance, band, push_gain = 200, 6, 0.6, 1.0, 0.5, 2.0
    obstacles = rng.uniform(-2, 2, (O, 2))
    position = rng.uniform(-2.5, 2.5, (n, 2))
    position[0] = obstacles[0]  # on an obstacle: d = 0
    desired = position + rng.normal(0, 2, (n, 2))
    desired[1] = position[1]  # already there: no direction
    visible = rng.random((n, O)) < 0.7
    # the formula (as it was written in numpy)
    v = speed * unit(desired - position)
    rx, ry = position[:, 0, None] - obstacles[:, 0], position[:, 1, None] - obstacles[:, 1]
    d = np.sqrt(rx * rx + ry * ry)
    d_pos = np.maximum(d, 1e-9)
    nx, ny = rx / d_pos, ry / d_pos
    near = visible & (d < clearance + band)
    w = np.where(near, np.clip((clearance + band - d) / band, 0.0, 1.0), 0.0)
    wi = w * np.minimum(v[:, 0, None] * nx + v[:, 1, None] * ny, 0.0)
    push = np.where(near & (d < clearance), push_gain * (clearance - d), 0.0)

    def in_order(x):  # Σ over obstacles in index order
        out = x[:, 0].copy()
        for j in range(1, O):
            out += x[:, j]
        return out

    v = v - np.stack([in_order(wi * nx), in_order(wi * ny)], -1)
    v = v + np.stack([in_order(push * nx), in_order(push * ny)], -1)
    want = v * np.minimum(1.0, speed / np.maximum(np.sqrt((v * v).sum(-1, keepdims=True)),
                                                  1e-12))
    control = DetourControl(speed, clearance, band, push_gain)
    control.speed, control.clearance = speed, clearance
    got = control._velocity(position, desired, visible, obstacles)
    assert np.array_equal(got, want)
    assert (push > 0).any() and (wi < 0).any() and (got[1] == 0).all()


def test_hold_anchor_and_reward_kernels_equal_numpy():
    from hmrcs_marl._kernels import latch_hold_anchor, tracking_safety_reward

    rng = np.random.default_rng(11)
    W, R, M = 20, 3, 5
    hold_modes = np.array([False, True, False, True, False])
    mode, previous = rng.integers(0, M, (W, R)), rng.integers(0, M, (W, R))
    position, anchor = rng.normal(size=(W, R, 2)), rng.normal(size=(W, R, 2))
    entering = hold_modes[mode] & ~(hold_modes[previous] & (mode == previous))
    want = reference.latch_hold_anchor(hold_modes, mode, previous, position, anchor)
    latch_hold_anchor(hold_modes, mode.reshape(-1), previous.reshape(-1),
                      position.reshape(-1, 2), rows(anchor))
    assert np.array_equal(anchor, want) and entering.any() and not entering.all()
    error, nearest = rng.uniform(0, 3, (W, R)), rng.uniform(0, 2, (W, R))
    out = np.empty((W, R))
    tracking_safety_reward(error.reshape(-1), nearest.reshape(-1), 0.05, 15.0, 0.1, 1.0, 12.0,
                           rows(out))
    want = reference.tracking_safety_reward(error, nearest, 0.05, 15.0, 0.1, 1.0, 12.0)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)  # (numpy may use its own tanh)


def test_distress_and_apply_command_equal_the_numpy_engine_step():
    """The engine's question and its reading of the answer, against the numpy steps they
    replace (the engine's code before it was compiled)."""
    from hmrcs_marl._kernels import apply_command, distress
    from hmrcs_marl.human_models.base import HUMAN, MEMORY
    from hmrcs_marl.metrics import DistressClock

    rng = np.random.default_rng(12)
    W, R, K, ht, kt = 40, 3, 3, 3, 4
    help_mask = np.array([False, False, True])
    actions = rng.integers(0, K, (W, R))
    alive, near, under = (rng.random((W, R)) < p for p in (0.9, 0.5, 0.3))
    info = rng.uniform(0.0, 4.0, (W, R))
    want_help, want_distress = reference.distress(actions, help_mask, alive, info, 2.0, near,
                                                  under)
    help_requested, in_distress = np.empty((2, W, R), dtype=bool)
    distress(actions, help_mask, alive, info, 2.0, near, under, help_requested, in_distress)
    assert np.array_equal(help_requested, want_help) and np.array_equal(in_distress,
                                                                         want_distress)
    # the answer
    status = rng.integers(0, 4, (W, R)).astype(np.int8)
    prev_mode = rng.integers(-1, 5, (W, R))
    time = np.arange(W) * 0.05
    clock = DistressClock((W, R))
    clock.since[:] = np.where(rng.random((W, R)) < 0.5, 0.01, np.nan)
    failed = rng.random((W, R)) < 0.3
    counters = [rng.integers(0, 5, (W, R)) for _ in range(4)]
    waiting, last_wait = rng.random((W, R)), np.where(rng.random((W, R)) < 0.5, 1.0, np.nan)
    # reference (numpy), on copies
    ref = reference.apply_command(status, HUMAN, MEMORY, actions, want_distress, under, alive,
                                  prev_mode, time, ht, kt, failed, clock.since, counters,
                                  waiting, last_wait)
    takes, mode, wait, started = ref["takes"], ref["mode"], ref["wait"], ref["started"]
    switched, want_status, want_counters = ref["switched"], ref["status"], ref["counters"]
    want_waiting, want_last = ref["takeover_waiting_s"], ref["last_wait"]
    out = {k: np.empty((W, R), dtype=bool) for k in ("takes", "started", "switched")}
    got_mode, got_wait = np.empty((W, R), dtype=np.int64), np.empty((W, R))
    got_status = np.empty((W, R), dtype=np.int8)
    n = apply_command(status, HUMAN, MEMORY, actions, in_distress, under, alive, prev_mode,
                      time, ht, kt, failed, clock.since, out["takes"], got_mode, got_wait,
                      out["started"], out["switched"], got_status, *counters, waiting,
                      last_wait)
    assert n == started.sum() > 0
    for got, want in ((out["takes"], takes), (got_mode, mode), (out["started"], started),
                      (out["switched"], switched), (got_status, want_status),
                      *zip(counters, want_counters)):
        assert np.array_equal(got, want)
    assert np.array_equal(got_wait, wait, equal_nan=True)
    assert np.array_equal(clock.since, ref["since"], equal_nan=True)
    assert waiting.tobytes() == want_waiting.tobytes()
    assert np.array_equal(last_wait, want_last, equal_nan=True)
    # a status out of range: refused before anything is written
    before = [a.copy() for a in counters]
    bad = status.copy()
    bad[3, 1] = 7
    assert apply_command(bad, HUMAN, MEMORY, actions, in_distress, under, alive, prev_mode,
                         time, ht, kt, failed, clock.since, out["takes"], got_mode, got_wait,
                         out["started"], out["switched"], got_status, *counters, waiting,
                         last_wait) == -1
    assert all(np.array_equal(a, b) for a, b in zip(counters, before))


def test_after_step_and_collide_equal_numpy():
    from hmrcs_marl._kernels import after_step, collide, update_counters

    rng = np.random.default_rng(13)
    W, R = 30, 3
    was_alive, was_collided, collided = (rng.random((W, R)) < p for p in (0.9, 0.1, 0.3))
    collided |= was_collided
    mode, prev_mode = rng.integers(0, 5, (W, R)), rng.integers(-1, 5, (W, R))
    d = rng.uniform(0.0, 3.0, (W, R))
    d[0, 0] = np.nan
    counter_min = rng.uniform(0.0, 3.0, (W, R))
    counter_min[1, 1] = np.nan
    want_crashed, want_prev, want_min = reference.after_step(was_alive, was_collided, collided,
                                                             mode, prev_mode, d, counter_min)
    error, position = rng.random((W, R)), rng.normal(0, 0.4, (W, R, 2))
    target, time = np.zeros((R, 2)), np.arange(W) * 0.05
    since = np.where(rng.random((W, R)) < 0.5, 0.01, np.nan)

    def counters():
        r = np.random.default_rng(3)
        return [np.zeros((W, R), np.int64), r.random((W, R)), r.random((W, R)),
                np.zeros((W, R), np.int64), np.full((W, R), np.nan), r.random((W, R))]

    want = counters()
    update_counters(was_alive.reshape(-1), collided.reshape(-1), error.reshape(-1),
                    rows(position), target, time, since.reshape(-1),
                    *(a.reshape(-1) for a in want))
    got = counters()
    crashed, prev_out = np.empty((W, R), dtype=bool), np.empty((W, R), dtype=np.int64)
    after_step(was_alive, was_collided, collided, mode, prev_mode, crashed, prev_out, d,
               counter_min, error, position, target, time, since, *got)
    assert np.array_equal(crashed, want_crashed) and crashed.any()
    assert np.array_equal(prev_out, want_prev)
    assert np.array_equal(counter_min, want_min, equal_nan=True)
    assert np.isnan(counter_min[0, 0]) and np.isnan(counter_min[1, 1])
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(got, want))
    # collide: contact with an obstacle or another robot, for the robots alive; stop them
    d_o, d_r = rng.uniform(0.0, 2.0, (2, W, R))
    for terminate in (False, True):
        c, a = was_collided.copy(), was_alive.copy()
        want_c, want_a = reference.collide(d_o, d_r, 0.5, 0.4, terminate, c, a)
        collide(d_o, d_r, 0.5, 0.4, terminate, c, a)
        assert np.array_equal(c, want_c) and np.array_equal(a, want_a)
        assert (want_c & ~was_collided).any()
