"""The batched Kalman filter against filterpy, and UWB filtering quality."""

import numpy as np
from filterpy.kalman import KalmanFilter

from hmrcs_marl.config import UWB, load_scenario
from hmrcs_marl.estimation import BatchedKalmanFilter, cv_model, measure_uwb
from hmrcs_marl.world import World


def _measurements(rng, W, R, steps, cfg, dt):
    truth = np.cumsum(rng.normal(0, 0.05, (steps, W, R, 2)), axis=0) + rng.uniform(0, 5, (W, R, 2))
    zs, outs = [], []
    for t in range(steps):
        z, out = measure_uwb(truth[t], cfg, rng.random((W, R)), rng.standard_normal((W, R, 4)))
        zs.append(z)
        outs.append(out)
    return truth, np.array(zs), np.array(outs)


def test_batched_filter_equals_filterpy_per_robot():
    cfg = UWB(enabled=True, noise_std=0.1, outlier_rate=0.05, outlier_std=2.0,
              dropout_rate=0.05, process_var=0.5, gate=13.8)
    dt, W, R, steps = 0.05, 2, 3, 300
    rng = np.random.default_rng(7)
    truth, zs, _ = _measurements(rng, W, R, steps, cfg, dt)
    batched = BatchedKalmanFilter(dt, cfg, truth[0], cfg.noise_std)
    model = cv_model(dt, cfg.process_var, cfg.noise_std)
    refs = []
    for w in range(W):
        for r in range(R):
            kf = KalmanFilter(dim_x=4, dim_z=2)
            kf.F, kf.H, kf.Q, kf.R = model["F"], model["H"], model["Q"], model["R"]
            kf.x = np.array([truth[0, w, r, 0], 0.0, truth[0, w, r, 1], 0.0])
            kf.P = np.eye(4) * cfg.noise_std**2
            refs.append(kf)
    for t in range(steps):
        batched.predict()
        batched.update(zs[t])
        for i, kf in enumerate(refs):
            w, r = divmod(i, R)
            kf.predict()
            z = zs[t, w, r]
            if np.isnan(z).any():
                kf.update(None)
            else:
                y = z - kf.H @ kf.x
                s = kf.H @ kf.P @ kf.H.T + kf.R
                if y @ np.linalg.solve(s, y) > cfg.gate:  # gated outlier: predict only
                    kf.update(None)
                else:
                    kf.update(z)
            np.testing.assert_allclose(batched.x[w, r], kf.x, atol=1e-9, rtol=0)
            np.testing.assert_allclose(batched.P[w, r], kf.P, atol=1e-9, rtol=0)


def test_filter_reduces_uwb_error_and_rejects_outliers():
    sc = load_scenario("paper_experiment").replace(uwb__outlier_rate=0.05, uwb__outlier_std=1.5)
    world = World(sc, 1)
    world.reset(rngs=[np.random.default_rng(3)])
    raw_err, est_err, rejected, outliers = [], [], 0, 0
    fsa_mode = np.zeros((1, 3), dtype=int)
    zero = np.zeros((1, 3, 2))
    for _ in range(1500):
        world.step(fsa_mode, zero, zero)
        z, out = measure_uwb(world.position, sc.uwb, np.ones((1, 3)),
                             np.random.default_rng(_).standard_normal((1, 3, 4)))
        raw_err.append(np.linalg.norm(z - world.position, axis=-1))
        est_err.append(np.linalg.norm(world.est_position - world.position, axis=-1))
        outliers += int(world.uwb_outlier.sum())
        rejected += int((world.uwb_outlier & world.kf.rejected).sum())
    rmse_raw = np.sqrt(np.mean(np.square(raw_err)))
    rmse_est = np.sqrt(np.mean(np.square(est_err)))
    assert rmse_est < rmse_raw, (rmse_est, rmse_raw)
    assert np.max(est_err) < 0.5  # a 1.5 m outlier is never followed
    assert outliers > 100 and rejected / outliers > 0.8, (rejected, outliers)


def test_user_filterpy_factory_runs_per_robot():
    from hmrcs_marl.envs import hmrcs_v0

    model = cv_model(0.05, 0.5, 0.05)

    def factory(world, robot, p0):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F, kf.H, kf.Q, kf.R = model["F"], model["H"], model["Q"], model["R"]
        kf.x = np.array([p0[0], 0.0, p0[1], 0.0])
        kf.P *= 0.01
        return kf

    env = hmrcs_v0.parallel_env(scenario="paper_experiment", filter_factory=factory)
    env.reset(seed=0)
    for _ in range(50):
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    err = np.linalg.norm(infos["robot_0"]["estimated_position"] - infos["robot_0"]["position"])
    assert err < 0.3
