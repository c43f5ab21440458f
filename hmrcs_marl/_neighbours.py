"""The spatial index of the world's sensing: a uniform grid, so that a robot measures only the
obstacles and robots near it (``[sensing] index = "grid"``; :class:`hmrcs_marl.world.World`).

The dense sensing (:func:`hmrcs_marl._kernels.sense_geometry`) measures every obstacle and
every other robot from every robot: ``O(R · (O + R))`` per world and step. Everything the step
needs from a pair is *local*: the potential of eq 10 (within ``d_o``), the detections (within
the sensor range), the avoidance rows (within the activation radii), the visible obstacles
and the robots of the ``nearest`` observation (within the sensor range). So the grid pass
lists, per robot, the candidates within the **search radius** ``r_s`` = the largest of those
radii, found through cell lists:

* the obstacles' grid is built once (they are static); each robot's ``r_s`` box covers a few
  cells (cells are ``r_s`` wide unless the scene's box would need more than ``4·n + 16``
  cells for its ``n`` points, then wider);
* the robots' grid is rebuilt every step, per world, over the estimated positions (a counting
  sort, ``O(R)``).

Three quantities are not local: the nearest obstacle's true distance (collisions, the reward,
the ``min_obstacle_distance`` metric), the nearest *detected* obstacle's (the FSA's input)
and the nearest robot's. A robot's list answers them when its nearest lies within the radius
searched; otherwise a ring search over the cells (:func:`ring_min`) finds the exact
minimum, growing outwards until no unvisited cell can hold a closer point.

Bit for bit the dense results: every distance is computed by the same formula from the same
operands (``d = sqrt(dx·dx + dy·dy)``, ``dx = p̂_x − p_x`` of the candidate), a minimum does
not depend on the order, the detections latch the same pairs, and each robot's list is
sorted by candidate index (obstacles, then robots), so the potential's sum (numpy's pairwise
order, :func:`potential_from_list`) and the ties of the avoidance rows
(:func:`hmrcs_marl._kernels.obstacle_rows_list`) and of the ``nearest`` observation come out
in the dense order. ``tests/core/test_spatial_index.py`` checks it on every
scene it runs.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["grid_shape", "fill_cells", "build_grid", "ring_min", "sense_grid", "search_radius",
           "expected_grid_visits", "auto_index", "GRID_MIN_SPARED"]

#: ``[sensing] index = "auto"`` takes the grid (with the ``nearest`` layout) where it spares
#: each robot at least this many of the candidates the dense search measures
#: (:func:`auto_index`); the measured crossover (docs/fleet.md, *Which index auto picks*):
#: dense faster at 80 spared (clutter 3/80) and 85 (paper_sim tiled 8 times), the grid at 116
#: (lanes 30/90) and 118 (paper_sim tiled 11 times, 33 robots / 88 obstacles).
GRID_MIN_SPARED = 100

_jit = numba.njit(cache=True, nogil=True)

#: Margin (in cells) of a box's cell range and of the ring search's stopping bound: covers
#: the rounding of ``floor((x − x0) / h)`` (about 1e-13 cells at 1 km).
_CELL_MARGIN = 1e-6


@_jit
def grid_shape(xmin, ymin, xmax, ymax, h_min, points):  # pragma: no cover - compiled
    """``(h, nx, ny)`` of a grid over the (finite) box ``[xmin, xmax] × [ymin, ymax]``: cells
    ``h_min`` wide, or wider (×1.5 at a time) while they would number more than ``4·points +
    16`` (counted in floats: no integer overflow for a huge box)."""
    h = h_min
    limit = 4 * points + 16
    while True:
        fx = np.floor((xmax - xmin) / h) + 1.0
        fy = np.floor((ymax - ymin) / h) + 1.0
        if fx * fy <= limit:
            return h, int(fx), int(fy)
        h *= 1.5


@_jit
def fill_cells(xs, ys, x0, y0, h, nx, ny, start, items, cell_of):  # pragma: no cover - compiled
    """Cell lists of the points ``xs, ys [n]`` (a counting sort, stable: a cell lists its
    points in index order): ``items[start[c]:start[c + 1]]`` are the points of cell ``c = iy·nx
    + ix`` (``start [≥ nx·ny + 1]``, ``items``, ``cell_of [≥ n]`` scratch)."""
    n = xs.size
    cells = nx * ny
    for c in range(cells + 1):
        start[c] = 0
    for p in range(n):
        ix = min(max(int(np.floor((xs[p] - x0) / h)), 0), nx - 1)
        iy = min(max(int(np.floor((ys[p] - y0) / h)), 0), ny - 1)
        c = iy * nx + ix
        cell_of[p] = c
        start[c + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    for p in range(n):  # (start[c] runs ahead while filling, then is moved back)
        c = cell_of[p]
        items[start[c]] = p
        start[c] += 1
    for c in range(cells, 0, -1):
        start[c] = start[c - 1]
    start[0] = 0


def search_radius(scenario) -> float:
    """The grid's search radius ``r_s`` (m): the largest radius a pair matters within."""
    sc = scenario
    return max(sc.sensing.sensor_range, sc.potential.influence_radius,
               sc.safety.activation_radius, sc.safety.robot_activation_radius)


def _share(points: np.ndarray, span: float) -> float:
    """The share of the box of ``points [n, 2]`` that a square ``span`` wide covers: per axis
    ``span / extent``, 1 where the span covers the extent."""
    extent = points.max(0) - points.min(0)
    return float(np.prod(np.minimum(1.0, span / np.maximum(extent, span))))


def expected_grid_visits(scenario) -> float:
    """The candidates per robot and step that the grid's search visits, expected where each
    kind spreads evenly over its own box: the cells that overlap a robot's search box ``[p −
    r_s, p + r_s]²`` span ``2 r_s + h`` per axis (``h`` the obstacles' cell width,
    :func:`grid_shape`), so the grid visits that span's share (per axis, of the box's width
    and height; 1 where the span covers it) of the O obstacles (their box) and of the R − 1
    other robots (the box of the starts, targets and motion paths). Obstacles packed closer
    than the span are all visited. The dense search visits all ``O + R − 1``."""
    sc = scenario
    r_s = search_radius(sc)
    horizon = sc.scenario.horizon
    robots = np.array([p for r in sc.robots for p in (
        r.start, r.target, r.motion_offset,
        (r.motion_offset[0] + r.motion_velocity[0] * horizon,
         r.motion_offset[1] + r.motion_velocity[1] * horizon))], dtype=float)
    h = r_s
    visits = 0.0
    if sc.obstacles:
        obstacles = np.array([o.position for o in sc.obstacles], dtype=float)
        lo, hi = obstacles.min(0), obstacles.max(0)
        h = grid_shape(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]), float(r_s),
                       len(obstacles))[0]
        visits += len(obstacles) * _share(obstacles, 2.0 * r_s + h)
    return visits + (len(sc.robots) - 1) * _share(robots, 2.0 * r_s + h)


def auto_index(scenario) -> str:
    """What ``[sensing] index = "auto"`` resolves to: ``grid`` for the ``nearest`` observation
    layout where it spares each robot at least :data:`GRID_MIN_SPARED` of the candidates the
    dense search measures (``O + R − 1`` less :func:`expected_grid_visits`), ``dense``
    otherwise (the grid has a fixed cost per world and robot; the paper layout reads the
    distance to every obstacle and robot, which the grid would compute on top of its pass)."""
    sc = scenario
    if sc.observation.layout != "nearest":
        return "dense"
    spared = len(sc.obstacles) + len(sc.robots) - 1 - expected_grid_visits(sc)
    return "grid" if spared >= GRID_MIN_SPARED else "dense"


def build_grid(xs: np.ndarray, ys: np.ndarray, h_min: float) -> tuple:
    """A static grid over the points ``xs, ys [n]`` (the obstacles): ``(x0, y0, h, nx, ny,
    start, items)``; one empty cell when there are no points."""
    n = xs.size
    if n == 0:
        return 0.0, 0.0, float(h_min), 1, 1, np.zeros(2, dtype=np.int64), np.zeros(0, np.int64)
    x0, y0 = float(xs.min()), float(ys.min())
    h, nx, ny = grid_shape(x0, y0, float(xs.max()), float(ys.max()), float(h_min), n)
    start = np.empty(nx * ny + 1, dtype=np.int64)
    items = np.empty(n, dtype=np.int64)
    fill_cells(xs, ys, x0, y0, h, nx, ny, start, items, np.empty(n, dtype=np.int64))
    return x0, y0, h, nx, ny, start, items


@_jit
def _cell_range(lo, hi, origin, h, n):  # pragma: no cover - compiled
    """The cells ``[a, b]`` (clipped to ``0 … n − 1``; empty if ``a > b``) that hold the
    coordinates ``lo … hi``."""
    a = int(np.floor((lo - origin) / h - _CELL_MARGIN))
    b = int(np.floor((hi - origin) / h + _CELL_MARGIN))
    return max(a, 0), min(b, n - 1)


@_jit
def ring_min(qx, qy, xs, ys, x0, y0, h, nx, ny, start, items, mask, row, use_mask,
             skip):  # pragma: no cover - compiled (tested against the dense minimum)
    """The exact ``min ‖q − p‖`` over the grid's points ``p`` (``dx = qx − xs[p]``, the dense
    formula), leaving out the point ``skip`` and, where ``use_mask``, those with ``mask[p,
    row]`` false; ``inf`` if none. Rings of cells at Chebyshev distance k = 0, 1, … from q's
    cell: a point in ring k is at least (k − 1)·h away, so the search stops once the best is
    closer than that (less :data:`_CELL_MARGIN`), or when the rings cover the grid."""
    cx0 = int(np.floor((qx - x0) / h))
    cy0 = int(np.floor((qy - y0) / h))
    best = np.inf
    k = max(0, -cx0, cx0 - (nx - 1), -cy0, cy0 - (ny - 1))  # (closer rings miss the grid)
    while True:
        if k >= 1 and best < (k - 1 - _CELL_MARGIN) * h:
            break
        lo_x, hi_x, lo_y, hi_y = cx0 - k, cx0 + k, cy0 - k, cy0 + k
        for iy in range(max(lo_y, 0), min(hi_y, ny - 1) + 1):
            edge = iy == lo_y or iy == hi_y
            ix = max(lo_x, 0) if edge else lo_x
            last = min(hi_x, nx - 1)
            while ix <= last:
                if ix >= 0:
                    c = iy * nx + ix
                    for t in range(start[c], start[c + 1]):
                        p = items[t]
                        if p == skip or (use_mask and not mask[p, row]):
                            continue
                        dx, dy = qx - xs[p], qy - ys[p]
                        best = min(best, np.sqrt(dx * dx + dy * dy))
                if edge or ix == hi_x:
                    ix += 1
                else:  # inner rows: the ring's two ends only
                    ix = hi_x
        if lo_x <= 0 and lo_y <= 0 and hi_x >= nx - 1 and hi_y >= ny - 1:
            break
        k += 1
    return best


@_jit
def _sort_tail(first, n, i, nb_c, nb_x, nb_y, nb_d):  # pragma: no cover - compiled
    """Insertion sort of row ``i``'s entries ``first … n − 1`` by candidate index."""
    for a in range(first + 1, n):
        c, x, y, d = nb_c[i, a], nb_x[i, a], nb_y[i, a], nb_d[i, a]
        b = a
        while b > first and nb_c[i, b - 1] > c:
            nb_c[i, b], nb_x[i, b] = nb_c[i, b - 1], nb_x[i, b - 1]
            nb_y[i, b], nb_d[i, b] = nb_y[i, b - 1], nb_d[i, b - 1]
            b -= 1
        nb_c[i, b], nb_x[i, b], nb_y[i, b], nb_d[i, b] = c, x, y, d


@_jit
def potential_from_list(n, i, O, nb_c, nb_d, detected, influence_radius,
                        half_gain):  # pragma: no cover - compiled
    """Eq 10's potential of row ``i`` from its list (sorted by index), summed in the order numpy
    sums the dense row of ``O`` terms (:func:`hmrcs_marl._kernels.sense_geometry`): below 8
    terms one after the other; else 8 running sums (term o into sum o mod 8, up to the last
    multiple of 8) added pairwise, then the rest. The dense row's other terms are +0.0, and
    ``x + 0.0 = x`` for the non-negative terms, so leaving them out changes no bit."""
    inv_influence = 1.0 / influence_radius
    total = 0.0
    if O < 8:
        for a in range(n):
            o = nb_c[i, a]
            if o >= O:
                break
            d = nb_d[i, a]
            if detected[o, i] and d <= influence_radius:
                q = 1.0 / max(d, 1e-3) - inv_influence
                total = total + q * q * half_gain
        return total
    acc = np.zeros(8)
    body = O - O % 8
    a = 0
    while a < n and nb_c[i, a] < body:
        o = nb_c[i, a]
        d = nb_d[i, a]
        if detected[o, i] and d <= influence_radius:
            q = 1.0 / max(d, 1e-3) - inv_influence
            acc[o % 8] = acc[o % 8] + q * q * half_gain
        a += 1
    total = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
    while a < n and nb_c[i, a] < O:
        o = nb_c[i, a]
        d = nb_d[i, a]
        if detected[o, i] and d <= influence_radius:
            q = 1.0 / max(d, 1e-3) - inv_influence
            total = total + q * q * half_gain
        a += 1
    return total


@_jit
def sense_grid(ex, ey, px, py, R, obs_x, obs_y, o_grid, o_start, o_items, detected, known_count,
               sensor_range, gain, influence_radius, activation_radius, robot_activation_radius,
               search_radius, exact, potential, min_distance, nearest_detected, near_obstacle,
               candidates, nearest_robot, nearest_true_robot, nearest_visible, nb_count, nb_c,
               nb_x, nb_y, nb_d,
               nb_visible):  # pragma: no cover - compiled (tested against sense_geometry)
    """The grid's sensing pass, in place, over the flattened world-robot axis (``WR = W·R``,
    row ``w·R + r``): what :func:`hmrcs_marl._kernels.sense_geometry` computes, less the dense
    ``[C, WR]`` geometry, plus each robot's **neighbour list**.

    Inputs as ``sense_geometry``'s (p̂ ``ex, ey``, p ``px, py [WR]``, ``detected [O, WR]``
    latched here), ``known_count [WR]`` (each robot's number of detected obstacles, kept up
    to date here: a robot that knows of none skips the search for the nearest known one) and
    the obstacles' grid ``o_grid = (x0, y0, h, nx, ny)`` (floats) with its cell lists
    ``o_start``, ``o_items`` (:func:`build_grid`).

    Writes ``potential``, ``min_distance``, ``nearest_detected``, ``near_obstacle``,
    ``candidates``, ``nearest_robot``, ``nearest_visible [WR]`` as ``sense_geometry`` does;
    ``nearest_true_robot [WR]`` (the nearest robot's true distance; not written when
    ``exact``); and the neighbour list: ``nb_count [WR]`` entries ``nb_c, nb_x, nb_y, nb_d
    [WR, K]`` (candidate c, p̂ − p_c, ‖p̂ − p_c‖ for every obstacle and other robot within
    ``search_radius``, by candidate index: the obstacles, then robot j as ``O + j``) and
    ``nb_visible [WR, K]`` (an obstacle detected and within sensor range). Returns the
    longest list needed: when it exceeds ``K``, the lists are cut short and the caller
    repeats the pass with room (the latches are idempotent)."""
    WR = ex.size
    O = obs_x.size
    K = nb_c.shape[1]
    W = WR // R if R else 0
    half_gain = 0.5 * gain
    x0, y0, h = o_grid[0], o_grid[1], o_grid[2]
    nx, ny = int(o_grid[3]), int(o_grid[4])
    reach = max(search_radius, sensor_range)
    longest = 0
    # the robots' grid of one world (rebuilt per world; est positions, and true ones unless
    # exact), its scratch sized for R points
    r_cells = 4 * R + 16
    r_start = np.empty(r_cells + 1, dtype=np.int64)
    r_items = np.empty(R, dtype=np.int64)
    t_start = np.empty(r_cells + 1, dtype=np.int64)
    t_items = np.empty(R, dtype=np.int64)
    cell_of = np.empty(R, dtype=np.int64)
    no_mask = np.zeros((1, 1), dtype=np.bool_)
    for w in range(W):
        base = w * R
        wx, wy = ex[base:base + R], ey[base:base + R]
        rx0, ry0 = wx.min(), wy.min()
        rh, rnx, rny = grid_shape(rx0, ry0, wx.max(), wy.max(), search_radius, R)
        fill_cells(wx, wy, rx0, ry0, rh, rnx, rny, r_start, r_items, cell_of)
        vx, vy, tx0, ty0, th, tnx, tny = wx, wy, rx0, ry0, rh, rnx, rny
        if not exact:
            vx, vy = px[base:base + R], py[base:base + R]
            tx0, ty0 = vx.min(), vy.min()
            th, tnx, tny = grid_shape(tx0, ty0, vx.max(), vy.max(), search_radius, R)
            fill_cells(vx, vy, tx0, ty0, th, tnx, tny, t_start, t_items, cell_of)
        for r in range(R):
            i = base + r
            qx, qy, tqx, tqy = ex[i], ey[i], px[i], py[i]
            n = 0
            best_true = best_known = np.inf
            near = False
            cand = 0
            best_visible = np.inf
            # the obstacles in the box of p̂ ± search radius and p ± sensor range (the latch)
            if O:
                ax, bx = _cell_range(min(qx - reach, tqx - sensor_range),
                                     max(qx + reach, tqx + sensor_range), x0, h, nx)
                ay, by = _cell_range(min(qy - reach, tqy - sensor_range),
                                     max(qy + reach, tqy + sensor_range), y0, h, ny)
                for iy in range(ay, by + 1):
                    for ix in range(ax, bx + 1):
                        c = iy * nx + ix
                        for t in range(o_start[c], o_start[c + 1]):
                            o = o_items[t]
                            dx, dy = qx - obs_x[o], qy - obs_y[o]
                            d = np.sqrt(dx * dx + dy * dy)
                            if exact:
                                td = d
                            else:
                                ux, uy = tqx - obs_x[o], tqy - obs_y[o]
                                td = np.sqrt(ux * ux + uy * uy)
                            known = detected[o, i]
                            if not known and td <= sensor_range:  # newly detected
                                known = detected[o, i] = True
                                known_count[i] += 1
                            best_true = min(best_true, td)
                            if known:
                                best_known = min(best_known, d)
                            if d <= search_radius:
                                if n < K:
                                    nb_c[i, n], nb_x[i, n], nb_y[i, n], nb_d[i, n] = o, dx, dy, d
                                n += 1
                _sort_tail(0, min(n, K), i, nb_c, nb_x, nb_y, nb_d)
                for a in range(min(n, K)):
                    o, d = nb_c[i, a], nb_d[i, a]
                    known = detected[o, i]
                    seen = known & (d <= sensor_range)
                    nb_visible[i, a] = seen
                    if seen:
                        best_visible = min(best_visible, d)
                    near |= seen & (d < activation_radius)
                    cand += known & (d < activation_radius)
                potential[i] = potential_from_list(min(n, K), i, O, nb_c, nb_d, detected,
                                                   influence_radius, half_gain)
                if not best_true <= sensor_range:  # the nearest lies beyond the box's reach
                    best_true = ring_min(tqx, tqy, obs_x, obs_y, x0, y0, h, nx, ny, o_start,
                                         o_items, no_mask, 0, False, -1)
                if not best_known <= search_radius and known_count[i] > 0:
                    best_known = ring_min(qx, qy, obs_x, obs_y, x0, y0, h, nx, ny, o_start,
                                          o_items, detected, i, True, -1)
            else:
                potential[i] = 0.0
            min_distance[i], nearest_detected[i] = best_true, best_known
            nearest_visible[i] = best_visible
            near_obstacle[i] = near
            # the other robots within the search radius (est positions)
            first = n
            best_robot = np.inf
            ax, bx = _cell_range(qx - search_radius, qx + search_radius, rx0, rh, rnx)
            ay, by = _cell_range(qy - search_radius, qy + search_radius, ry0, rh, rny)
            for iy in range(ay, by + 1):
                for ix in range(ax, bx + 1):
                    c = iy * rnx + ix
                    for t in range(r_start[c], r_start[c + 1]):
                        j = r_items[t]
                        if j == r:
                            continue
                        dx, dy = qx - ex[base + j], qy - ey[base + j]
                        d = np.sqrt(dx * dx + dy * dy)
                        best_robot = min(best_robot, d)
                        if d <= search_radius:
                            cand += d < robot_activation_radius
                            if n < K:
                                nb_c[i, n], nb_x[i, n], nb_y[i, n], nb_d[i, n] = O + j, dx, dy, d
                                nb_visible[i, n] = False
                            n += 1
            if first < K:
                _sort_tail(first, min(n, K), i, nb_c, nb_x, nb_y, nb_d)
            if not best_robot <= search_radius:
                best_robot = ring_min(qx, qy, wx, wy, rx0, ry0, rh, rnx, rny, r_start, r_items,
                                      no_mask, 0, False, r)
            nearest_robot[i] = best_robot
            if not exact:
                nearest_true_robot[i] = ring_min(tqx, tqy, vx, vy, tx0, ty0, th, tnx, tny,
                                                 t_start, t_items, no_mask, 0, False, r)
            candidates[i] = cand
            nb_count[i] = min(n, K)
            longest = max(longest, n)
    return longest
