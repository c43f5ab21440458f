"""Properties of the NSBC fusion (eq 7-8) and of obstacle avoidance above motion."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hmrcs_marl.config import load_scenario
from hmrcs_marl.nsbc import fuse, task_velocity
from hmrcs_marl.world import World

finite = st.floats(-3, 3, allow_nan=False, allow_infinity=False)


@st.composite
def stacks(draw):
    n = draw(st.integers(2, 4))
    depth = draw(st.integers(1, 4))
    dims = [draw(st.integers(1, n)) for _ in range(depth)]
    jacs = [draw(arrays(float, (m, n), elements=finite)) for m in dims]
    sigmas = [draw(arrays(float, (m,), elements=finite)) for m in dims]
    return n, jacs, sigmas


def _padded(n, jacs, sigmas):
    m = max(j.shape[0] for j in jacs)
    J = np.zeros((len(jacs), m, n))
    V = np.zeros((len(jacs), n))
    for k, (j, s) in enumerate(zip(jacs, sigmas)):
        J[k, : j.shape[0]] = j
        V[k] = task_velocity(j, s)
    return J, V


def _well_conditioned(j, floor=1e-2):
    return np.linalg.svd(j, compute_uv=False).min() > floor


@settings(max_examples=200, deadline=None)
@given(stacks())
def test_top_task_is_executed_exactly(stack):
    n, jacs, sigmas = stack
    assume(_well_conditioned(jacs[0]))
    J, V = _padded(n, jacs, sigmas)
    v = fuse(J, V)
    np.testing.assert_allclose(jacs[0] @ v, sigmas[0], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(stacks(), st.data())
def test_adding_a_lower_task_never_changes_the_higher_ones(stack, data):
    n, jacs, sigmas = stack
    # away from singularities (where the projection is damped by design): every augmented
    # Jacobian's singular values are either clearly non-zero or numerically zero
    for k in range(len(jacs)):
        sv = np.linalg.svd(np.vstack(jacs[: k + 1]), compute_uv=False)
        assume(np.all((sv > 1e-2) | (sv < 1e-12 * max(sv.max(), 1.0))))
    m = data.draw(st.integers(1, n))
    extra_j = data.draw(arrays(float, (m, n), elements=finite))
    extra_s = data.draw(arrays(float, (m,), elements=finite))
    J0, V0 = _padded(n, jacs, sigmas)
    J1, V1 = _padded(n, [*jacs, extra_j], [*sigmas, extra_s])
    v0, v1 = fuse(J0, V0), fuse(J1, V1)
    for j in jacs:
        np.testing.assert_allclose(j @ v1, j @ v0, atol=1e-9)


def test_batched_fusion_equals_one_by_one():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(5, 3, 4, 2, 2))
    V = rng.normal(size=(5, 3, 4, 2))
    batched = fuse(J, V)
    for w in range(5):
        for r in range(3):
            np.testing.assert_allclose(batched[w, r], fuse(J[w, r], V[w, r]), atol=1e-12)


def test_inactive_rows_change_nothing():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(2, 2, 2))
    V = rng.normal(size=(2, 2))
    with_zero = np.concatenate([J[:1], np.zeros((1, 2, 2)), J[1:]])
    with_zero_v = np.concatenate([V[:1], np.zeros((1, 2)), V[1:]])
    np.testing.assert_allclose(fuse(with_zero, with_zero_v), fuse(J, V), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_obstacle_above_motion_never_enters_a_collision_radius(seed):
    """Random scenes: robots driven by OT (obstacle ≻ motion) never collide with an obstacle."""
    rng = np.random.default_rng(seed)
    base = load_scenario("paper_sim")
    n_obs = int(rng.integers(1, 6))
    robots = []
    for _ in range(3):
        start = rng.uniform(0, 20, 2)
        vel = rng.uniform(-0.4, 0.4, 2)
        robots.append({"start": list(start), "target": list(start + 100 * vel),
                       "motion_offset": list(start + rng.uniform(-1, 1, 2)),
                       "motion_velocity": list(vel)})
    obstacles = []
    while len(obstacles) < n_obs:  # obstacles placed away from the starts
        p = rng.uniform(0, 20, 2)
        if all(np.linalg.norm(p - np.array(r["start"])) > 2.5 for r in robots):
            obstacles.append({"position": list(p), "newly_detected": bool(rng.random() < 0.3)})
    sc = base.replace(robots=robots, obstacles=obstacles, scenario__horizon=30.0)
    world = World(sc, 1)
    world.reset()
    ot = sc.mode_names.index("OT")
    zero = np.zeros((1, 3, 2))
    for _ in range(sc.num_steps):
        world.step(np.full((1, 3), ot), zero, zero)
        assert world.min_obstacle_distance.min() > world.collision_radius
