"""``hmrcs_v0``: three robots, a task supervisor per robot, and a human in the loop.

Description
-----------
Planar robots follow motion tasks ρ_md(t) through obstacles under null-space-based behavioral
control (Huang et al., FITEE 2022). Each agent is one robot's *task supervisor*: at every step
it picks the robot's priority order (which elementary task has precedence). When a robot is in
distress — it asks for help (WT), or its task tracking error passes the alert level near
obstacles — the env asks its *operator* (a human model, possibly wrapped by a knowledge base),
which may take over (HT: human ≻ obstacle avoidance, or KT: memory ≻ obstacle avoidance) and
hands back when the danger is past. While the operator drives, the agent's action is ignored.

Action Space
------------
``Discrete(K)`` per agent over the scenario's priority orders, in file order; by default
``0 = MT`` (motion ≻ obstacle), ``1 = OT`` (obstacle ≻ motion), ``2 = WT`` (obstacle ≻ hold:
stop and request help).

Observation Space
-----------------
``Box(float32)`` per agent, ``3 + O + 3 + M + (R − 1)`` values (21 for the paper scenarios):

=====================  ======  =========================================================
block                  size    meaning
=====================  ======  =========================================================
position               2       estimated position P_i (m) — eq 9; saturated at the
                               workspace's edge (the scene's box ± 5.2 m, see below)
potential              1       potential field value V_i — eq 10, saturated:
                               ``min(V_i, V_c)``, V_c = ½ λ (1/d_c − 1/d_o)² one
                               obstacle's potential at the collision distance d_c
                               (robot + obstacle radius; 1.19 in paper_sim)
obstacle_distance      O       distance to each obstacle D_i,o (m) — eq 9; an obstacle not
                               detected or beyond the sensor range reads the sensor range
tracking_error         2       e_i = ρ_md − p̂ (m) — eq 23 (extra: makes the state Markov);
                               each component saturated at ± 2ξ (8 m)
time                   1       t / horizon (extra)
mode                   M       one-hot of the robot's mode at the last step (MT, OT, WT, HT,
                               KT) (extra)
robot_distance         R − 1   distance to each other robot, clipped at sensor range (extra)
=====================  ======  =========================================================

For large scenes the scenario's ``[observation] layout = "nearest"`` gives a fixed-size
observation instead, ``3 + 3 + M + 2 + 4·k_o + 4·k_r`` values (61 with the defaults
``nearest_obstacles = k_o = 8``, ``nearest_robots = k_r = 4``) whatever the number of obstacles
and robots (the paper's layout stays the default):

=====================  ======  =========================================================
block                  size    meaning
=====================  ======  =========================================================
position               2       as in the paper layout
potential              1       as in the paper layout
tracking_error         2       as in the paper layout
time                   1       as in the paper layout
mode                   M       as in the paper layout
frame                  2       the robot frame's x axis in world coordinates (cos θ, sin θ):
                               the desired motion direction — along ρ̇_md, or towards ρ_md
                               when the motion task stands still, the world's x axis when
                               both are zero
nearest_obstacles      4 k_o   the k_o nearest *visible* obstacles (detected, within sensor
                               range), nearest first (ties: lower index first), each
                               ``(x, y, distance, present)``: x, y the obstacle's offset
                               p_o − p̂ in the robot frame (m), distance ‖p̂ − p_o‖ (m),
                               present 1; the slots past the last visible one all 0
nearest_robots         4 k_r   the k_r nearest other robots within sensor range, likewise
=====================  ======  =========================================================

The offsets are in the robot's frame (x along its desired motion direction, the frame the
knowledge base's situations use) rather than the world's, so a policy shared by robots whose
lanes point in different directions sees the same picture for the same situation; ``frame``
turns them back into world offsets. The bounds of x, y are ± the sensor range, of the distance
0 to the sensor range, of ``present`` and ``frame`` 0/−1 to 1.

With this layout, where the grid spares each robot 100 or more of the obstacles and robots the
dense search measures (from their number and the area they spread over:
:func:`hmrcs_marl._neighbours.auto_index`; e.g. fleet_100, or paper_sim tiled 11 times, 33
robots and 88 obstacles), the scenario's ``[sensing] index = "auto"`` (the default) senses
through a uniform grid (:mod:`hmrcs_marl._neighbours`): a robot measures only the obstacles
and robots near it, so the cost of a step per robot does not grow with the scene. The results
are those of the dense search (``index = "dense"``), bit for bit.

``env.unwrapped.observation_layout`` lists the blocks. The bounds are finite and each
block's range is within a small factor of what the episodes reach, so a normalising wrapper
(SuperSuit's ``normalize_obs_v0``) sees every block vary (:mod:`hmrcs_marl.envs._observations`
derives them): position — the workspace, i.e. the box around starts, targets, obstacles and
the motion tasks' paths, widened by the sensor range plus the largest of ``d_safe``, the
activation radius and the human's clearance (5.2 m in the shipped scenarios); potential — 0 to
V_c; distances — 0 to the sensor range; tracking error — ± 2ξ (or the motion paths minus the
workspace where that is narrower); time, mode — 0 to 1. Position, potential and tracking error
are clipped to their bounds (the saturation above), so every observation lies in the space
even when outliers drag the estimate away; the paper's runs (FSA, the shipped RLTS and PPO
supervisors, random orders) never reach them: the clip changes nothing there.

Rewards
-------
Eq 24-26 per robot: ``r = −15 tanh(eᵀe Δt − k_r) − 12·[closer than d_safe to an obstacle]``,
with the true tracking error. Six extensions for training, all 0 in the shipped scenarios (so
the reward is exactly eq 24-26; ``hmrcs train`` sets some of them):

=========================  ================================================================
``reward.``                subtracted
=========================  ================================================================
``switch_penalty``         on a step the robot's mode changes
``intervention_penalty``   on the step an operator takes the robot over
``collision_penalty``      on the step the robot collides
``safety_depth_penalty``   per metre inside d_safe, on the steps the supervisor's order (not
                           the operator) drives the robot
``tracking_penalty``       per metre of tracking error, on those steps
``help_penalty``           on a step the supervisor's order requests help (WT)
=========================  ================================================================

Starting State
--------------
The scenario's start positions, at rest; newly detected obstacles unknown. Noise (UWB,
disturbances) is drawn from generators seeded through ``reset(seed=...)``.

Episode End
-----------
Truncation after ``max_cycles`` steps (default: horizon · F = 2000). Termination of a robot
that collides (closer than robot + obstacle radius, or 2 robot radii to another robot) when
the scenario's ``episode.terminate_on_collision`` is true; a terminated robot stops and stays an
obstacle for the others. With ``episode.hard_reset_time`` > 0 (an extension: the
fleet-learning benchmark's hard reset) such a robot is not terminated: it stands still, in
distress, until an operator has taken it over (HUMAN) for that time (without a pool, its own
operator at once), and then stands again where it last stood safe, its supervisor's again.

State
-----
``env.state()`` and ``env.state_space`` (PettingZoo's convention): the global state a
centralized critic needs, ``Box(float32)`` of ``1 + R · (2 + 2 + 1 + M + 4 + 1 + O)`` values
(70 for the paper scenarios) with finite bounds — the time, then for every robot its true
position, velocity, tracking error, one-hot mode, one-hot operator state, distress flag and
true obstacle distances (layout and bounds: :mod:`hmrcs_marl.envs._state`, ``docs/trainers.md``).

Info
----
``infos[agent]``, every value a number, a bool or a small float array, with the same keys,
types and shapes at the reset and at every step, whatever the human model, pool or knowledge
base (trainers such as TorchRL build their specs from the reset's infos; the operator's keys
come from its ``initial_info()``, :mod:`hmrcs_marl.human_models.base`): ``mode`` (the mode
at the last step, an index into ``env.scenario.mode_names`` — MT, OT, WT, HT, KT — and −1
before the first step),
``position`` (true), ``estimated_position``, ``desired_position``, ``tracking_error``,
``decision_information``, ``min_obstacle_distance`` (true), ``nearest_detected_obstacle``
(estimated; inf if none), ``help_requested``, ``in_distress``, ``intervention`` (the operator
state, an index into :data:`~hmrcs_marl.human_models.STATUS_NAMES`: 0 idle, 1 deciding, 2 human,
3 memory — at 2 or 3 the supervisor's order was ignored on this step, so a trainer may leave
the step out of its loss), ``interventions``, ``reloads``, ``failed_reloads``, ``waiting_s``
(decision waiting time so far; a wait no take-over has ended counts up to now),
``unanswered_distress_s`` (that open part; frozen when the robot stops), ``last_waiting_s``
(decision waiting time of the latest take-over; −1 before one — not NaN, which no equality
test, PettingZoo's seed test included, can match), ``switches``, ``collided``; with hard
resets (``episode.hard_reset_time > 0``) ``awaiting_reset`` (the robot collided and stands
still until an operator has spent that time on it, taking it over) and ``hard_resets`` (done
this episode); plus whatever the operator reports (e.g. ``ddm_evidence``, ``recording_exhausted``,
``queued``; a knowledge base: ``kb_match_distance``, ``kb_confidence``, ``kb_memory``,
``failed_reload``). ``env.describe(infos[agent])`` gives the names for a person:
``{"mode": "HT", "intervention": "human"}``. The same keys, as ``[B, R]`` arrays, are the vector
env's infos.

Arguments
---------
``scenario`` (name, path or :class:`~hmrcs_marl.config.Scenario`, default ``"paper_sim"``),
``human`` (``"scripted"``, ``"ddm"``, ``"recorded:FILE"``, a registered name, or an operator
object; default: the scenario's ``human.model``), ``record_humans`` (a path: every human
intervention is written there in the recorded-human format), ``record_trace`` (True: record
the episode; ``env.trace()`` returns its :class:`~hmrcs_marl.envs.trace.Trace`, rows so far;
``docs/traces.md``), ``max_cycles``, ``render_mode`` (``"human"`` or ``"rgb_array"``: frames
drawn from the episode's trace, so a render mode turns recording on;
:mod:`hmrcs_marl.envs.rendering`), ``filter_factory`` (per-robot filterpy filters instead of
the batched Kalman filter), and scenario overrides as
``section__field=value`` (e.g. ``safety__d_safe=2.0``; numpy numbers are accepted).
``reset(seed=...)``: None, a non-negative integer, a one-element list of one, or a
``np.random.SeedSequence``. ``reset()`` without a seed after a seeded reset continues from it
(the next child of the last episode's root seed, as gymnasium's ``np_random`` goes on), so
``reset(seed=0); reset(); reset()`` is the same three episodes every time; without any seed
yet it draws fresh entropy. A human model given by name (or the scenario's default) is put
under the scenario's ``[operators]`` pool (:func:`~hmrcs_marl.human_models.pool.with_operators`);
an object is used as given. Each bad argument (a negative, float, string or bool seed, a bool
action or ``max_cycles``, ``scenario=None``, ``step()`` or ``render()`` before ``reset()``)
gets an error that names it and says what was expected. The AEC env (``env()``,
``raw_env()``: :class:`HMRCSAECEnv`) checks each action at its agent's turn: ``step(None)`` is
for a terminated or truncated agent only (PettingZoo's API), and for a live one it raises a
``ValueError`` naming the agent, as a bad order does.

Version History
---------------
* v0: initial release. Since 0.2: infos are numeric (``mode`` and ``intervention`` as codes,
  ``last_waiting_s`` −1 before a take-over), and ``state()``/``state_space``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._arguments import check_max_cycles, load_env_scenario
from hmrcs_marl.envs._engine import Engine
from hmrcs_marl.envs._state import global_state, state_bounds
from hmrcs_marl.envs.rendering import Renderer
from hmrcs_marl.envs.trace import TraceRecorder
from hmrcs_marl.human_models import STATUS_NAMES, HumanOperator, make_human
from hmrcs_marl.human_models.pool import with_operators
from hmrcs_marl.human_models.recorded import InterventionRecorder

__all__ = ["parallel_env", "env", "raw_env", "HMRCSParallelEnv", "HMRCSAECEnv"]


def _no_wait_yet(wait: float) -> float:
    """The latest take-over's waiting time, −1 before any (the engine holds NaN)."""
    return -1.0 if wait != wait else wait


class HMRCSParallelEnv(ParallelEnv):
    """The PettingZoo ParallelEnv (see the module docstring for the full doc page)."""

    metadata = {"name": "hmrcs_v0", "render_modes": ["human", "rgb_array"], "render_fps": 20,
                "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | Scenario = "paper_sim",
        human: str | HumanOperator | None = None,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        filter_factory: Callable[..., Any] | None = None,
        record_humans: str | Path | InterventionRecorder | None = None,
        record_trace: bool = False,
        **overrides: Any,
    ):
        sc = load_env_scenario(scenario, overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} "
                             f"or None, got {render_mode!r}")
        max_cycles = check_max_cycles(max_cycles)
        self.scenario = sc
        self.metadata = {**self.metadata, "render_fps": sc.scenario.sampling_frequency}
        self.render_mode = render_mode
        self.human = make_human(sc.human.model if human is None else human)
        if human is None or isinstance(human, str):  # the scenario's [operators]: a pool
            self.human = with_operators(self.human, sc)
        self._roots: list[np.random.SeedSequence] | None = None  # the last episode's root
        if record_humans is not None and not isinstance(record_humans, InterventionRecorder):
            record_humans = InterventionRecorder(record_humans, sc)
        self.recorder = record_humans
        self.engine = Engine(sc, self.human, 1, max_cycles, filter_factory, record_humans)
        self.possible_agents = [f"robot_{i}" for i in range(len(sc.robots))]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}  # agent → robot
        self._agent_set = frozenset(self.possible_agents)
        self._num_orders = len(sc.order_names)
        self.agents: list[str] = []
        self.observation_layout = self.engine.layout
        low, high = self.engine.obs_low, self.engine.obs_high  # finite: see _observations
        # spaces built once and stored in dicts (a functools.cache would keep the env alive)
        self._observation_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._action_spaces = {
            a: spaces.Discrete(len(sc.order_names)) for a in self.possible_agents}
        self._state_low, self._state_high = state_bounds(sc, max_cycles)
        self.state_space = spaces.Box(self._state_low, self._state_high, dtype=np.float32)
        self._done = True
        self._reset_once = False  # (step/render before the first reset: say so)
        self._renderer = None
        if not isinstance(record_trace, (bool, np.bool_)):
            raise TypeError(f"record_trace: expected True or False, got {record_trace!r}")
        # the trace recorder (hmrcs_marl.envs.trace); rendering draws from it too
        self._tracer = None
        if record_trace or render_mode is not None:
            self._tracer = TraceRecorder(self.engine, [0])

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def state(self) -> np.ndarray:
        """The global state ``[S]`` float32 (see State in the module docstring)."""
        if not self._reset_once:
            raise RuntimeError("hmrcs_v0: call reset() before state()")
        return global_state(self.engine, self._state_low, self._state_high)[0]

    def describe(self, info: dict[str, Any]) -> dict[str, str | None]:
        """The names behind one agent's info codes: ``{"mode": "HT", "intervention":
        "human"}`` (``mode`` None before the first step)."""
        m = int(info["mode"])
        return {"mode": self.scenario.mode_names[m] if m >= 0 else None,
                "intervention": STATUS_NAMES[int(info["intervention"])]}

    # ------------------------------------------------------------------ api
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None and self._roots is not None:  # go on from the last seeded episode
            self._roots = [r.spawn(1)[0] for r in self._roots]
        else:
            self._roots = Engine.world_roots(seed, 1)
        self.engine.reset(self._roots)
        self.agents = list(self.possible_agents)
        self._done = False
        self._reset_once = True
        if self._tracer is not None:
            self._tracer.start(seeds=[seed[0] if isinstance(seed, list) else seed])
        obs, infos = self._observations(), self._infos()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self._reset_once:
            raise RuntimeError("hmrcs_v0: call reset() before step()")
        if self._done or not self.agents:
            raise RuntimeError("hmrcs_v0: step() called after the episode ended; call reset()")
        order = self._validate(actions)  # [1, R]
        eng = self.engine
        eng.step(order)
        w = eng.world
        rewards_w = eng.reward()  # [1, R]
        if self._tracer is not None:
            self._tracer.record(order, rewards_w)
        live = list(self.agents)
        obs, infos = self._observations(live), self._infos(live)
        # the per-agent numbers as Python floats and bools, read once per array
        rewards_all, alive = rewards_w[0].tolist(), w.alive[0].tolist()  # [R] each
        truncated = bool(w.step_count[0] >= eng.max_cycles)
        index = self._index
        rewards = {a: rewards_all[index[a]] for a in live}
        terms = {a: not alive[index[a]] for a in live}
        truncs = dict.fromkeys(live, truncated)
        self.agents = [a for a in live if not (terms[a] or truncated)]
        self._done = not self.agents
        if self._done and self.recorder is not None:
            self.recorder.save()  # atomic: the file always holds whole episodes
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def _idx(self, agent: str) -> int:
        return self._index[agent]

    def _validate(self, actions: dict[str, Any]) -> np.ndarray:
        """The live agents' orders as ``[1, R]`` int64 (0 for the stopped robots), or the
        error that names the bad agent or action."""
        if not isinstance(actions, dict):
            raise TypeError(f"hmrcs_v0: actions must be a dict {{agent: order}}, got "
                            f"{type(actions).__name__}")
        if not self._agent_set.issuperset(actions):
            unknown = sorted(set(actions) - self._agent_set)
            raise KeyError(f"hmrcs_v0: unknown agent(s) {unknown}; agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"hmrcs_v0: no action for live agent(s) {missing}")
        order = [0] * len(self.possible_agents)
        index = self._index
        for a in self.agents:
            order[index[a]] = self._order(a, actions[a])
        return np.array([order], dtype=np.int64)

    def _order(self, agent: str, v: Any) -> int:
        """A live agent's action as an order index, or the error that names the agent."""
        if type(v) is not int:  # (the common case first: a plain int)
            ok = (isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
                  ) or (isinstance(v, np.ndarray) and v.shape == ()
                        and np.issubdtype(v.dtype, np.integer))
            if not ok:
                self._bad_action(agent, v)
        order = int(v)
        if not 0 <= order < self._num_orders:
            self._bad_action(agent, v)
        return order

    def _bad_action(self, agent: str, v: Any) -> None:
        k = self._num_orders
        raise ValueError(
            f"hmrcs_v0: action for {agent} must be an integer in [0, {k}) "
            f"({', '.join(f'{i}={n}' for i, n in enumerate(self.scenario.order_names))}),"
            f" got {v!r}")

    def _observations(self, agents: list[str] | None = None) -> dict[str, np.ndarray]:
        obs = self.engine.observations()[0]  # [R, D]; each agent's row is a view
        index = self._index
        return {a: obs[index[a]] for a in (agents or self.agents)}

    def _infos(self, agents: list[str] | None = None) -> dict[str, dict]:
        eng, w = self.engine, self.engine.world
        c = eng.counters
        # each [1, R] array read once into Python numbers (tolist: the same int, float and
        # bool values as int(), float() and bool() of its elements; [0]: the one world), the
        # [1, R, 2] ones copied once (each agent's value is its row of the copy)
        mode = eng.prev_mode.tolist()[0]  # index into scenario.mode_names, -1: none
        position, estimated, desired, error = (list(a[0].copy()) for a in (
            w.position, w.est_position, w.desired_position, w.tracking_error))  # R rows [2]
        decision = w.decision_information.tolist()[0]
        min_distance = w.min_obstacle_distance.tolist()[0]
        nearest = w.nearest_detected_distance.tolist()[0]  # (nearest_detected_obstacle())
        help_requested, in_distress = eng.help_requested.tolist()[0], eng.in_distress.tolist()[0]
        status = eng.status.tolist()[0]  # index into STATUS_NAMES
        interventions, reloads = c.interventions.tolist()[0], c.reloads.tolist()[0]
        failed_reloads, switches = c.failed_reloads.tolist()[0], c.switches.tolist()[0]
        takeover_waiting, unanswered = (c.takeover_waiting_s.tolist()[0],
                                        c.unanswered_distress_s.tolist()[0])
        last_wait = [_no_wait_yet(x) for x in eng.last_wait.tolist()[0]]
        collided = w.collided.tolist()[0]
        hard_reset = eng.hard_reset  # (episode.hard_reset_time > 0)
        awaiting = w.awaiting_reset.tolist()[0] if hard_reset else None
        resets = eng.hard_resets.tolist()[0] if hard_reset else None
        extra = [(key, np.asarray(arr)[0].tolist()) for key, arr in eng.command_info.items()]
        out = {}
        index = self._index
        for a in agents or self.agents:
            i = index[a]
            info = out[a] = {
                "mode": mode[i],
                "position": position[i],
                "estimated_position": estimated[i],
                "desired_position": desired[i],
                "tracking_error": error[i],
                "decision_information": decision[i],
                "min_obstacle_distance": min_distance[i],
                "nearest_detected_obstacle": nearest[i],
                "help_requested": help_requested[i],
                "in_distress": in_distress[i],
                "intervention": status[i],
                "interventions": interventions[i],
                "reloads": reloads[i],
                "failed_reloads": failed_reloads[i],
                "waiting_s": takeover_waiting[i] + unanswered[i],
                "unanswered_distress_s": unanswered[i],
                "last_waiting_s": last_wait[i],
                "switches": switches[i],
                "collided": collided[i],
            }
            if hard_reset:
                info["awaiting_reset"], info["hard_resets"] = awaiting[i], resets[i]
            for key, values in extra:
                info[key] = values[i]
        return out

    # ------------------------------------------------------------------ metrics
    def episode_metrics(self) -> dict[str, dict]:
        """Table 2 metrics so far, per robot (see :mod:`hmrcs_marl.metrics`)."""
        c, dt = self.engine.counters, self.scenario.dt
        return {a: c.robot_metrics(0, self._idx(a), dt) for a in self.possible_agents}

    # ------------------------------------------------------------------ trace
    def trace(self, supervisor: str | None = None):
        """The :class:`~hmrcs_marl.envs.trace.Trace` of the current (or just ended) episode,
        its rows so far; ``supervisor`` names it in the header. Needs ``record_trace=True``
        (or a ``render_mode``)."""
        if self._tracer is None:
            raise RuntimeError("hmrcs_v0: trace() needs parallel_env(record_trace=True)")
        if not self._reset_once:
            raise RuntimeError("hmrcs_v0: call reset() before trace()")
        return self._tracer.trace(supervisor=supervisor)

    # ------------------------------------------------------------------ render
    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("hmrcs_v0: render() called without a render_mode")
            return None
        if not self._reset_once:
            raise RuntimeError("hmrcs_v0: call reset() before render()")
        trace = self._tracer.trace(view=True)  # (views of the recorder's buffers)
        if self._renderer is None:
            self._renderer = Renderer(trace, self.render_mode)
        frame = self._renderer.draw(trace, trace.num_steps)
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        if self.recorder is not None and self.recorder.open:
            self.recorder.save()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(**kwargs: Any) -> HMRCSParallelEnv:
    """The ParallelEnv (see the module docstring)."""
    return HMRCSParallelEnv(**kwargs)


class HMRCSAECEnv(parallel_to_aec_wrapper):
    """PettingZoo's ``parallel_to_aec_wrapper`` of the ParallelEnv that checks each action
    when it is given: ``step(None)`` is only for an agent that is terminated or truncated
    (PettingZoo's API), and any other bad action is refused at its own agent's turn (the
    plain wrapper only collects them and hands them to the ParallelEnv at the last agent's)."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if (agent in self.terminations and not self.terminations[agent]
                and not self.truncations[agent]):
            if action is None:
                raise ValueError(
                    f"hmrcs_v0: step(None) for {agent}, which is neither terminated nor "
                    f"truncated: None is the action of a dead agent only; give {agent} an "
                    f"order, an integer in [0, {self.env._num_orders})")
            self.env._order(agent, action)  # (raises, naming the agent)
        super().step(action)


def raw_env(**kwargs: Any):
    """The AEC env without PettingZoo's order-enforcing wrapper (:class:`HMRCSAECEnv`)."""
    return HMRCSAECEnv(parallel_env(**kwargs))


def env(**kwargs: Any):
    """The AEC env: :class:`HMRCSAECEnv` (``parallel_to_aec``'s conversion, which checks each
    action at its agent's turn) inside PettingZoo's order-enforcing wrapper."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
