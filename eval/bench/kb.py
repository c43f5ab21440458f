"""``hmrcs bench kb``: the knowledge base's three speeds, each against a named peer in the run.

* **match** — latency of recognising one situation among 10 000 stored interventions
  (:meth:`MemoryIndex.match`), against the same search done by a Python loop over the memories
  with ``scipy.spatial.distance.directed_hausdorff`` (goal: p99 < 1 ms);
* **train** — wall time of the LSTM's 200 epochs after one intervention (~120 windows),
  against ``torch.nn.LSTM`` (bidirectional, same size, no peepholes) trained the same way, both
  on one torch thread (goal: < 10 s);
* **reload** — measured on paper_sim during the replay of a memorized trap: the reload control
  per step (``KnowledgeBaseAgent._reload_control``: hand-back and envelope checks, the LSTM on
  the robot's last 6 samples, clipping; goal: < 0.5 ms) and the knowledge base's whole step
  while reloading (its ``step`` minus the wrapped human's: also the per-step bookkeeping that
  runs whether it reloads or not), against one ``torch.nn.LSTM`` forward on the same window.

``--quick``: a smoke run (200 memories, 5 epochs on 20 windows; the reload measurement as
always, two paper_sim episodes), so the tests run the command; its numbers mean little.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from hmrcs_marl.agents.knowledge_base.situation import MemoryIndex
from hmrcs_marl.agents.knowledge_base.store import Memory
from hmrcs_marl.eval.bench.common import GOALS, require_peer
from hmrcs_marl.eval.runner import run_episode
from hmrcs_marl.human_models import make_human

__all__ = ["bench_match", "bench_train", "bench_reload", "run", "QUICK"]

#: ``--quick``: the keyword arguments of the match and training measurements.
QUICK = {"match": {"n": 200, "queries": 20}, "train": {"windows": 20, "epochs": 5}}


def _memories(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    z = np.zeros((1, 2))
    for i in range(n):
        k = int(rng.integers(1, 5))
        out.append(Memory(
            robot="robot_0", scenario="bench", episode=i, time_s=1.0, onset_to_takeover_s=0.0,
            duration_s=0.05, dt=0.05, handback="trap_cleared", origin=np.zeros(2),
            heading=np.array([1.0, 0.0]), key_obstacles=rng.uniform(-3, 3, (k, 2)),
            key_error=rng.uniform(-2, 2, 2), key_potential=float(rng.uniform(0, 0.05)),
            gamma=np.zeros((6, 5)), control=z, reference_position=z, reference_velocity=z,
            path=z, envelope_obstacles=z, max_tracking_error=4.0, confidence=1.0, id=i + 1))
    return out


def bench_match(n: int = 10_000, queries: int = 300) -> dict[str, float]:
    """p50/p99 latency (ms) of one match among ``n`` memories, ours and the loop peer."""
    # lazy: scipy is the [sweep] extra; the knowledge base's agent imports torch
    from scipy.spatial.distance import directed_hausdorff

    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseConfig

    cfg = KnowledgeBaseConfig()
    mems = _memories(n)
    index = MemoryIndex(mems)
    rng = np.random.default_rng(1)
    picks = rng.integers(0, n, queries)
    qs = [(mems[i].key_obstacles + rng.normal(0, 0.05, mems[i].key_obstacles.shape),
           mems[i].key_potential) for i in picks]

    def loop_peer(obs, pot):
        best, best_d = -1, np.inf
        for j, m in enumerate(mems):
            if len(m.key_obstacles) != len(obs):
                continue
            a = obs - obs.mean(0)
            b = m.key_obstacles - m.key_obstacles.mean(0)
            h = max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0])
            off = float(np.hypot(*(obs.mean(0) - m.key_obstacles.mean(0))))
            d = max(h / cfg.shape_tolerance, off / cfg.offset_tolerance,
                    abs(m.key_potential - pot) / cfg.potential_tolerance)
            if d <= 1.0 and d < best_d:
                best, best_d = j, d
        return best

    ours, peer, agree = [], [], 0
    for q in qs:
        t = time.perf_counter()
        row, _, _ = index.match(*q, cfg)
        ours.append(time.perf_counter() - t)
    for q in qs[:5]:  # the peer is slow (seconds per query): fewer queries
        t = time.perf_counter()
        p = loop_peer(*q)
        peer.append(time.perf_counter() - t)
        agree += int(p == index.match(*q, cfg)[0])
    o, p = np.array(ours) * 1e3, np.array(peer) * 1e3
    return {"memories": n, "match_p50_ms": float(np.percentile(o, 50)),
            "match_p99_ms": float(np.percentile(o, 99)),
            "peer_p50_ms": float(np.percentile(p, 50)),
            "ratio": float(np.percentile(p, 50) / np.percentile(o, 50)),
            "peer_agrees": agree / 5}


def bench_train(windows: int = 120, epochs: int = 200) -> dict[str, float]:
    """Wall time (s) of ``epochs`` on one intervention's windows: ours vs ``torch.nn.LSTM``."""
    # lazy: torch is the [rl] extra
    import torch

    from hmrcs_marl.agents.knowledge_base.lstm import PeepholeBiLSTM, single_thread, train_lstm

    g = torch.Generator().manual_seed(0)
    x = torch.randn(windows, 6, 5, generator=g)
    y = torch.randn(windows, 2, generator=g)
    t = time.perf_counter()
    train_lstm(PeepholeBiLSTM(100, generator=g), x, y, g, epochs=epochs)
    ours = time.perf_counter() - t

    class Peer(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lstm = torch.nn.LSTM(5, 100, batch_first=True, bidirectional=True)
            self.out = torch.nn.Linear(200, 2)

        def forward(self, z):
            _, (h, _) = self.lstm(z)
            return self.out(torch.cat([h[0], h[1]], -1))

    peer = Peer()
    opt = torch.optim.Adam(peer.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, 125, 0.2)
    t = time.perf_counter()
    with single_thread():  # as ours
        for _ in range(epochs):
            order = torch.randperm(windows, generator=g)
            for s in range(0, windows, 128):
                idx = order[s:s + 128]
                loss = torch.mean((peer(x[idx]) - y[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
            sched.step()
    peer_s = time.perf_counter() - t
    return {"windows": windows, "epochs": epochs, "train_s": ours, "peer_train_s": peer_s,
            "ratio": peer_s / ours}


def bench_reload(seed: int = 0) -> dict[str, float]:
    """The knowledge base's own cost per reload step on paper_sim (a memorized first trap
    replayed at both traps), against a ``torch.nn.LSTM`` forward on one window."""
    # lazy: torch is the [rl] extra
    import torch

    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.agents.knowledge_base.lstm import single_thread

    class Timed(KnowledgeBaseAgent):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.samples: list[float] = []  # the knowledge base's whole step, less the human's
            self.control_samples: list[float] = []  # its reload control alone

        def _reload_control(self, s, ref_pos, ref_vel):
            t = time.perf_counter()
            out = super()._reload_control(s, ref_pos, ref_vel)
            self.control_samples.append(time.perf_counter() - t)
            return out

        def step(self, s):
            reloading = self.reloading.any()
            inner = self.human.step
            spent = [0.0]

            def timed_human(view):
                t0 = time.perf_counter()
                out = inner(view)
                spent[0] = time.perf_counter() - t0
                return out

            self.human.step = timed_human
            n = len(self.control_samples)
            t = time.perf_counter()
            out = super().step(s)
            total = time.perf_counter() - t
            self.human.step = inner
            if reloading and self.reloading.any():
                self.samples.append(total - spent[0])
            elif len(self.control_samples) > n:  # a reload's last step: keep the pairs aligned
                self.control_samples.pop()
            return out

    with tempfile.TemporaryDirectory() as tmp:
        kb_file = Path(tmp) / "kb.sqlite"
        first = KnowledgeBaseAgent(make_human("ddm"), store=kb_file)
        run_episode("paper_sim", "fsa", first, seed)  # memorizes the first trap
        first.close()
        timed = Timed(make_human("ddm"), store=kb_file)
        run_episode("paper_sim", "fsa", timed, seed)  # reloads it at both traps
        timed.close()
    ours = np.array(timed.samples) * 1e3
    control = np.array(timed.control_samples) * 1e3
    peer = torch.nn.LSTM(5, 100, batch_first=True, bidirectional=True)
    w = torch.randn(1, 6, 5)
    times = []
    with torch.inference_mode(), single_thread():  # as ours
        for _ in range(300):
            t = time.perf_counter()
            peer(w)
            times.append(time.perf_counter() - t)
    p = np.array(times) * 1e3
    return {"reload_steps": int(ours.size), "reload_p50_ms": float(np.percentile(ours, 50)),
            "reload_p99_ms": float(np.percentile(ours, 99)),
            "control_p50_ms": float(np.percentile(control, 50)),
            "control_p99_ms": float(np.percentile(control, 99)),
            "peer_lstm_forward_p50_ms": float(np.percentile(p, 50)),
            "ratio": float(np.percentile(p, 50) / np.percentile(ours, 50))}


def run(quick: bool = False, memories: int | None = None) -> int:
    """``hmrcs bench kb``: the three measurements, printed (``memories``: how many stored
    interventions the match searches, default 10 000)."""
    require_peer("kb", "torch")
    quick = QUICK if quick else {"match": {}, "train": {}}
    match = {**quick["match"], **({} if memories is None else {"n": memories})}
    m = bench_match(**match)
    print(f"match among {m['memories']} memories: p50 {m['match_p50_ms']:.3f} ms, p99 "
          f"{m['match_p99_ms']:.3f} ms ({GOALS['kb_match'].text}); peer (Python loop + scipy "
          f"directed_hausdorff) p50 {m['peer_p50_ms']:.1f} ms → {m['ratio']:.0f}× faster; "
          f"same answer in {m['peer_agrees']:.0%} of the peer's queries")
    t = bench_train(**quick["train"])
    print(f"LSTM training after one intervention ({t['windows']} windows, {t['epochs']} "
          f"epochs): {t['train_s']:.2f} s ({GOALS['kb_train'].text}); peer torch.nn.LSTM "
          f"{t['peer_train_s']:.2f} s → ratio {t['ratio']:.2f}")
    r = bench_reload()
    print(f"reload control per step ({r['reload_steps']} steps: envelope checks, LSTM, "
          f"clipping): p50 {r['control_p50_ms']:.3f} ms, p99 {r['control_p99_ms']:.3f} ms "
          f"({GOALS['kb_reload'].text}); the knowledge base's whole step while reloading: p50 "
          f"{r['reload_p50_ms']:.3f} ms, p99 {r['reload_p99_ms']:.3f} ms; peer torch.nn.LSTM "
          f"forward p50 {r['peer_lstm_forward_p50_ms']:.3f} ms → ratio {r['ratio']:.2f} "
          f"(peer / our whole step)")
    return 0

