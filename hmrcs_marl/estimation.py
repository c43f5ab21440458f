"""UWB positioning and constant-velocity Kalman filtering, batched over ``(worlds, robots)``.

The filter's model (F, H, Q, R) is built with filterpy (``Q_discrete_white_noise``), and its
predict/update are the equations of ``filterpy.kalman.KalmanFilter`` (Joseph-form covariance
update) applied to all robots of all worlds at once; a test runs one filterpy filter per robot on
the same measurements and requires the same estimates and covariances to 1e-9.

State per robot: ``[x, vx, y, vy]`` (filterpy's ``order_by_dim=True`` layout).

Innovation gating: a measurement whose squared Mahalanobis distance ``yᵀS⁻¹y`` exceeds ``gate``
is an outlier and is rejected (predict only); a dropout (NaN measurement) is a predict without
update.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from filterpy.common import Q_discrete_white_noise

from hmrcs_marl.config import UWB

__all__ = ["cv_model", "BatchedKalmanFilter", "FilterpyBank", "measure_uwb"]


def cv_model(dt: float, process_var: float, noise_std: float) -> dict[str, np.ndarray]:
    """Constant-velocity model matrices for one planar robot, built with filterpy."""
    f1 = np.array([[1.0, dt], [0.0, 1.0]])
    return {
        "F": np.kron(np.eye(2), f1),  # [4, 4]
        "H": np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]),  # [2, 4]
        "Q": Q_discrete_white_noise(dim=2, dt=dt, var=process_var, block_size=2),  # [4, 4]
        "R": np.eye(2) * noise_std**2,  # [2, 2]
    }


def measure_uwb(
    position: np.ndarray, cfg: UWB, uniform: np.ndarray, normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy UWB fixes of true positions ``[W, R, 2]``.

    ``uniform`` ``[W, R]`` and ``normal`` ``[W, R, 4]`` are pre-drawn standard variates (from each
    world's own generator). Returns ``(z, outlier)``: ``z`` is ``[W, R, 2]`` with NaN rows for
    dropouts; ``outlier`` marks the fixes that got an outlier offset.
    """
    dropout = uniform < cfg.dropout_rate
    outlier = (uniform >= cfg.dropout_rate) & (uniform < cfg.dropout_rate + cfg.outlier_rate)
    z = position + cfg.noise_std * normal[..., :2]
    z = z + np.where(outlier[..., None], cfg.outlier_std * normal[..., 2:4], 0.0)
    z = np.where(dropout[..., None], np.nan, z)
    return z, outlier


class BatchedKalmanFilter:
    """filterpy's KalmanFilter equations for ``[W, R]`` independent CV filters at once."""

    def __init__(self, dt: float, cfg: UWB, initial_position: np.ndarray, initial_std: float):
        model = cv_model(dt, cfg.process_var, cfg.noise_std)
        self.F, self.H, self.Q, self.R = model["F"], model["H"], model["Q"], model["R"]
        self.gate = cfg.gate
        shape = initial_position.shape[:-1]
        self.x = np.zeros((*shape, 4))  # [W, R, 4]
        self.x[..., 0] = initial_position[..., 0]
        self.x[..., 2] = initial_position[..., 1]
        self.P = np.broadcast_to(np.eye(4) * initial_std**2, (*shape, 4, 4)).copy()
        self.rejected = np.zeros(shape, dtype=bool)

    @property
    def position(self) -> np.ndarray:
        return self.x[..., [0, 2]]  # [W, R, 2]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[..., [1, 3]]  # [W, R, 2]

    def predict(self) -> None:
        self.x = self.x @ self.F.T  # x = F x
        self.P = self.F @ self.P @ self.F.T + self.Q  # P = F P Fᵀ + Q

    def update(self, z: np.ndarray) -> None:
        """Update with fixes ``[W, R, 2]`` (NaN = dropout); outliers past the gate are rejected."""
        valid = ~np.isnan(z).any(axis=-1)
        y = np.where(valid[..., None], z, 0.0) - self.x @ self.H.T  # innovation [W, R, 2]
        pht = self.P @ self.H.T  # [W, R, 4, 2]
        s = self.H @ pht + self.R  # S = H P Hᵀ + R
        si = np.linalg.inv(s)
        d2 = (y[..., None, :] @ si @ y[..., :, None])[..., 0, 0]  # Mahalanobis²
        accept = valid & (d2 <= self.gate)
        self.rejected = valid & ~accept
        k = pht @ si  # K = P Hᵀ S⁻¹
        x_new = self.x + (k @ y[..., None])[..., 0]
        i_kh = np.eye(4) - k @ self.H
        p_new = i_kh @ self.P @ np.swapaxes(i_kh, -1, -2) + k @ self.R @ np.swapaxes(k, -1, -2)
        self.x = np.where(accept[..., None], x_new, self.x)
        self.P = np.where(accept[..., None, None], p_new, self.P)


class FilterpyBank:
    """Per-robot filterpy filters from a user factory (e.g. an UnscentedKalmanFilter).

    ``factory(world, robot, initial_position) -> filter`` must return an object with
    ``predict()``, ``update(z)`` and a state ``x`` whose entries 0 and 2 are x and y (the CV
    layout). This path loops over robots in Python: it is for flexibility, not speed.
    """

    def __init__(self, factory: Callable[..., Any], initial_position: np.ndarray):
        w, r = initial_position.shape[:2]
        self.filters = [[factory(i, j, initial_position[i, j].copy()) for j in range(r)]
                        for i in range(w)]
        self.rejected = np.zeros((w, r), dtype=bool)

    def _state(self) -> np.ndarray:
        return np.array([[np.asarray(f.x, dtype=float).reshape(-1)[:4] for f in row]
                         for row in self.filters])

    @property
    def position(self) -> np.ndarray:
        return self._state()[..., [0, 2]]

    @property
    def velocity(self) -> np.ndarray:
        return self._state()[..., [1, 3]]

    def predict(self) -> None:
        for row in self.filters:
            for f in row:
                f.predict()

    def update(self, z: np.ndarray) -> None:
        for i, row in enumerate(self.filters):
            for j, f in enumerate(row):
                f.update(None if np.isnan(z[i, j]).any() else z[i, j])
