"""The drift diffusion model (DDM) of the human decision (paper sec 3.2 ⑤ ⑥; Bogacz et al. 2006).

While a robot is in distress the operator accumulates evidence ``x``::

    dx = A(t) dt + c dW,      A(t) = k · (decision information(t) − e_0)

with the decision information the robot's task tracking error (as in the paper), gain
``k = human.ddm_drift_gain``, baseline ``e_0 = human.ddm_baseline`` and diffusion
``c = human.ddm_noise``. ``x`` starts at 0 at distress onset and is absorbed at

* ``+ξ`` (``decision.threshold``): take over (HT);
* ``−ξ``: decide the robot is fine — reset to 0 and keep watching.

Time discretisation. The env samples at Δt = 1/F (0.05 s); an Euler step that only looks at the
samples misses paths that cross a bound *between* samples and so biases both the error rate and
the decision time. Each step therefore also draws the Brownian-bridge crossing: with both
samples inside, the path crossed ``b`` in between with probability
``exp(−2 (b − x_k)(b − x_{k+1}) / (c² Δt))`` — exact for a drift that is constant over the step
(the bridge does not depend on the drift). A crossing is dated at the end of its step.

For a constant drift A, noise c, bound z and start 0, the model has error rate
``1/(1 + exp(2Az/c²))`` and mean decision time ``(z/A) tanh(Az/c²)`` (Bogacz et al. 2006,
eq A27-A28); :func:`simulate_decisions` is the same step, vectorized over many decisions, and a
test checks both against 20 000 simulated decisions.
"""

from __future__ import annotations

import numba
import numpy as np

from hmrcs_marl.human_models.base import Situation
from hmrcs_marl.human_models.composed import ComposedHuman, TrapClearedHandBack
from hmrcs_marl.human_models.scripted import DetourControl
from hmrcs_marl.streams import WorldStreams

__all__ = ["ddm_step", "ddm_advance", "ddm_decide", "simulate_decisions", "ddm_error_rate",
           "ddm_decision_time", "DDMTrigger", "DDMHuman"]


def ddm_step(
    x: np.ndarray, drift: np.ndarray, noise: float, bound: float, dt: float,
    normal: np.ndarray, u_up: np.ndarray, u_down: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of ``dx = A dt + c dW`` with absorbing bounds ±``bound`` and the bridge test.

    Returns ``(x_next, hit_up, hit_down)``; ``normal``, ``u_up``, ``u_down`` are standard normal
    and uniform variates shaped like ``x``.
    """
    x_next = x + drift * dt + noise * np.sqrt(dt) * normal
    s2dt = noise * noise * dt
    up = x_next >= bound
    down = x_next <= -bound
    inside = ~(up | down)
    p_up = np.exp(-2.0 * np.maximum(bound - x, 0.0) * np.maximum(bound - x_next, 0.0) / s2dt)
    p_down = np.exp(-2.0 * np.maximum(bound + x, 0.0) * np.maximum(bound + x_next, 0.0) / s2dt)
    bridge_up = inside & (u_up < p_up)
    bridge_down = inside & ~bridge_up & (u_down < p_down)
    return x_next, up | bridge_up, down | bridge_down


@numba.njit(cache=True, nogil=True)
def ddm_advance(x, drift_gain, decision_information, baseline, noise, sqrt_dt, bound, dt, normal,
                x_next, exponent):  # pragma: no cover - compiled (tested against ddm_step)
    """:func:`ddm_step`'s arithmetic before its ``exp``, over ``[W, R]``: the drift ``A =
    drift_gain · (decision_information − baseline)``, ``x_next = x + A dt + noise·√dt ·
    normal[..., 0]`` and the bridges' exponents ``exponent [2, W, R]``: ``−2 max(±bound ∓ x,
    0) max(±bound ∓ x_next, 0) / (noise² dt)`` (up, then down)."""
    n = x.size
    xs = np.ascontiguousarray(x).reshape(n)
    di = np.ascontiguousarray(decision_information).reshape(n)
    z = np.ascontiguousarray(normal).reshape(n, normal.shape[-1])
    xn, e = x_next.reshape(n), exponent.reshape(2, n)
    scale = noise * sqrt_dt
    s2dt = noise * noise * dt
    for i in range(n):
        drift = drift_gain * (di[i] - baseline)
        xn[i] = xs[i] + drift * dt + scale * z[i, 0]
        e[0, i] = -2.0 * _max0(bound - xs[i]) * _max0(bound - xn[i]) / s2dt
        e[1, i] = -2.0 * _max0(bound + xs[i]) * _max0(bound + xn[i]) / s2dt


@numba.njit(cache=True, nogil=True)
def ddm_decide(x, x_next, p, bound, uniform, in_distress, alive, driving, up,
               evidence):  # pragma: no cover - compiled (tested against ddm_step)
    """:func:`ddm_step`'s absorption after its ``exp`` (``p = exp(exponent) [2, W, R]``, the
    uniforms ``uniform[..., 0]`` up, ``[..., 1]`` down), then :class:`DDMTrigger`'s rule:
    ``up = (x_next ≥ bound | bridge up) & watching`` (watching: in distress, alive, not
    driven) and ``evidence = where(watching & ~up & ~down, x_next, 0)``."""
    n = x.size
    xn, pf = x_next.reshape(n), p.reshape(2, n)
    u = np.ascontiguousarray(uniform).reshape(n, uniform.shape[-1])
    dis, al = np.ascontiguousarray(in_distress).reshape(n), np.ascontiguousarray(alive).reshape(n)
    dr = np.ascontiguousarray(driving).reshape(n)
    out_up, out_x = up.reshape(n), evidence.reshape(n)
    for i in range(n):
        hit_up, hit_down = xn[i] >= bound, xn[i] <= -bound
        inside = not (hit_up or hit_down)
        bridge_up = inside and u[i, 0] < pf[0, i]
        bridge_down = inside and not bridge_up and u[i, 1] < pf[1, i]
        watching = dis[i] and al[i] and not dr[i]
        out_up[i] = (hit_up or bridge_up) and watching
        down = hit_down or bridge_down
        out_x[i] = xn[i] if watching and not out_up[i] and not down else 0.0


@numba.njit(cache=True, nogil=True)
def _max0(v):  # pragma: no cover - compiled
    """numpy's ``maximum(v, 0.0)`` (NaN propagates)."""
    return v if (v >= 0.0 or np.isnan(v)) else 0.0


def ddm_error_rate(drift: float, noise: float, bound: float) -> float:
    """Probability of absorbing at −z first (Bogacz et al. 2006, eq A27, start 0)."""
    return 1.0 / (1.0 + np.exp(2.0 * drift * bound / noise**2))


def ddm_decision_time(drift: float, noise: float, bound: float) -> float:
    """Mean time to absorption (Bogacz et al. 2006, eq A28, start 0)."""
    return bound / drift * np.tanh(drift * bound / noise**2)


def simulate_decisions(
    drift: float, noise: float, bound: float, n: int, dt: float, rng: np.random.Generator,
    max_time: float = 1e3,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` independent pure-DDM decisions at once. Returns ``(upper [n] bool, time [n])``."""
    x = np.zeros(n)
    t = np.zeros(n)
    done = np.zeros(n, dtype=bool)
    upper = np.zeros(n, dtype=bool)
    steps = 0
    while not done.all() and steps * dt < max_time:
        live = np.flatnonzero(~done)
        k = live.size
        x_new, up, down = ddm_step(x[live], drift, noise, bound, dt, rng.standard_normal(k),
                                   rng.random(k), rng.random(k))
        steps += 1
        x[live] = x_new
        hit = up | down
        t[live[hit]] = steps * dt
        upper[live[up]] = True
        done[live[hit]] = True
    return upper, t


class DDMTrigger(TrapClearedHandBack):
    """The DDM as a trigger: take over at +ξ, reset at −ξ, hands back like the scripted human.

    Args (``None`` = the scenario's value): ``threshold`` ξ, ``drift_gain`` k, ``baseline`` e_0,
    ``noise`` c (see the module docstring).
    """

    def __init__(self, threshold: float | None = None, drift_gain: float | None = None,
                 baseline: float | None = None, noise: float | None = None):
        for key, val in (("threshold", threshold), ("drift_gain", drift_gain),
                         ("baseline", baseline), ("noise", noise)):
            if val is not None and not (np.isfinite(val) and val >= 0):
                raise ValueError(f"DDMTrigger: {key} must be a finite number >= 0, got {val!r}")
        if noise is not None and noise == 0:
            raise ValueError("DDMTrigger: noise must be > 0")
        self._params = (threshold, drift_gain, baseline, noise)

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        threshold, gain, baseline, noise = self._params
        h = scenario.human
        self.threshold = scenario.decision.threshold if threshold is None else threshold
        self.drift_gain = h.ddm_drift_gain if gain is None else gain
        self.baseline = h.ddm_baseline if baseline is None else baseline
        self.noise = h.ddm_noise if noise is None else noise
        self.evidence = np.zeros((num_worlds, num_robots))  # x, [W, R]
        self.streams = WorldStreams(num_worlds, num_robots, 1, 2)
        self.streams.reset(np.arange(num_worlds), [np.random.default_rng(s) for s in seeds])
        self._reset_hand_back(scenario, num_worlds, num_robots)

    def reset_worlds(self, worlds, seeds) -> None:
        self.evidence[worlds] = 0.0
        self.streams.reset(np.asarray(worlds), [np.random.default_rng(s) for s in seeds])
        self._reset_hand_back_worlds(worlds)

    def take_over(self, s: Situation, driving: np.ndarray) -> np.ndarray:
        normal, uniform = self.streams.next()  # drawn every step: streams stay aligned
        # ddm_step, then: take over at +ξ while watching (in distress, alive, not driven);
        # evidence only accumulates while watching, −ξ (robot judged fine) and a take-over
        # reset it. Two compiled passes around numpy's exp (the bridge probabilities: the
        # same exp as ddm_step's, bit for bit).
        shape = driving.shape
        x = np.empty(shape)  # [W, R] x_{k+1}
        exponent = np.empty((2, *shape))  # [2, W, R] of the up and down bridges
        ddm_advance(self.evidence, self.drift_gain, s.decision_information, self.baseline,
                    self.noise, np.sqrt(s.dt), self.threshold, s.dt, normal, x, exponent)
        up, evidence = np.empty(shape, dtype=bool), np.empty(shape)
        ddm_decide(self.evidence, x, np.exp(exponent), self.threshold, uniform, s.in_distress,
                   s.alive, driving, up, evidence)
        self.evidence = evidence
        return up

    def info(self) -> dict[str, np.ndarray]:
        return {"ddm_evidence": self.evidence.copy()}


class DDMHuman(ComposedHuman):
    """:class:`DDMTrigger` × the scripted :class:`~.scripted.DetourControl`."""

    name = "ddm"

    def __init__(self, threshold: float | None = None, drift_gain: float | None = None,
                 baseline: float | None = None, noise: float | None = None,
                 speed: float | None = None, clearance: float | None = None):
        super().__init__(DDMTrigger(threshold, drift_gain, baseline, noise),
                         DetourControl(speed, clearance))
