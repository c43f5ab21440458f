"""The ``hmrcs operate`` session of the console tests, at the server level: :data:`TRAP` (the
scene ``tests/data/trap.toml``: one robot in front of a two-obstacle trap, in distress within
a second), :func:`config` (a quick session on it with the FSA), :func:`serving` (a session
running in this event loop), :class:`Page` and :func:`page` (a WebSocket client as the
console page would be) and :func:`run`.

Needs aiohttp (the ``[operate]`` extra): a test module imports this after
``pytest.importorskip("aiohttp")``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from pathlib import Path

import aiohttp

from helpers import scene
from hmrcs_marl.eval.operate import OperateConfig, OperateSession

#: The trap scene (``tests/data/trap.toml``) as text.
TRAP = scene("trap")


def config(trap: Path, **kw) -> OperateConfig:
    """A quick session on the scene ``trap``: the FSA, any free port, twice real time."""
    return OperateConfig(**{"scenario": str(trap), "supervisor": "fsa", "port": 0,
                            "speed": 2.0, "max_cycles": 400, "no_browser": True, **kw})


class Page:
    """A WebSocket client as a page would be: it keeps the latest state, sends the held
    input at 20 Hz (``pump``), and collects what the server rejects."""

    def __init__(self, ws):
        self.ws, self.state, self.init, self.end = ws, None, None, None
        self.rejected: list[str] = []
        self.seq, self.velocity, self.pumping = 0, (0.0, 0.0), False
        self.role = None
        self.reasons: set[str | None] = set()  # every state's reason for not running
        self.notes: list[str] = []  # every state's notes (refused take-overs)
        self._tasks = [asyncio.create_task(self._read())]

    async def _read(self):
        async for msg in self.ws:
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            m = json.loads(msg.data)
            if m["type"] == "init":
                self.init, self.role = m, m["role"]
            elif m["type"] == "state":
                self.state = m
                self.reasons.add(m["reason"])
                self.notes += m.get("notes", [])
            elif m["type"] == "rejected":
                self.rejected.append(m["reason"])
            elif m["type"] == "role":
                self.role = m["role"]
            elif m["type"] == "end":
                self.end = m

    async def send(self, **message):
        await self.ws.send_str(json.dumps(message))

    def pump(self):
        async def loop():
            while True:
                vx, vy = self.velocity
                await self.send(type="input", seq=self.seq, vx=vx, vy=vy)
                await asyncio.sleep(0.05)
        self._tasks.append(asyncio.create_task(loop()))

    def drive(self, vx: float, vy: float):
        self.seq += 1
        self.velocity = (vx, vy)

    async def until(self, what, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while not what():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out; last state: {self.state}")
            await asyncio.sleep(0.01)

    async def close(self):
        for t in self._tasks:
            t.cancel()
        await self.ws.close()


@contextlib.asynccontextmanager
async def serving(cfg: OperateConfig, **session_kw):
    """A session running in this loop; yields (session, base url, query, http client)."""
    session = OperateSession(cfg, **session_kw)
    urls: list[str] = []
    task = asyncio.create_task(session.run(urls.append))
    while not urls:
        await asyncio.sleep(0.01)
    base, query = urls[0].split("/?")
    async with aiohttp.ClientSession() as http:
        try:
            yield session, base, query, http, task
        finally:
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task


async def page(http: aiohttp.ClientSession, base: str, query: str) -> Page:
    """A page connected to the session at ``base`` with the token ``query``."""
    return Page(await http.ws_connect(f"{base}/ws?{query}"))


def run(coro):
    """``asyncio.run(coro)``: a test's event loop."""
    return asyncio.run(coro)
