"""Every observation block has finite bounds, and observations stay inside them."""

import dataclasses
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv


@pytest.mark.parametrize(("scenario", "human"), [("paper_sim", "scripted"),
                                                 ("paper_sim", "ddm"),
                                                 ("paper_experiment", "scripted"),
                                                 ("paper_experiment", "ddm")])
def test_whole_episodes_stay_inside_the_finite_space(scenario, human):
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human)
    space = env.observation_space("robot_0")
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=2)
    steps = 0
    while env.agents:
        for a, o in obs.items():
            assert space.contains(o), (steps, a, o[~((o >= space.low) & (o <= space.high))])
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
        steps += 1
    assert steps == env.scenario.num_steps


def test_the_vector_env_stays_inside_its_space():
    venv = HMRCSVectorEnv(8, scenario="paper_experiment", human="ddm")
    space = venv.single_observation_space
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(400):
        assert ((obs >= space.low) & (obs <= space.high)).all()
        obs, *_ = venv.step(rng.integers(0, 3, (8, 3)))


def test_bounds_hold_even_where_the_estimate_runs_wild():
    # fixes of 2 km noise and 10 km outliers: the filter's estimate leaves any workspace;
    # the observation is clipped to the documented bounds
    env = hmrcs_v0.parallel_env(scenario="paper_experiment", uwb__noise_std=2000.0,
                                uwb__outlier_rate=0.5, uwb__outlier_std=1e4, uwb__gate=1e6,
                                max_cycles=200)
    space = env.observation_space("robot_0")
    obs, _ = env.reset(seed=0)
    hit = False
    while env.agents:
        for o in obs.values():
            assert space.contains(o)
            hit |= bool(((o == space.low) | (o == space.high))[:2].any())
        obs, *_ = env.step({a: 0 for a in env.agents})
    assert hit


@pytest.mark.parametrize("scenario", ["paper_sim", "paper_experiment"])
def test_api_tests_give_no_warning_about_bounds(scenario):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(hmrcs_v0.parallel_env(scenario=scenario), num_cycles=100)
        api_test(parallel_to_aec(hmrcs_v0.parallel_env(scenario=scenario)), num_cycles=100)
    about_bounds = [str(w.message) for w in caught
                    if "infinity" in str(w.message) or "bound" in str(w.message)]
    assert about_bounds == []


def test_supersuit_normalize_obs_accepts_the_env():
    # SuperSuit refused the env while its bounds were infinite (supersuit is in the dev extra)
    import supersuit

    env = supersuit.normalize_obs_v0(hmrcs_v0.parallel_env(scenario="paper_experiment"))
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        assert all(((o >= 0) & (o <= 1)).all() for o in obs.values())
        obs, *_ = env.step({a: int(rng.integers(0, 3)) for a in env.agents})


def test_supersuit_normalize_obs_spans_every_block():
    # the wrapper itself over paper_sim's FSA episode: the potential spanned 3·10⁻⁸ of [0, 1]
    # (bound 4·10⁶), the tracking error 0.018 and the position 0.13 with the earlier bounds
    import supersuit

    from hmrcs_marl.agents.fsa import FSASupervisor

    base = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted")
    env = supersuit.normalize_obs_v0(base)
    fsa = FSASupervisor(base.scenario)
    obs, infos = env.reset(seed=0)
    seen = [np.stack(list(obs.values()))]
    while base.agents:
        obs, _, _, _, infos = env.step(fsa.act(obs, infos))
        seen.append(np.stack(list(obs.values())))
    seen = np.concatenate(seen)
    assert ((seen >= 0) & (seen <= 1)).all()
    span = seen.max(0) - seen.min(0)
    start = 0
    for name, size, _ in base.observation_layout:
        if name in MIN_SPAN:
            assert (span[start:start + size] > MIN_SPAN[name]).all(), (name, span)
        start += size


# ------------------------------------------------------------- bounds a normaliser can use
#: The smallest share of its [0, 1] range that each scene-derived block's column must span,
#: normalised by SuperSuit over an FSA episode. The earlier bounds (the reach of a robot at
#: full speed over the episode; every obstacle at the 1 mm floor) gave the potential
#: 3·10⁻⁸, the tracking error 0.018 and the position 0.09 … 0.13.
MIN_SPAN = {"position": 0.25, "potential": 0.05, "tracking_error": 0.05}
#: The other blocks (fixed by the sensor range, 0 … 1): their share where they vary at all
#: (paper_sim's robots never come within sensor range of each other; unused modes stay 0).
MIN_SPAN_OTHER = 0.05
SHIPPED = ("paper_sim", "paper_experiment", "fleet_100")


def _fsa_spans(scenario, layout):
    """Per block: ``(share [columns] of [0, 1] that each column spans normalised, raw span
    [columns])`` over an FSA episode (one world of the vector env), normalised by SuperSuit's
    ``normalize_obs_v0`` transform (``test_supersuit_normalize_obs_spans_every_block`` runs the
    wrapper itself)."""
    from supersuit.utils.basic_transforms.normalize_obs import change_observation

    from hmrcs_marl.agents.fsa import FSASupervisor

    venv = HMRCSVectorEnv(1, scenario=scenario, human="scripted", auto_reset=False,
                          observation__layout=layout)
    space = venv.single_observation_space
    fsa = FSASupervisor(venv.scenario)
    obs, info = venv.reset(seed=0)
    raw_lo, raw_hi = obs[0].min(0), obs[0].max(0)
    done = np.zeros((1, venv.num_robots), dtype=bool)
    while not done.all():
        obs, _, terminated, truncated, info = venv.step(fsa.act_batch(
            info["estimated_position"], info["nearest_detected_obstacle"],
            info["decision_information"]))
        rows = obs[0][~done[0]]  # the robots alive before the step
        assert ((rows >= space.low) & (rows <= space.high)).all()
        raw_lo, raw_hi = np.minimum(raw_lo, rows.min(0)), np.maximum(raw_hi, rows.max(0))
        done |= terminated | truncated
    lo, hi = (change_observation(x, space, (0.0, 1.0)) for x in (raw_lo, raw_hi))
    out, start = {}, 0
    for name, size, _ in venv.engine.layout:
        cols = slice(start, start + size)
        start += size
        out[name] = (hi[cols] - lo[cols], raw_hi[cols] - raw_lo[cols])
    return out


@pytest.mark.parametrize("layout", ["paper", "nearest"])
@pytest.mark.parametrize("scenario", SHIPPED)
def test_normalised_observations_are_not_degenerate(scenario, layout):
    spans = _fsa_spans(scenario, layout)
    for name, (span, raw_span) in spans.items():
        if name in MIN_SPAN:
            assert (span > MIN_SPAN[name]).all(), (name, span)
        elif (raw_span > 0).any():
            assert span.max() > MIN_SPAN_OTHER, (name, span)


@pytest.mark.parametrize("scenario", SHIPPED)
@pytest.mark.parametrize("layout", ["paper", "nearest"])
def test_scene_derived_bounds_are_within_a_small_factor_of_the_scene(scenario, layout):
    # the bounds from the scenario alone: the workspace a few metres round the scene's box,
    # the potential of one obstacle at the collision distance, the tracking error ± 2ξ
    from hmrcs_marl.config import load_scenario
    from hmrcs_marl.envs._observations import observation_bounds, observation_layout

    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, observation=dataclasses.replace(sc.observation,
                                                                 layout=layout))
    low, high = observation_bounds(sc)
    cols, start = {}, 0
    for name, size, _ in observation_layout(sc):
        cols[name] = slice(start, start + size)
        start += size
    points = np.array([r.start for r in sc.robots] + [r.target for r in sc.robots]
                      + [o.position for o in sc.obstacles])
    box = points.max(0) - points.min(0)
    width = high[cols["position"]] - low[cols["position"]]
    assert (width <= box + 2 * 5.2 + 1e-4).all() and (width >= box).all()
    assert high[cols["potential"]][0] == pytest.approx(
        0.5 * (1 / (sc.safety.robot_radius + sc.safety.obstacle_radius) - 1 / 2.2) ** 2,
        rel=1e-6)
    e = cols["tracking_error"]
    assert (high[e] <= 8.0).all() and (low[e] >= -8.0).all()
    assert (high[e] > 0).all() and (low[e] < 0).all()
