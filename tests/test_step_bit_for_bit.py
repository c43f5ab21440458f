"""Every trajectory of ``hmrcs_v0`` and of the vector env, pinned bit for bit.

The step's implementation is tuned for speed (``hmrcs bench env``); this test says that no
tuning changed what a user sees. Each case runs whole episodes and hashes (sha256), component
by component, everything the env hands out: the observations, rewards, terminations and
truncations, the info dicts (keys in order, each value's Python type and exact bits), the
global state at every step, the episode metrics and waits, and (where recording) the trace.

How the reference digests were made: :func:`digests` below, run for each case of ``CASES``
on the code of commit 7dcd7bb ("package data for the operator console's static page"),
before the step was tuned, printed with ``python tests/test_step_bit_for_bit.py`` (the
trace digests leave out the header's description of the scenario, which changes whenever the
scenario format gains a field, as the ``[operators]`` section of f321ae6 did). Re-pinned
once since, for what issue 23 changed on purpose, and only in these components: ``infos``
and ``trace`` (every operator's info keys are there at reset too, so a DDM human's
``ddm_evidence`` reads 0.0 at row 0 instead of first appearing at step 1), and ``obs`` of
the two replaying cases (a colliding robot's potential reads the observation space's new
bound, 1.19 in paper_sim, instead of 1.27); rewards, dones, the state, the metrics and every
other case are unchanged. A mismatch
names the case and the component that changed. (The digests hold on any machine where that
commit reproduces itself bit for bit; a libm or numpy build that rounds ``exp`` or
``tanh`` differently would show up here first.)
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest

from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, MEMORY, OperatorCommand


class _Digest:
    """sha256 of a stream of env outputs: dicts (keys in order), arrays (dtype, shape, bytes),
    Python scalars (type and repr: a float's repr is its exact value)."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()

    def feed(self, x: Any) -> None:
        if isinstance(x, dict):
            self.h.update(b"{")
            for k, v in x.items():
                self.h.update(repr(k).encode())
                self.feed(v)
            self.h.update(b"}")
        elif isinstance(x, (list, tuple)):
            self.h.update(b"[")
            for v in x:
                self.feed(v)
            self.h.update(b"]")
        elif isinstance(x, np.ndarray):
            self.h.update(f"{x.dtype.str}{x.shape}".encode())
            self.h.update(np.ascontiguousarray(x).tobytes())
        else:
            self.h.update(f"{type(x).__name__}:{x!r};".encode())

    def hex(self) -> str:
        return self.h.hexdigest()[:16]


_COMPONENTS = ("obs", "rewards", "dones", "infos", "state", "metrics", "trace")

#: Header entries that describe the scenario, not the episode: they change when the scenario
#: format gains a field (its hash is pinned by test_scenario_validation), so they are left out.
_SCENARIO_HEADER = ("scenario_config", "scenario_hash")


def _step_header(trace) -> dict[str, Any]:
    return {k: v for k, v in trace.header.items() if k not in _SCENARIO_HEADER}


def _episode(d: dict[str, _Digest], env, supervisor, seed: int, rng) -> None:
    """One ``hmrcs_v0`` episode into the digests ``d``: orders from ``supervisor`` (an FSA) or
    uniformly random from ``rng`` (then help orders, holds and collisions happen)."""
    if supervisor is not None:
        supervisor.reset()
    obs, infos = env.reset(seed=seed)
    d["obs"].feed(obs)
    d["infos"].feed(infos)
    d["state"].feed(env.state())
    while env.agents:
        if supervisor is not None:
            actions = supervisor.act(obs, infos)
        else:
            actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        d["obs"].feed(obs)
        d["rewards"].feed(rewards)
        d["dones"].feed([terms, truncs, list(env.agents)])
        d["infos"].feed(infos)
        d["state"].feed(env.state())
    d["metrics"].feed(env.episode_metrics())
    c = env.engine.counters
    d["metrics"].feed([list(c.waits[0][r]) for r in range(env.engine.num_robots)])
    if env._tracer is not None:
        trace = env.trace(supervisor="fsa")
        d["trace"].feed([_step_header(trace), trace.arrays, trace.events])


def _vector(d: dict[str, _Digest], human: str, steps: int) -> None:
    """Four worlds with random orders, past an auto-reset (the episode of 2000 steps), world 1
    traced."""
    env = HMRCSVectorEnv(4, scenario="paper_sim", human=human, trace_worlds=[1])
    obs, infos = env.reset(seed=[3, 4, 5, 6])
    d["obs"].feed(obs)
    d["infos"].feed(infos)
    rng = np.random.default_rng(7)
    for _ in range(steps):
        obs, rewards, terms, truncs, infos = env.step(rng.integers(0, 3, (4, 3)))
        d["obs"].feed(obs)
        d["rewards"].feed(rewards)
        d["dones"].feed([terms, truncs])
        d["infos"].feed(infos)
        d["state"].feed(env.state())
    d["metrics"].feed({k: getattr(env.engine.counters, k) for k in (
        "switches", "interventions", "reloads", "collisions", "min_obstacle_distance",
        "tracking_error_sum", "max_tracking_error", "steps", "time_to_target")})
    for trace in env.pop_traces() + [env.trace(1)]:
        d["trace"].feed([_step_header(trace), trace.arrays, trace.events])


class ReplayingOperator:
    """A knowledge-base-like operator (cheap, no LSTM): it drives a robot in distress from
    memory (MEMORY, the KT stack) towards the desired point for 40 steps, then hands back;
    every third reload reports ``failed_reload`` and the human (HUMAN) drives instead. Its
    answers cover the engine's memory and failed-reload paths."""

    name = "replaying"

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.left = np.zeros((num_worlds, num_robots), dtype=np.int64)  # steps left driving
        self.kind = np.zeros((num_worlds, num_robots), dtype=np.int8)
        self.reloads = 0

    def reset_worlds(self, worlds, seeds) -> None:
        self.left[worlds] = 0
        self.kind[worlds] = 0

    def step(self, s) -> OperatorCommand:
        start = s.in_distress & s.alive & (self.left == 0)
        failed = np.zeros(start.shape, dtype=bool)
        for w, r in zip(*np.nonzero(start)):  # (rare: one entry per take-over)
            self.reloads += 1
            failed[w, r] = self.reloads % 3 == 0
            self.kind[w, r] = HUMAN if failed[w, r] else MEMORY
        self.left = np.where(start, 40, np.maximum(self.left - 1, 0))
        driving = self.left > 0
        status = np.where(driving, self.kind, np.where(s.in_distress, DECIDING, IDLE))
        aim = s.desired_position - s.position
        return OperatorCommand(status=status.astype(np.int8),
                               reference_position=s.position.copy(),
                               reference_velocity=np.where(driving[..., None], 0.5 * aim, 0.0),
                               info={"failed_reload": failed,
                                     "replay_steps_left": self.left.astype(float)})


def _human(name: str) -> Any:
    """A case's operator: a model's name, or an arrangement of the operators module."""
    from hmrcs_marl.human_models import make_human
    from hmrcs_marl.human_models.operators import PerRobotOperators, SharedOperator

    if name == "shared":  # one DDM human for the three robots, the others queue
        return SharedOperator("ddm")
    if name == "per_robot":
        return PerRobotOperators(["ddm", "scripted", "ddm"])
    if name == "replaying":
        return ReplayingOperator()
    return make_human(name)


#: The reward extensions, all on (``penalized`` cases: every branch of the engine's reward).
PENALTIES = {f"reward__{k}": v for k, v in (
    ("switch_penalty", 0.5), ("intervention_penalty", 2.0), ("collision_penalty", 3.0),
    ("safety_depth_penalty", 0.25), ("tracking_penalty", 0.125), ("help_penalty", 0.75))}


def digests(case: str) -> tuple[str, ...]:
    """The digests of one case of :data:`CASES` (see the module docstring)."""
    d = {k: _Digest() for k in _COMPONENTS}
    kind, human, *rest = case.split("/")
    human = _human(human)
    if kind == "vector":
        _vector(d, human, int(rest[0]))
        return tuple(d[k].hex() for k in _COMPONENTS)
    scenario, seeds = rest[0], [int(s) for s in rest[1].split(",")]
    max_cycles = int(rest[2]) if len(rest) > 2 else None
    overrides = PENALTIES if kind == "penalized" else {}
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human, max_cycles=max_cycles,
                                record_trace=(kind == "fsa"), **overrides)
    sup = FSASupervisor(env.scenario) if kind == "fsa" else None
    rng = np.random.default_rng(11)
    for s in seeds:  # (one env for all seeds: a reset leaves nothing behind)
        _episode(d, env, sup, s, rng)
    env.close()
    return tuple(d[k].hex() for k in _COMPONENTS)


#: case → its digests in ``_COMPONENTS`` order, made at commit 7dcd7bb (see the module
#: docstring). A case is ``orders/human/scenario/seeds[/max_cycles]`` (orders: ``fsa``,
#: ``random`` or ``penalized``: random with :data:`PENALTIES`) or ``vector/human/steps``.
CASES: dict[str, tuple[str, ...]] = {
    "fsa/ddm/paper_experiment/1/800": (
        "dd98dafc065215c0", "582b122872af661f", "c58c833b42b00aa8", "fe25412bcf05eb25",
        "5e8c1339f1a918b3", "7265a20b6efec251", "41be801e37c43e58"),
    "fsa/ddm/paper_sim/1": (
        "4e84ab790aaae182", "d28eaba9776ad314", "3cf478b6f4999ac2", "71169b64399ab511",
        "5ccdd6a868269530", "261ab351ff477c11", "33418938b80841f4"),
    "fsa/per_robot/paper_sim/3": (
        "2a52d919f1833d2f", "96eec237827fad6a", "3cf478b6f4999ac2", "06706be277d3e18a",
        "25da65dcff67cc2c", "5c4d10a1e9b4f684", "fcc7d9b496f7a15f"),
    "fsa/replaying/paper_sim/2": (
        "2706b0f4617139a1", "62f89efc2014f1ad", "b48ab3327dd7d648", "4162fa6b901c5b0c",
        "fefdb462694b953b", "249cbe76c404127c", "b03c5827d8c23970"),
    "fsa/scripted/paper_experiment/0/800": (
        "0b3a7dc5dcead9df", "78be3571c5d090d1", "c58c833b42b00aa8", "2aeab007392b2e47",
        "844633bdda44221f", "3adf90d33cd8c269", "05e9cd4e49f01e4f"),
    "fsa/scripted/paper_sim/0": (
        "2a52d919f1833d2f", "96eec237827fad6a", "3cf478b6f4999ac2", "01bd6c6507c882c2",
        "25da65dcff67cc2c", "5c4d10a1e9b4f684", "0eea020fcff1b73c"),
    "penalized/replaying/paper_sim/6/800": (
        "21427257f260b3b4", "510f94960ff62170", "97fd00f53b4a9468", "ca439760c9332e79",
        "7b97d569fd3ee069", "945b3f808a2b217f", "e3b0c44298fc1c14"),
    "random/ddm/paper_sim/4/1000": (
        "7a01513179edca15", "5a68cd9d2ff83ef8", "91deae0e4eb0a72a", "c2afb1c859759ddc",
        "83bfc593bcd27959", "75e69658f1b4339c", "e3b0c44298fc1c14"),
    "random/shared/paper_sim/5/1000": (
        "598579591c989c5f", "461a5861dc22a501", "91deae0e4eb0a72a", "b6f908fe87fec7df",
        "488ec7035e0370df", "cb1fc96b209105c6", "e3b0c44298fc1c14"),
    "vector/ddm/2100": (
        "947c9331d6cbe8cf", "ffdc667149653216", "3e2d51db5858fcd3", "b4102353ebddfa06",
        "690a74ffc24d927c", "20174a0cd2d76ff8", "fc0f56540c2174f6"),
    "vector/replaying/300": (
        "a390514ce3419c62", "4d12993ece388507", "15cd4c150657124c", "36304c9e4d329455",
        "dd06508911b2f355", "59a6be91a13a6fdc", "701b244cb9b0b496"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectories_are_bit_for_bit_the_reference(case):
    got = digests(case)
    changed = [k for k, a, b in zip(_COMPONENTS, got, CASES[case]) if a != b]
    assert not changed, f"{case}: {changed} differ from the reference (now {got})"


if __name__ == "__main__":  # print the digests of the current code (see the docstring)
    import sys

    for case in sys.argv[1:] or sorted(CASES):
        d = [f'"{x}"' for x in digests(case)]
        print(f'    "{case}": (\n        {", ".join(d[:4])},\n        {", ".join(d[4:])}),',
              flush=True)
