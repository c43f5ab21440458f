"""``hmrcs operate`` at the server level: a real aiohttp server on 127.0.0.1, real WebSocket
clients (aiohttp's), a small trap scenario (one robot in distress within a second) and the FSA,
so each test runs in a few seconds. The real browser:
``tests/human_models/web/test_operate_browser.py``."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp")

from helpers.operate import TRAP, Page, config, page, run, serving  # noqa: E402

from hmrcs_marl.eval.operate import OperateSession  # noqa: E402
from hmrcs_marl.human_models.recorded import load_recording  # noqa: E402
from hmrcs_marl.human_models.web.protocol import (  # noqa: E402
    STALE_INPUT_S,
    MessageError,
    parse_message,
)


# ---------------------------------------------------------------------- messages
@pytest.mark.parametrize("text, why", [
    ("{not json", "malformed JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"type": "fly"}', "unknown type 'fly'"),
    ('{"type": "input", "seq": 1, "vx": 0.9, "vy": 0.9}', "out of range"),
    ('{"type": "input", "seq": 1, "vx": "0", "vy": 0}', "vx: expected a finite number"),
    ('{"type": "input", "seq": 1, "vx": NaN, "vy": 0}', "vx: expected a finite number"),
    ('{"type": "input", "seq": true, "vx": 0, "vy": 0}', "seq: expected an integer"),
    ('{"type": "input", "seq": 1, "vx": 0}', "missing field 'vy'"),
    ('{"type": "take_over", "robot": 3}', "robot 3 out of range"),
    ('{"type": "hand_back", "robot": 0}', "unknown field(s) robot"),
    ('{"type": "speed", "value": 4}', "speed: 4 out of range"),
    # JSON integers have no bound: one too large for a float, and a seq past 2**53 - 1
    ('{"type": "input", "seq": 1, "vx": 1' + "0" * 400 + ', "vy": 0}',
     "vx: expected a finite number"),
    ('{"type": "speed", "value": ' + "9" * 400 + "}", "value: expected a finite number"),
    ('{"type": "input", "seq": 1' + "0" * 400 + ', "vx": 0, "vy": 0}',
     "seq: expected an integer from 0 to 9007199254740991"),
    ('{"type": "input", "seq": 9007199254740992, "vx": 0, "vy": 0}', "seq: expected an"),
    ('{"type": "take_over", "robot": -1}', "robot -1 out of range"),
])
def test_a_bad_message_is_refused_with_what_was_expected(text, why):
    with pytest.raises(MessageError, match=re.escape(why)):
        parse_message(text, num_robots=3)


def test_a_good_message_passes():
    assert parse_message('{"type": "input", "seq": 3, "vx": 0.6, "vy": -0.8}', 3)["vy"] == -0.8


def test_the_web_operator_imports_only_the_core_and_the_human_models():
    """docs/design.md's layers: core ← human_models ← envs. The page's mode colours (the
    videos' and figures' own) come from the core, not from envs.rendering."""
    code = ("import sys\n"
            "from hmrcs_marl.config import load_scenario\n"
            "from hmrcs_marl.human_models.web.operator import scene_of\n"
            "scene = scene_of(load_scenario('paper_sim'))\n"
            "assert scene['colours']['HT'] == '#9467bd', scene['colours']\n"
            "print(sorted(m for m in sys.modules if m.split('.')[:2] in (\n"
            "    ['hmrcs_marl', 'envs'], ['hmrcs_marl', 'agents'], ['hmrcs_marl', 'eval'])))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------------- the server
def test_every_request_needs_the_token(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            for path in ("/", "/console.js", "/console.css", "/ws"):
                for q in ("", "?token=wrong"):
                    async with http.get(base + path + q) as r:
                        assert r.status == 403, (path, q)
            with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                await http.ws_connect(f"{base}/ws?token=wrong")
            assert err.value.status == 403
            for path in ("/", "/console.js", "/console.css"):
                async with http.get(f"{base}{path}?{query}") as r:
                    assert r.status == 200
                    text = await r.text()
            async with http.get(f"{base}/?{query}") as r:
                html = await r.text()
            assert session.console.token in html and "__TOKEN__" not in html
            assert base.startswith("http://127.0.0.1:")
            assert text  # the CSS
    run(main())


def test_a_second_page_watches_read_only(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            first = await page(http, base, query)
            second = await page(http, base, query)
            await first.until(lambda: first.init and second.init)
            assert (first.role, second.role) == ("control", "watch")
            await second.send(type="start")
            await second.send(type="claim")
            await second.until(lambda: len(second.rejected) == 2)
            assert "read-only" in second.rejected[0]
            assert "another page controls" in second.rejected[1]
            assert not session.console.started
            first.pump()
            await first.send(type="start")
            await second.until(lambda: second.state and second.state["step"] >= 5)
            await first.close()  # the controller leaves: a watcher may claim the run
            await second.until(lambda: session.console.controller is None)
            await second.send(type="claim")
            await second.until(lambda: second.role == "control")
            await second.close()
    run(main())


async def _stuck_watcher(base: str, query: str) -> socket.socket:
    """A page that connects and then never reads: a raw WebSocket handshake on a socket with
    a small receive buffer. The server's end of the connection (in this process: found among
    its descriptors by its peer address) gets a small send buffer too, so the kernel's buffers
    fill within a second or two, as they fill after a minute with the default sizes."""
    host, port = base.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(f"GET /ws?{query} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                 f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                 "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    mine, deadline = sock.getsockname(), time.monotonic() + 10
    while time.monotonic() < deadline:
        await asyncio.sleep(0.01)  # (the server, in this loop, accepts meanwhile)
        for fd in map(int, os.listdir("/proc/self/fd")):
            with contextlib.suppress(OSError):
                with socket.socket(fileno=os.dup(fd)) as other:
                    if other.type == socket.SOCK_STREAM and other.getpeername() == mine:
                        other.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
                        return sock
    raise AssertionError("the server's end of the watcher's connection was not found")


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="finds sockets in /proc")
def test_a_page_that_stops_reading_does_not_stop_the_run(trap):
    """The tick never waits on a page: a watcher that never reads (its buffers full after
    a few dozen states) neither stalls the steps nor the controller's page, and is dropped
    once a send to it has waited ``send_timeout_s``."""
    async def main():
        async with serving(config(trap, scenario="paper_sim")) as (session, base, query,
                                                                   http, _):
            session.console.send_timeout_s = 1.0
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            stuck = await _stuck_watcher(base, query)
            await p.until(lambda: len(session.console.clients) == 2)
            p.pump()
            await p.send(type="start")
            # 300 states of ~1.5 kB: several times what the watcher's buffers hold
            await p.until(lambda: p.state and p.state["step"] >= 300, timeout=30)
            await p.until(lambda: len(session.console.clients) == 1)
            assert "read nothing" in session.console.dropped[0][1]
            step = p.state["step"]
            await p.until(lambda: p.state["step"] >= step + 20)  # it still runs
            stuck.close()
            await p.close()
    run(main())


def test_bad_messages_are_rejected_and_logged_and_the_run_goes_on(trap, caplog):
    caplog.set_level(logging.WARNING, logger="hmrcs_marl.operate")

    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            p.pump()
            await p.send(type="start")
            await p.until(lambda: p.state and p.state["step"] >= 3)
            for text in ("{oops", '{"type": "teleport"}',
                         '{"type": "input", "seq": 99, "vx": 5, "vy": 0}',
                         '{"type": "take_over", "robot": 7}',
                         '{"type": "input", "seq": 98, "vx": 1' + "0" * 400 + ', "vy": 0}',
                         '{"type": "input", "seq": 1' + "0" * 400 + ', "vx": 1, "vy": 0}'):
                await p.ws.send_str(text)
            await p.ws.send_bytes(b"\x00\x01")
            await p.until(lambda: len(p.rejected) == 7)
            assert session.console.controller is not None  # the page still controls
            step = p.state["step"]
            await p.until(lambda: p.state["step"] >= step + 5)  # still running
            assert session.web.latched.seq < 98  # the rejected inputs were not used
            p.drive(0.0, 1.0)  # a later input still steers
            await p.until(lambda: p.state["input"] == [0.0, 1.0])
            await p.close()
    run(main())
    logged = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert len(logged) == 7
    assert any("malformed JSON" in m for m in logged)
    assert any("unknown type 'teleport'" in m for m in logged)
    assert any("out of range" in m for m in logged)
    assert any("binary" in m for m in logged)


def test_input_is_rate_limited(trap):
    """A token bucket: a burst of 60, then 60 per second (on a clock the test moves)."""
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            now = [1000.0]
            session.console.clock = lambda: now[0]
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            for k in range(100):
                await p.send(type="input", seq=k, vx=0.0, vy=0.0)
            await p.until(lambda: session.console.rejected_count == 40)  # the burst: 60
            assert session.console.input.seq == 59
            assert p.rejected == [] or "rate limit" in p.rejected[0]
            now[0] += 0.25  # a quarter of a second: 15 more
            for k in range(100, 120):
                await p.send(type="input", seq=k, vx=0.0, vy=0.0)
            await p.until(lambda: session.console.rejected_count == 40 + 5)
            assert session.console.input.seq == 114
            now[0] += 0.75  # (a second since the first answer: another)
            await p.send(type="input", seq=200, vx=0.0, vy=0.0)  # (45 tokens: accepted)
            for k in range(201, 300):
                await p.send(type="input", seq=k, vx=0.0, vy=0.0)
            await p.until(lambda: session.console.rejected_count == 45 + 55)
            assert session.console.input.seq == 244
            limited = [r for _, r in session.console.rejected if "rate limit" in r]
            assert len(limited) == 100
            await p.until(lambda: len(p.rejected) == 2)  # answered once a second
            await p.close()
    run(main())


async def _take_over(p: Page, session) -> None:
    """Start, wait for robot_0's distress, take it over."""
    p.pump()
    await p.send(type="start")
    await p.until(lambda: p.state and 0 in p.state["queue"])
    await p.send(type="take_over", robot=0)
    await p.until(lambda: p.state["controlled"] == 0 and p.state["robots"][0]["op"] == "human")


def test_a_disconnect_pauses_the_run_and_the_robot_holds_until_the_person_is_back(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            await _take_over(p, session)
            p.drive(1.0, 0.0)
            x0 = p.state["robots"][0]["p"][0]
            await p.until(lambda: p.state["robots"][0]["p"][0] > x0 + 0.1)
            watcher = await page(http, base, query)
            await p.close()  # the browser goes away mid-drive
            await watcher.until(lambda: watcher.state and not watcher.state["running"])
            assert "no controlling page" in watcher.state["reason"]
            env = session.env
            t, pos = env.engine.world.time[0], env.engine.world.position[0, 0].copy()
            await asyncio.sleep(0.5)  # ten steps' time at 2×: none runs
            assert env.engine.world.time[0] == t
            assert np.array_equal(env.engine.world.position[0, 0], pos)
            assert session.web.driving == 0  # still the person's
            back = await page(http, base, query)  # the person reloads the page
            await back.until(lambda: back.init)
            assert back.role == "control" and watcher.role == "watch"
            await asyncio.sleep(0.2)
            assert env.engine.world.time[0] == t  # not before its first input
            back.drive(1.0, 0.0)
            back.pump()
            await back.until(lambda: back.state["running"] and back.state["t"] > t + 0.2)
            assert back.state["controlled"] == 0  # the robot is still the person's
            assert back.state["robots"][0]["p"][0] > pos[0]
            await watcher.close()
            await back.close()
    run(main())


def test_no_step_runs_on_stale_input(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            await _take_over(p, session)
            p._tasks.pop().cancel()  # the page stalls: connected, but no input
            await p.until(lambda: not p.state["running"])
            assert "waiting for the person's input" in p.state["reason"]
            t = session.env.engine.world.time[0]
            await asyncio.sleep(0.4)
            assert session.env.engine.world.time[0] == t
            p.pump()  # fresh input: on again
            await p.until(lambda: p.state["running"] and p.state["t"] > t)
            await p.close()
        ages = np.array(session.console.input_ages)
        assert len(ages) > 5 and ages.max() <= STALE_INPUT_S
    run(main())


def test_the_recording_is_flushed_per_intervention_and_replays_bit_for_bit(trap, tmp_path):
    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.runner import run_episode

    record, trace = tmp_path / "me.jsonl", tmp_path / "me.npz"

    async def main():
        cfg = config(trap, record=str(record), trace=str(trace), max_cycles=200)
        async with serving(cfg) as (session, base, query, http, task):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            assert load_recording(record)[1] == []  # the header, from the start
            await _take_over(p, session)
            p.drive(1.0, 0.0)
            await p.until(lambda: p.state["robots"][0]["p"][0] > 10.4)
            p.drive(0.0, 0.0)
            await p.send(type="hand_back")
            await p.until(lambda: p.state["robots"][0]["op"] != "human")
            _, ivs = load_recording(record)  # there before the episode ends
            assert len(ivs) == 1 and ivs[0]["robot"] == "robot_0"
            assert p.end is None
            await p.until(lambda: p.end is not None, timeout=20)
            await p.close()
            return await task
    result = run(main())
    robot = result["episodes"][0]["robots"]["robot_0"]
    assert robot["interventions"] == 1 and robot["collisions"] == 0
    timing = result["console"]  # the tick's timings, all at 2x here
    assert timing["at_speed"]["2"]["ticks"] == timing["ticks"] == len(timing["at_speed"]) * 200
    assert timing["state_ms"]["max"] <= timing["tick_overhead_ms"]["max"]
    assert timing["send_ms"]["n"] > 0 and timing["input_to_step_ms"]["n"] >= 3
    replay = tmp_path / "replay.npz"
    again = run_episode(str(trap), "fsa", f"recorded:{record}", 0, record_trace=replay,
                        max_cycles=200)
    assert again["robots"] == result["episodes"][0]["robots"]
    live, replayed = load_trace(trace), load_trace(replay)
    assert np.array_equal(live["position"], replayed["position"])
    assert np.array_equal(live["mode"], replayed["mode"])


TWO_TRAPS = TRAP.replace('name = "trap"', 'name = "two_traps"').replace(
    "motion_velocity = [0.3, 0.0]", "motion_velocity = [0.5, 0.0]").replace(
    "target = [18.0, 7.7]", "target = [24.0, 7.7]") + """\
[[obstacles]]
position = [14.8, 6.2]
[[obstacles]]
position = [14.8, 9.2]
"""


@pytest.mark.slow  # (~15 s: two trainings of the LSTM, 16 s of episode at 2x)
def test_with_a_knowledge_base_the_memory_takes_the_second_trap(tmp_path):
    """``--kb`` end to end at the server: the person drives robot_0 through the first of two
    equal traps and hands back; the knowledge base memorizes it (trains its LSTM, in the
    step thread, the page kept live) and at the second trap the memory drives (KT). The
    session replays bit for bit from its recording and a copy of the knowledge base as it
    was before the session (here: none), as docs/operate.md says."""
    pytest.importorskip("torch")
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.runner import evaluate
    from hmrcs_marl.human_models import make_human

    scenario = tmp_path / "two_traps.toml"
    scenario.write_text(TWO_TRAPS, encoding="utf-8")
    record, trace, kb = tmp_path / "me.jsonl", tmp_path / "me.npz", tmp_path / "kb.sqlite"
    kb_config = {"epochs": 20}  # (Table 1's 200 take ten times as long)

    async def main():
        cfg = config(scenario, kb=str(kb), record=str(record), trace=str(trace),
                     max_cycles=320)
        async with serving(cfg, kb_config=kb_config) as (session, base, query, http, task):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            assert p.init["scene"]["human"] == "kb+web"
            await _take_over(p, session)
            p.drive(1.0, 0.0)
            await p.until(lambda: p.state["robots"][0]["p"][0] > 10.4)
            p.drive(0.0, 0.0)
            await p.send(type="hand_back")
            await p.until(lambda: p.state["robots"][0]["op"] != "human", timeout=30)
            assert p.state["robots"][0]["ht"] == 1
            if max(session.step_ms) > 600:  # (a training that long: the page was told)
                assert any(r and "memorizing" in r for r in p.reasons), p.reasons
            # the second trap: the memory drives, and the page is told so
            await p.until(lambda: p.state["robots"][0]["op"] == "memory", timeout=20)
            robot = p.state["robots"][0]
            assert robot["mode"] == "KT" and robot["kt"] == 1 and robot["kb_memory"] >= 0
            assert 12.0 < robot["p"][0] < 14.8  # (at the second trap, not the first)
            await p.until(lambda: p.end is not None, timeout=30)
            await p.close()
            return await task, session.step_ms
    result, step_ms = run(main())
    robot = result["episodes"][0]["robots"]["robot_0"]
    assert (robot["interventions"], robot["reloads"], robot["failed_reloads"]) == (1, 1, 0)
    assert robot["collisions"] == 0
    events = [e["event"] for e in result["episodes"][0]["knowledge_base"]]
    assert events.index("memorized") < events.index("reload")
    # the replay: the recording (HT only) and the knowledge base as it was before (none)
    replayed = KnowledgeBaseAgent(make_human(f"recorded:{record}"),
                                  store=tmp_path / "replay_kb.sqlite", config=kb_config)
    again = evaluate(str(scenario), "fsa", replayed, [0], record_trace=tmp_path / "replay",
                     max_cycles=320)
    replayed.close()
    assert again["episodes"][0]["robots"] == result["episodes"][0]["robots"]
    live, replay = load_trace(trace), load_trace(tmp_path / "replay" / "trace_seed0.npz")
    assert np.array_equal(live["position"], replay["position"])
    assert np.array_equal(live["mode"], replay["mode"])


QUEUE = TRAP.replace('name = "trap"', 'name = "queue"') + """\
[[robots]]
start = [7.3, 17.7]
target = [18.0, 17.7]
motion_offset = [7.8, 17.7]
motion_velocity = [0.3, 0.0]
[[robots]]
start = [7.3, 27.7]
target = [18.0, 27.7]
motion_offset = [7.3, 27.7]
motion_velocity = [0.3, 0.0]
[[obstacles]]
position = [8.8, 16.2]
[[obstacles]]
position = [8.8, 19.2]
"""


def test_the_queue_and_refused_take_overs(tmp_path):
    """Three robots: robot_0 in distress at once, robot_1 at its own trap at t ≈ 4 s,
    robot_2 never. The queue is first come first served; the person may pick any robot in
    it, only one at a time, and only one that asks for help."""
    scenario = tmp_path / "queue.toml"
    scenario.write_text(QUEUE, encoding="utf-8")

    async def main():
        async with serving(config(scenario)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            p.pump()
            await p.send(type="start")
            await p.until(lambda: p.state and p.state["queue"] == [0])
            await p.send(type="take_over", robot=2)  # not asking for help
            await p.until(lambda: any("robot_2 is not asking" in n for n in p.notes))
            assert p.state["controlled"] == -1
            await p.until(lambda: p.state["queue"] == [0, 1])  # first come, first served
            assert p.state["robots"][0]["distress_s"] > p.state["robots"][1]["distress_s"]
            await p.send(type="take_over", robot=1)  # the person picks the second
            await p.until(lambda: p.state["controlled"] == 1)
            assert p.state["queue"] == [0] and p.state["robots"][1]["op"] == "human"
            await p.send(type="take_over", robot=0)  # one at a time
            await p.until(lambda: any("hand back robot_1 first" in n for n in p.notes))
            assert p.state["controlled"] == 1 and p.state["robots"][0]["op"] == "deciding"
            await p.send(type="hand_back")
            await p.send(type="take_over", robot=0)
            await p.until(lambda: p.state["controlled"] == 0)
            await p.close()
    run(main())


def _seen_inputs(session, n: int):
    """A condition: the server has had ``n`` more input messages (heartbeats) than now."""
    console, start = session.console, session.console.input.received
    count = {"n": 0, "last": start}

    def enough() -> bool:
        if console.input.received != count["last"]:
            count["n"], count["last"] = count["n"] + 1, console.input.received
        return count["n"] >= n
    return enough


def test_pause_and_resume(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            p.pump()
            await p.send(type="start")
            await p.until(lambda: p.state and p.state["step"] >= 3)
            await p.send(type="pause")
            await p.until(lambda: not p.state["running"] and p.state["reason"] == "paused")
            t = session.env.engine.world.time[0]
            await p.until(_seen_inputs(session, 6))  # (~0.3 s of heartbeats: fresh input)
            assert session.env.engine.world.time[0] == t  # paused: no step ran
            await p.send(type="resume")
            await p.until(lambda: p.state["running"] and p.state["t"] > t)
            await p.close()
    run(main())


def test_input_to_step_counts_from_the_new_input_not_its_heartbeats(trap):
    """A new input (seq 1) waits, its heartbeats coming every 50 ms, for the first step
    (the run is held until the start): its delay counts from the start, the moment it could
    be applied, not from a later heartbeat. (Before the start it waits for the run, which
    ``test_console_security`` checks.)"""
    async def main():
        loop = asyncio.get_running_loop()
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            p.drive(1.0, 0.0)
            p.pump()
            await p.until(lambda: session.console.input.seq == 1)
            await p.until(_seen_inputs(session, 6))  # (~0.3 s of heartbeats of seq 1)
            sent = loop.time()
            await p.send(type="start")
            await p.until(lambda: p.state and p.state["applied_seq"] == 1)
            seen = loop.time()
            await p.close()
            return session.console.apply_delays, session.console.held_at, sent, seen
    delays, held_at, sent, seen = run(main())
    # held until the start came (the server's last held poll; its 5 ms polls may run late on
    # a loaded machine: up to STALE_INPUT_S), then counted from there, not from the ~0.3 s
    # earlier first arrival
    assert held_at >= sent - STALE_INPUT_S
    assert len(delays) == 1 and delays[0] <= seen - sent + STALE_INPUT_S


def test_the_speed_sets_the_pace(trap):
    """One step every dt / speed seconds: never faster (the bound holds under any load);
    slower at 0.5× than at 2× (how much faster 2× gets depends on the machine's load: not
    asserted). The episode's time and the wall clock are read together in the server's own
    loop (a state's trip to the page, late on a loaded machine, is not in the figure)."""
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            p.pump()
            await p.send(type="start")
            world, loop = session.env.engine.world, asyncio.get_running_loop()
            rates = {}
            for speed in (0.5, 2.0):
                await p.send(type="speed", value=speed)
                await p.until(lambda s=speed: p.state and p.state["speed"] == s)
                first = float(world.time[0])
                await p.until(lambda first=first: float(world.time[0]) > first)
                t0, w0 = float(world.time[0]), loop.time()  # (just after a step at the speed)
                await p.until(lambda t0=t0: float(world.time[0]) >= t0 + 1.0)  # 1 s of it
                rates[speed] = (float(world.time[0]) - t0) / (loop.time() - w0)
            await p.close()
            return rates
    rates = run(main())
    assert rates[0.5] <= 0.5 * 1.1 and rates[2.0] <= 2.0 * 1.1, rates
    assert rates[2.0] > rates[0.5], rates


def test_an_oversize_message_closes_its_page(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            await p.ws.send_str(json.dumps({"type": "start", "pad": "x" * 5000}))
            await p.until(lambda: p.ws.closed)
            assert p.ws.close_code == aiohttp.WSCloseCode.MESSAGE_TOO_BIG
            await p.until(lambda: session.console.controller is None)
            assert not session.console.started  # (the message was not acted on)
    run(main())


def test_outputs_are_checked_before_the_server_starts(trap, tmp_path):
    from hmrcs_marl.fileio import OutputError

    taken = tmp_path / "taken.jsonl"
    taken.write_text("mine\n")
    with pytest.raises(OutputError, match="pass --force"):
        OperateSession(config(trap, record=str(taken)))
    assert taken.read_text() == "mine\n"
    with pytest.raises(OutputError, match="input file"):
        OperateSession(config(trap, record=str(trap)))
    with pytest.raises(ValueError, match="--speed: expected 0.25 to 2"):
        config(trap, speed=3.0)


@pytest.mark.slow  # (a fresh process importing torch: ~10 s on 2 cores)
def test_ctrl_c_closes_the_recording_and_the_knowledge_base(trap, tmp_path):
    pytest.importorskip("torch")
    from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore

    record, kb = tmp_path / "me.jsonl", tmp_path / "kb.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hmrcs_marl.cli", "operate", "--scenario", str(trap),
         "--supervisor", "fsa", "--kb", str(kb), "--record", str(record), "--port", "0",
         "--speed", "2", "--no-browser"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url = re.search(r"http://\S+", proc.stderr.readline()).group(0)  # (on stderr)
        base, query = url.split("/?")

        async def main():
            async with aiohttp.ClientSession() as http:
                p = await page(http, base, query)
                await p.until(lambda: p.init)
                await _take_over(p, None)
                p.drive(1.0, 0.0)
                await p.until(lambda: p.state["robots"][0]["p"][0] > 8.3)
                proc.send_signal(signal.SIGINT)  # Ctrl-C mid-drive
                await p.until(lambda: p.ws.closed, timeout=20)
        run(main())
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted at t = " in err and "Traceback" not in err
    assert "robot_0" in out  # the metrics so far
    header, ivs = load_recording(record)
    assert len(ivs) == 1 and len(ivs[0]["reference_velocity"]) > 5  # the drive in progress
    assert not Path(f"{kb}-wal").exists()  # closed: SQLite folded its log back in
    with KnowledgeBaseStore(kb, readonly=True) as store:
        assert store.memories() == []  # (nothing was handed back, nothing memorized)


@pytest.mark.parametrize("failing", ["console.stop", "env.close", "trace", "kb.close"])
def test_a_close_step_that_fails_does_not_keep_the_others_open(trap, tmp_path, failing):
    """The run ends mid-drive (as at Ctrl-C) and one close step fails (as a second Ctrl-C
    or an error would make it): every other output is closed all the same, the error is
    raised, and a second close completes the one that failed."""
    pytest.importorskip("torch")
    record, trace, kb = tmp_path / "me.jsonl", tmp_path / "me.npz", tmp_path / "kb.sqlite"
    cfg = config(trap, kb=str(kb), record=str(record), trace=str(trace))
    ran: list[str] = []

    def spy(obj, name: str, label: str, is_async: bool = False) -> None:
        real = getattr(obj, name)

        def check() -> None:
            ran.append(label)
            if label == failing and ran.count(label) == 1:  # (the first time only)
                raise RuntimeError(f"{label} fails")
        if is_async:
            async def wrapped(*a, **kw):
                check()
                return await real(*a, **kw)
        else:
            def wrapped(*a, **kw):
                check()
                return real(*a, **kw)
        setattr(obj, name, wrapped)

    async def main():
        async with serving(cfg) as (session, base, query, http, task):
            spy(session.console, "stop", "console.stop", is_async=True)
            spy(session.env, "close", "env.close")
            spy(session.env, "trace", "trace")
            spy(session.kb, "close", "kb.close")
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            await _take_over(p, session)
            p.drive(1.0, 0.0)
            await p.until(lambda: p.state["robots"][0]["p"][0] > 8.0)
            task.cancel()  # the run ends: its clean-up runs, and one step fails
            with pytest.raises(RuntimeError, match=f"{failing} fails"):
                await task
            assert not session._closed
            assert sorted(set(ran)) == sorted(["console.stop", "env.close", "trace",
                                               "kb.close"])
            if failing != "kb.close":
                assert not Path(f"{kb}-wal").exists()  # closed: its log folded back in
            if failing != "env.close":  # the recording holds the drive in progress
                assert len(load_recording(record)[1]) == 1
            if failing != "trace":
                assert trace.exists()
            await session.close()  # again: the failed step completes, nothing else reruns
            assert session._closed and ran.count(failing) == 2
            assert all(ran.count(step) == 1 for step in set(ran) - {failing})
            await p.close()
    run(main())
    assert len(load_recording(record)[1]) == 1 and trace.exists()
    assert not Path(f"{kb}-wal").exists()


def test_a_web_operator_runs_in_a_plain_python_env_loop(trap):
    """``human=WebOperator(port=...)`` in anyone's env loop: its console serves from a
    background thread, its step waits for the person's tick, the person takes over."""
    import threading

    from hmrcs_marl.agents.fsa import FSASupervisor
    from hmrcs_marl.envs import hmrcs_v0
    from hmrcs_marl.human_models.web.operator import WebOperator

    human = WebOperator(port=0, speed=2.0)
    env = hmrcs_v0.parallel_env(scenario=str(trap), human=human, max_cycles=60)
    done = threading.Event()
    ready = threading.Event()

    def episode():
        sup = FSASupervisor(env.scenario)
        sup.reset()
        obs, infos = env.reset(seed=0)
        ready.set()
        while env.agents:
            obs, _, _, _, infos = env.step(sup.act(obs, infos))
        done.set()

    thread = threading.Thread(target=episode, daemon=True)
    thread.start()
    assert ready.wait(30)
    base, query = human.console.url.split("/?")

    async def main():
        async with aiohttp.ClientSession() as http:
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            assert p.init["scene"]["robots"] == ["robot_0"]
            await asyncio.sleep(0.2)
            assert env.engine.world.step_count[0] == 0  # nobody started it: it waits
            await _take_over(p, None)
            p.drive(1.0, 0.0)
            await p.until(lambda: done.is_set(), timeout=20)
            await p.close()
    run(main())
    thread.join(5)
    human.close()
    metrics = env.episode_metrics()["robot_0"]
    assert metrics["interventions"] == 1
    assert env.engine.world.position[0, 0, 0] > 8.0  # driven to the right, into the gap
