"""The spatial index's kernels (hmrcs_marl._neighbours) against the dense ones they replace.

End to end, tests/core/test_spatial_index.py runs whole episodes both ways; here each kernel meets
its reference on random geometry, including what episodes rarely reach: robots far from
every obstacle and robot (the ring search), queries outside the grid, lists that overflow.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmrcs_marl._kernels import obstacle_rows, obstacle_rows_list, sense_geometry
from hmrcs_marl._neighbours import build_grid, ring_min, sense_grid


@pytest.mark.parametrize("seed", range(6))
def test_ring_min_is_the_exact_nearest(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    xs, ys = rng.uniform(-50, 50, n), rng.uniform(-20, 20, n)
    xs[: n // 4] = np.round(xs[: n // 4] / 3.0) * 3.0  # on cell boundaries
    x0, y0, h, nx, ny, start, items = build_grid(xs, ys, 3.0)
    mask = rng.random((n, 1)) < 0.5
    for q in rng.uniform(-150, 150, (40, 2)):  # inside and far outside the grid
        d = np.sqrt((q[0] - xs) ** 2 + (q[1] - ys) ** 2)
        assert ring_min(q[0], q[1], xs, ys, x0, y0, h, nx, ny, start, items, mask, 0, False,
                        -1) == d.min()
        want = np.where(mask[:, 0], d, np.inf).min()
        assert ring_min(q[0], q[1], xs, ys, x0, y0, h, nx, ny, start, items, mask, 0, True,
                        -1) == want
        skip = int(np.argmin(d))
        assert ring_min(q[0], q[1], xs, ys, x0, y0, h, nx, ny, start, items, mask, 0, False,
                        skip) == np.delete(d, skip).min(initial=np.inf)


def _scene(rng, W, R, O, exact):
    """Random robots (some far from everything) and obstacles, a random latch."""
    obstacles = rng.uniform(0, 20, (O, 2))
    est = rng.uniform(-2, 22, (W, R, 2))
    est[:, 0] += 200.0  # one robot per world far from all obstacles and robots
    true = est if exact else est + rng.normal(0, 0.3, est.shape)
    detected = rng.random((O, W * R)) < 0.5
    return obstacles, est.reshape(W * R, 2), true.reshape(W * R, 2), detected


@pytest.mark.parametrize("exact", [True, False])
@pytest.mark.parametrize("O", [0, 5, 8, 37])
@pytest.mark.parametrize("capacity", [1, 64])
def test_sense_grid_equals_sense_geometry(exact, O, capacity):
    rng = np.random.default_rng(O + 10 * exact)
    W, R = 3, 12
    WR = W * R
    obstacles, est, true, detected = _scene(rng, W, R, O, exact)
    ox, oy = obstacles[:, 0].copy(), obstacles[:, 1].copy()
    radii = (3.0, 1.0, 2.2, 2.2, 1.2)  # sensor range, gain, d_o, activation, robot activation
    ex, ey = est[:, 0].copy(), est[:, 1].copy()
    px, py = (ex, ey) if exact else (true[:, 0].copy(), true[:, 1].copy())
    # the dense reference
    g = np.empty((3, O + R, WR))
    true_d = g[2, :O] if exact else np.empty((O, WR))
    vis = np.empty((O, WR), dtype=bool)
    dense = np.empty((5, WR))  # potential, nearest true, nearest detected, robot, visible
    near, cand = np.empty(WR, dtype=bool), np.empty(WR, dtype=np.int64)
    det_dense = detected.copy()
    sense_geometry(ex, ey, px, py, ox, oy, det_dense, *radii, exact, g[0], g[1], g[2], true_d,
                   vis, dense[0], dense[1], dense[2], near, cand, dense[3], dense[4])
    # the grid, repeated with room as the world does while a list overflows
    x0, y0, h, nx, ny, start, items = build_grid(ox, oy, 3.0)
    grid = np.array([x0, y0, h, nx, ny], dtype=float)
    K = capacity
    while True:
        out = np.empty((6, WR))
        near_g, cand_g = np.empty(WR, dtype=bool), np.empty(WR, dtype=np.int64)
        lists = (np.empty(WR, dtype=np.int64), np.empty((WR, K), dtype=np.int64),
                 np.empty((WR, K)), np.empty((WR, K)), np.empty((WR, K)))
        nb_vis = np.empty((WR, K), dtype=bool)
        det_grid = detected.copy()
        known = detected.sum(axis=0)
        longest = sense_grid(ex, ey, px, py, R, ox, oy, grid, start, items, det_grid, known,
                             *radii,
                             3.0, exact, out[0], out[1], out[2], near_g, cand_g, out[3], out[4],
                             out[5], *lists, nb_vis)
        if longest <= K:
            break
        K = 2 * longest
    assert capacity == 64 or O == 0 or K > capacity  # (the overflow path ran)
    assert np.array_equal(det_grid, det_dense)
    assert np.array_equal(known, det_dense.sum(axis=0))  # (kept up to date)
    for a, b in ((out[0], dense[0]), (out[1], dense[1]), (out[2], dense[2]), (out[3], dense[3]),
                 (out[5], dense[4]), (near_g, near), (cand_g, cand)):
        assert a.tobytes() == b.tobytes()
    assert np.isinf(dense[3]).sum() == 0 and np.isfinite(dense[1]).all() == (O > 0)
    if not exact:  # the nearest robot's true distance, by the ring search
        d = np.sqrt(((true.reshape(W, R, 1, 2) - true.reshape(W, 1, R, 2)) ** 2).sum(-1))
        d[:, np.arange(R), np.arange(R)] = np.inf
        assert np.array_equal(out[4], d.min(-1).reshape(WR))
    # each list: every candidate within the search radius, by index, with the dense geometry
    count, c, x, y, dd = lists
    for i in range(WR):
        want = np.flatnonzero(g[2, :, i] <= 3.0)
        assert np.array_equal(c[i, :count[i]], want)
        for col, arr in ((x, g[0]), (y, g[1]), (dd, g[2])):
            assert col[i, :count[i]].tobytes() == arr[want, i].tobytes()
        obstacle = want < O
        assert np.array_equal(nb_vis[i, :count[i]][obstacle], vis[want[obstacle], i])
    # the avoidance rows from the lists equal the dense ones
    needs = np.ones(WR, dtype=bool)
    safe = np.concatenate([np.full(O, 1.8), np.full(R, 0.8)])
    rows_dense = np.zeros((4, WR, 2))
    rows_list = np.zeros((4, WR, 2))
    n_dense = obstacle_rows(g[0], g[1], g[2], det_dense, cand, needs, 2.2, 1.2, safe, 5.0,
                            *rows_dense)
    n_list = obstacle_rows_list(count, c, x, y, dd, O, det_grid, cand_g, needs, 2.2, 1.2, safe,
                                5.0, *rows_list)
    assert np.array_equal(n_dense, n_list) and n_dense.any()
    for i in range(WR):
        assert rows_dense[:, i, :n_dense[i]].tobytes() == rows_list[:, i, :n_list[i]].tobytes()


def test_a_pair_view_acts_as_the_dense_array():
    """Operators, numpy functions, ndarray methods and keys give the dense arrays' values."""
    from hmrcs_marl.config import load_scenario
    from hmrcs_marl.human_models.scripted import DetourControl
    from hmrcs_marl.world import PairView, World

    sc = load_scenario("fleet_100")
    grid, dense = World(sc, 2), World(sc.replace(sensing__index="dense"), 2)
    assert (grid.index, dense.index) == ("grid", "dense")
    for w in (grid, dense):
        w.reset()
    vis, dist = grid.obstacle_visible, grid.obstacle_distance
    assert isinstance(vis, PairView) and isinstance(dist, PairView)
    d_vis, d_dist = dense.obstacle_visible, dense.obstacle_distance
    mask = np.zeros((2, 100), dtype=bool)
    mask[1, ::7] = True
    for got, want in (
            (dist < 3.0, d_dist < 3.0), (dist * 2, d_dist * 2), (~vis, ~d_vis),
            (vis & True, d_vis & True),
            (np.where(vis, dist, np.inf), np.where(d_vis, d_dist, np.inf)),
            (dist.min(-1), d_dist.min(-1)), (dist.reshape(-1, 300), d_dist.reshape(-1, 300)),
            (dist.T, d_dist.T), (vis.sum(), d_vis.sum()), (dist.astype(np.float32),
                                                          d_dist.astype(np.float32)),
            (dist[(mask.tolist(), 3)], d_dist[(mask.tolist(), 3)]), (dist[1, -1], d_dist[1, -1]),
            (grid.robot_distance[mask], dense.robot_distance[mask])):
        got, want = np.asarray(got), np.asarray(want)
        assert got.shape == want.shape and got.tobytes() == want.tobytes()
    assert dist.size == d_dist.size and vis.dtype == bool and dist.ndim == 3
    # a user's human model that reads the whole arrays (the scripted detour over every robot)
    detour = DetourControl()
    detour.reset(sc, 2, 100, None)

    class S:  # the situation's fields the detour reads
        position, desired_position = grid.est_position, grid.desired_position
        obstacle_visible, obstacle_positions = vis, grid.obstacles

    v = detour.velocity(S)
    S.obstacle_visible = d_vis
    assert v.tobytes() == detour.velocity(S).tobytes()
