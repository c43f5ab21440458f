"""The operator console's defences at the server (a real aiohttp server on 127.0.0.1, real
HTTP and WebSocket clients): the security headers on every response, the Host and Origin
checks (a DNS-rebinding or a foreign page gets nothing, not even the watcher role), the token
taken exactly once, refusals logged at a bounded rate, a cap on pages, and the warning when
the console listens beyond loopback. The page's side (strings shown as text, the CSP obeyed
by a real browser): ``tests/human_models/web/test_operate_browser.py``."""

from __future__ import annotations

import asyncio
import logging

import pytest

aiohttp = pytest.importorskip("aiohttp")

from helpers.operate import config, page, run, serving  # noqa: E402

from hmrcs_marl.human_models.web.protocol import STALE_INPUT_S  # noqa: E402
from hmrcs_marl.human_models.web.server import (  # noqa: E402
    MAX_PAGES,
    REFUSAL_LOG_BURST,
    Console,
)


def _csp(headers) -> dict[str, str]:
    policy = headers["Content-Security-Policy"]
    return {d.split()[0]: " ".join(d.split()[1:]) for d in policy.split(";") if d.strip()}


def test_every_response_carries_the_security_headers(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            seen = []
            for path in ("/", "/console.js", "/console.css"):
                for q in (f"?{query}", "?token=wrong"):
                    async with http.get(base + path + q) as r:
                        seen.append((path, q, r.status, r.headers))
            ws = await http.ws_connect(f"{base}/ws?{query}")
            await ws.close()
            return seen
    for path, q, status, headers in run(main()):
        csp = _csp(headers)
        assert csp["script-src"] == "'self'", (path, csp)  # no 'unsafe-inline', no host
        assert csp["default-src"] == "'none'" and csp["frame-ancestors"] == "'none'"
        assert csp["style-src"] == "'self'" and "unsafe" not in headers[
            "Content-Security-Policy"]
        assert headers["Referrer-Policy"] == "no-referrer"
        assert headers["X-Content-Type-Options"] == "nosniff"
        assert status == (200 if "wrong" not in q else 403)


@pytest.mark.parametrize("headers, why", [
    ({"Origin": "http://evil.example"}, "Origin 'http://evil.example'"),
    ({"Origin": "null"}, "Origin 'null'"),
    ({"Host": "evil.example"}, "Host 'evil.example'"),
    ({"Host": "evil.example:80"}, "Host 'evil.example:80'"),
    ({"Host": "127.0.0.1"}, "Host '127.0.0.1'"),  # (port 80 meant: not this server's port)
])
def test_a_foreign_origin_or_host_is_refused_even_with_the_token(trap, headers, why):
    """A page on another site (Origin) or one that rebinds its own name to 127.0.0.1 (Host)
    is refused on every path, the WebSocket too: it gets no role, not even watching."""
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            statuses = {}
            for path in ("/", "/console.js", "/console.css"):
                async with http.get(f"{base}{path}?{query}", headers=headers) as r:
                    statuses[path] = (r.status, await r.text())
            with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                await http.ws_connect(f"{base}/ws?{query}", headers=headers)
            statuses["/ws"] = (err.value.status, "")
            # the page's own origin passes
            own = {"Origin": base}
            ws = await http.ws_connect(f"{base}/ws?{query}", headers=own)
            role = (await ws.receive_json())["role"]
            await ws.close()
            return statuses, session.console.controller, role
    statuses, controller, role = run(main())
    assert all(s == 403 for s, _ in statuses.values()), statuses
    assert why in statuses["/"][1]
    assert role == "control" and controller is None  # (the good page had it, and left)


@pytest.mark.parametrize("tokens", [("RIGHT", "wrong"), ("wrong", "RIGHT"),
                                    ("RIGHT", "RIGHT")])
def test_the_token_is_taken_exactly_once(trap, tokens):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            right = session.console.token
            q = "&".join(f"token={right if t == 'RIGHT' else t}" for t in tokens)
            async with http.get(f"{base}/?{q}") as r:
                return r.status, await r.text()
    status, text = run(main())
    assert status == 403 and "given 2 times" in text


def test_refusals_are_logged_at_a_bounded_rate(trap, caplog):
    caplog.set_level(logging.WARNING, logger="hmrcs_marl.operate")
    n = 120

    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            for k in range(n):
                async with http.get(f"{base}/?token=wrong{k}") as r:
                    assert r.status == 403
            async with http.get(f"{base}/?{query}") as r:  # the right token still works
                assert r.status == 200
            return session.console.refused_count
    refused = run(main())
    lines = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert refused == n
    assert len(lines) == REFUSAL_LOG_BURST, len(lines)
    assert all("wrong session token" in m for m in lines)


def test_a_refusal_after_the_period_counts_the_lines_left_out(caplog):
    caplog.set_level(logging.WARNING, logger="hmrcs_marl.operate")
    console = Console()
    now = [0.0]
    console.clock = lambda: now[0]
    for _ in range(REFUSAL_LOG_BURST + 7):
        console._log_refusal("refused GET /")
    now[0] = 61.0
    console._log_refusal("refused GET /")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == REFUSAL_LOG_BURST + 1
    assert "and 7 more refused requests not logged" in lines[-1]


def test_at_most_max_pages_connect(trap):
    async def main():
        async with serving(config(trap)) as (session, base, query, http, _):
            pages = [await page(http, base, query) for _ in range(MAX_PAGES)]
            with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                await http.ws_connect(f"{base}/ws?{query}")
            status = err.value.status
            await pages[0].close()
            await pages[1].until(lambda: len(session.console.clients) == MAX_PAGES - 1)
            again = await page(http, base, query)  # room again
            await again.until(lambda: again.init)
            for p in pages[1:] + [again]:
                await p.close()
            return status
    assert run(main()) == 503


def test_listening_beyond_loopback_warns_and_checks_the_host(caplog):
    caplog.set_level(logging.WARNING, logger="hmrcs_marl.operate")

    async def main():
        console = Console(host="0.0.0.0", port=0)
        await console.start()
        try:
            async with aiohttp.ClientSession() as http:
                base = f"http://127.0.0.1:{console.port}"
                async with http.get(f"{base}/?token={console.token}") as r:
                    ok = r.status
                async with http.get(f"{base}/?token={console.token}",
                                    headers={"Host": f"evil.example:{console.port}"}) as r:
                    rebound = r.status
        finally:
            await console.stop()
        return ok, rebound
    assert run(main()) == (200, 403)
    warned = [r.getMessage() for r in caplog.records if "0.0.0.0" in r.getMessage()]
    assert warned and "anyone on the network" in warned[0]


def test_on_loopback_there_is_no_network_warning(caplog):
    caplog.set_level(logging.WARNING, logger="hmrcs_marl.operate")

    async def main():
        console = Console(port=0)
        await console.start()
        await console.stop()
    run(main())
    assert not [r for r in caplog.records if "anyone on the network" in r.getMessage()]


@pytest.fixture
def stepped_once(trap):
    """The trap's env stepped once outside the server's loop: the kernels' first compile
    (seconds on a loaded machine) does not fall inside the timed waits below."""
    from hmrcs_marl.envs import hmrcs_v0

    env = hmrcs_v0.parallel_env(scenario=str(trap))
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})
    env.close()


def test_input_sent_before_the_start_or_while_paused_counts_from_when_the_run_goes(
        trap, stepped_once):
    """input → step measures the console, not the person's wait for the run: a new input
    sent 0.6 s before the start (or during a pause) counts from the start (the resume), so
    its delay is within the time from sending "start" to seeing the input applied."""
    async def main():
        loop = asyncio.get_running_loop()  # (the server's clock: the same loop)
        async with serving(config(trap)) as (session, base, query, http, _):
            p = await page(http, base, query)
            await p.until(lambda: p.init)
            windows = []
            for seq, go in ((1, "start"), (2, "resume")):
                p.drive(1.0, 0.0) if seq == 1 else p.drive(0.0, 1.0)
                if seq == 1:
                    p.pump()
                await p.until(lambda s=seq: session.console.input.seq == s)
                await asyncio.sleep(0.6)
                sent = loop.time()
                await p.send(type=go)
                await p.until(lambda s=seq: p.state and p.state["applied_seq"] == s)
                windows.append(loop.time() - sent)
                await p.until(lambda: p.state["step"] >= 3)
                await p.send(type="pause")
                await p.until(lambda: p.state["reason"] == "paused")
            await p.close()
            return list(session.console.apply_delays), windows
    delays, windows = run(main())
    assert len(delays) == 2, delays
    for d, w in zip(delays, windows):  # (old: each >= 0.6 s, the wait included)
        # (slack: the server's last held poll before the start may run late under load)
        assert d <= w + STALE_INPUT_S, (delays, windows)


def test_the_url_goes_to_stderr_with_or_without_json(trap):
    """stdout holds the result only (a script piping it gets no URL with its JSON or table)."""
    import re
    import signal
    import subprocess
    import sys

    for extra in ([], ["--json"]):
        proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "hmrcs_marl.cli", "operate", "--scenario", str(trap),
             "--port", "0", "--no-browser", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stderr.readline()
            while line and "the console is at" not in line:
                line = proc.stderr.readline()
            assert re.search(r"http://127\.0\.0\.1:\d+/\?token=", line), (extra, line)
        finally:
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=30)
        assert "http://" not in out, (extra, out)
