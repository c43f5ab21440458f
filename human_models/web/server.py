"""The console's web server: :class:`Console`, which serves the page (``console/``: plain
HTML, JavaScript and CSS, served by the package), its WebSocket and the pace of the steps,
and guards them. The human model it feeds: :mod:`~hmrcs_marl.human_models.web.operator`;
the messages it exchanges with the page: :mod:`~hmrcs_marl.human_models.web.protocol`.

Why aiohttp: one dependency (the ``[operate]`` extra) gives the HTTP server, the WebSocket
server and the test client, and the simulation tick runs as a task in the same asyncio loop
as the server, so nothing needs a second process or a message queue.

Safety and robustness
    * The server binds 127.0.0.1 by default (another address logs a warning: anyone on the
      network who has the URL can drive). Every HTTP and WebSocket request needs the session
      token (``?token=``, random per run, given exactly once, compared in constant time):
      403 without it. Refusals are logged at a bounded rate (:data:`REFUSAL_LOG_BURST` lines
      per :data:`REFUSAL_LOG_PERIOD_S` s, then one count).
    * A request must name this server in its ``Host`` (the loopback names and the bound
      address with the port: a DNS-rebinding page's own name is refused), and an
      ``Origin``, when sent, must be the page's own (``Origin: null`` or another site: 403).
    * Every response carries a Content-Security-Policy (:data:`CONTENT_SECURITY_POLICY`:
      scripts, styles and connections only from the page's own origin, no inline script, no
      framing), ``Referrer-Policy: no-referrer`` and ``X-Content-Type-Options: nosniff``.
      The page puts every string it is sent (scenario, mode, robot and metric names,
      reasons) into the document as text, never as HTML.
    * At most :data:`MAX_PAGES` pages connect at once; more are refused (503).
    * One controlling page at a time; more may watch, read-only (their commands are
      refused). When the controlling page leaves, the next page to connect (or a watcher
      that presses "take control") becomes the controller.
    * Every message is validated (:func:`~hmrcs_marl.human_models.web.protocol.parse_message`):
      malformed JSON, an unknown type, a missing, extra or ill-typed field, an out-of-range
      velocity, robot or speed is rejected, logged (logger ``hmrcs_marl.operate``) and
      answered with a ``rejected`` message; the run goes on. A page may send at most
      :data:`~hmrcs_marl.human_models.web.protocol.RATE_LIMIT_PER_S` messages per second (a
      token bucket of :data:`~hmrcs_marl.human_models.web.protocol.RATE_LIMIT_BURST`); more
      are rejected.
    * Stale input bound: the controlling page sends its held input at
      :data:`~hmrcs_marl.human_models.web.protocol.INPUT_HZ` Hz when it has sent nothing
      else for that long (and at once on every key change; a joystick drag at most
      :data:`~hmrcs_marl.human_models.web.protocol.PAD_HZ` times a second, so a drag stays
      within the rate limit); a step runs only when the latest input is at most
      :data:`~hmrcs_marl.human_models.web.protocol.STALE_INPUT_S` seconds old. Otherwise —
      the page closed, crashed, lost its connection or stalled (a frozen or hidden tab) —
      the simulation pauses: no step runs, so the robot under control holds where it is and
      no robot's clock advances, until fresh input arrives. No step ever runs on input older
      than the bound.
    * A page that stops reading cannot hold up the run: the tick never waits on a page.
      Each page has its own writer task and outbox; a newer ``state`` replaces one the page
      has not been sent yet (a slow page sees fewer states, never stale ones), and a page
      whose send has not completed for :data:`PAGE_SEND_TIMEOUT_S` seconds (its socket's
      buffers are full: it stopped reading) or whose outbox passes
      :data:`PAGE_OUTBOX_LIMIT` messages is dropped (its connection aborted).

The run is real-time at the chosen speed: one step every ``dt / speed`` seconds (20 Hz × the
speed for paper_sim), speed 0.25×–2×
(:data:`~hmrcs_marl.human_models.web.protocol.SPEED_RANGE`).
"""

from __future__ import annotations

import asyncio
import collections
import hashlib
import hmac
import ipaddress
import json
import logging
import math
import secrets
import socket
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from hmrcs_marl.extras import require_extra
from hmrcs_marl.human_models.web.protocol import (
    ALERT_HOLD_S,
    INPUT_HZ,
    MAX_MESSAGE_BYTES,
    PAD_HZ,
    RATE_LIMIT_BURST,
    RATE_LIMIT_PER_S,
    SPEED_RANGE,
    SPEEDS,
    STALE_INPUT_S,
    TRAIL_STEP_M,
    MessageError,
    PersonInput,
    check_speed,
    parse_message,
)

__all__ = ["Console", "PAGE_SEND_TIMEOUT_S", "PAGE_OUTBOX_LIMIT", "MAX_PAGES",
           "REFUSAL_LOG_BURST", "REFUSAL_LOG_PERIOD_S", "CONTENT_SECURITY_POLICY",
           "LOOPBACK_NAMES", "require_aiohttp"]

log = logging.getLogger("hmrcs_marl.operate")

#: A page whose send has not completed for this long (s) has stopped reading: it is dropped.
PAGE_SEND_TIMEOUT_S = 5.0
#: A page with more messages than this waiting to be sent is dropped.
PAGE_OUTBOX_LIMIT = 256
#: The most pages connected at once (controller and watchers); more are refused (503).
MAX_PAGES = 16
#: Refused requests (a wrong token, Host or Origin) logged per period (s); then one count.
REFUSAL_LOG_BURST = 10
REFUSAL_LOG_PERIOD_S = 60.0
#: Every response's Content-Security-Policy: nothing but the page's own script, style and
#: WebSocket; no inline script or style markup, no plugins, no framing, no form posts.
CONTENT_SECURITY_POLICY = ("default-src 'none'; script-src 'self'; style-src 'self'; "
                           "img-src 'self' data:; connect-src 'self' ws://{host}; "
                           "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
#: Host names that mean this machine (the console listens on them with any address).
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")

_STATIC = {"index.html": "text/html", "console.js": "text/javascript",
           "console.css": "text/css"}


def require_aiohttp(what: str = "the operator console") -> None:
    """Import aiohttp, or raise the one-line ``MissingExtraError`` naming ``[operate]``."""
    require_extra(what, "operate", ("aiohttp",))


#: The start of the pause reason while the person's input is stale (the person's own delay).
_WAITING_FOR_INPUT = "waiting for the person's input"


def _is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _read_static(name: str) -> str:
    """The text of one of the page's files (``console/NAME``)."""
    return (resources.files("hmrcs_marl.human_models.web") / "console" / name).read_text(
        encoding="utf-8")


@dataclass
class _Page:
    """One connected page: its role, its rate-limit bucket and its outbox, which its own
    writer task sends (so nothing else ever waits on the page's connection)."""

    id: int
    ws: Any
    transport: Any  #: the page's connection (aborted to drop the page)
    role: str = "watch"  #: "control" or "watch"
    tokens: float = RATE_LIMIT_BURST
    refilled: float = 0.0
    last_limited_log: float = -math.inf
    #: (is a state, text) in sending order; a newer state replaces an unsent last one
    outbox: collections.deque = field(default_factory=collections.deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    sending: bool = False  #: a send is in flight
    writer: asyncio.Task | None = None

    def post(self, text: str, state: bool = False) -> None:
        """Queue ``text`` for the writer (never waits)."""
        if state and self.outbox and self.outbox[-1][0]:
            self.outbox[-1] = (True, text)
        else:
            self.outbox.append((state, text))
        self.wake.set()

    @property
    def idle(self) -> bool:
        """Nothing left to send."""
        return not self.outbox and not self.sending


class Console:
    """The web server of the console: the page, its WebSocket, the person's input, the
    pacing of the steps. Used by :class:`~hmrcs_marl.human_models.web.operator.WebOperator`
    and :mod:`hmrcs_marl.eval.operate`.

    Args:
        host: the address to listen on.
        port: the port to listen on (0: a free port; :attr:`url` has the real one).
        token: the session token (default: a random one).
        speed: the initial simulation speed (× real time,
            :data:`~hmrcs_marl.human_models.web.protocol.SPEED_RANGE`).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, token: str | None = None,
                 speed: float = 1.0):
        require_aiohttp()
        check_speed(speed)
        self.host, self.port = host, int(port)
        self.token = token or secrets.token_urlsafe(16)
        self.speed = float(speed)
        self.dt = 0.05
        self.num_robots = 0
        self.scene: dict[str, Any] = {}  #: the "init" message's scene (set per episode)
        self.last_state: dict[str, Any] | None = None
        self.trail: list[list[list[float]]] = []  #: per robot [x, y, mode index] points
        self.clients: dict[Any, _Page] = {}  #: each connected page, by its WebSocket
        self.controller: Any = None
        self.input = PersonInput()
        self.started = self.paused = self.ended = False
        self.busy: str | None = None  #: a step that takes long (the knowledge base training)
        #: (page id, reason) of the latest rejections (all are logged)
        self.rejected: collections.deque[tuple[int, str]] = collections.deque(maxlen=1000)
        self.rejected_count = 0  #: every rejected message
        self.clock = time.monotonic  #: the rate limit's clock (s)
        #: a new input's first arrival → latched for a step (s), and the speed then
        self.apply_delays: list[float] = []
        self.apply_speeds: list[float] = []
        self.input_ages: list[float] = []  #: each step's input age when it ran (s)
        self.applied_seq = -1
        self.send_timeout_s = PAGE_SEND_TIMEOUT_S  #: see :data:`PAGE_SEND_TIMEOUT_S`
        self.dropped: list[tuple[int, str]] = []  #: (page id, why) of each page dropped
        self._next_id = 0
        self._due: float | None = None
        self.tick_due = 0.0  #: when the tick :meth:`next_tick` last returned was due
        #: each state message's send to a page (s; in the page's writer, not in the tick)
        self.send_s: collections.deque[float] = collections.deque(maxlen=100_000)
        self._shown_reason: str | None = "unset"
        self._runner = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._end_message: dict[str, Any] | None = None
        #: when the run last could not step for a reason other than stale input (not
        #: started, paused, no controller, a long step): input delays count from then
        self.held_at = -math.inf
        self.refused_count = 0  #: requests refused (token, Host, Origin, too many pages)
        self._refusals_logged: collections.deque[float] = collections.deque()
        self._refusals_unlogged = 0
        self._connecting = 0  #: WebSocket handshakes in progress (counted against MAX_PAGES)
        self._all_addresses = False  #: listening on every address (set by start)
        self._host_names: set[str] = set(LOOPBACK_NAMES)  #: the Host names meaning this server

    # ------------------------------------------------------------------ serving
    @property
    def url(self) -> str:
        """The console's address with its token (``http://127.0.0.1:PORT/?token=…``)."""
        return f"http://{self.host}:{self.port}/?token={self.token}"

    def app(self) -> Any:
        """The aiohttp application: every request's Host, Origin and token checked (see
        :meth:`refusal`), the security headers on every response, the page, the WebSocket."""
        from aiohttp import web

        @web.middleware
        async def guard(request: web.Request, handler: Any) -> Any:
            why = self.refusal(request)
            if why is not None:
                self._log_refusal(f"refused {request.method} {request.path} from "
                                  f"{request.remote}: {why}")
                raise web.HTTPForbidden(text=f"403 forbidden: {why}\n")
            return await handler(request)

        async def headers(request: web.Request, response: web.StreamResponse) -> None:
            host = request.host if self._host_allowed(request) else f"{self.host}:{self.port}"
            response.headers["Content-Security-Policy"] = CONTENT_SECURITY_POLICY.format(
                host=host)
            response.headers["Referrer-Policy"] = "no-referrer"
            response.headers["X-Content-Type-Options"] = "nosniff"
            response.headers["X-Frame-Options"] = "DENY"

        app = web.Application(middlewares=[guard])
        app.on_response_prepare.append(headers)
        app.router.add_get("/", self._page)
        app.router.add_get("/ws", self._websocket)
        for name in _STATIC:
            if name != "index.html":
                app.router.add_get(f"/{name}", self._static)
        return app

    def refusal(self, request: Any) -> str | None:
        """Why a request is refused (None: it is not): a Host that is not this server, an
        Origin that is not the page's own, a token missing, given more than once or wrong
        (compared in constant time)."""
        if not self._host_allowed(request):
            return (f"Host {request.host!r} is not this console (open the URL hmrcs operate "
                    "printed)")
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"http://{request.host}":
            return f"Origin {origin!r} is not this console's page"
        given = request.query.getall("token", [])
        if len(given) != 1:
            return ("this console needs its session token (once): open the URL hmrcs "
                    "operate printed" if not given else "the session token is given "
                    f"{len(given)} times")
        digest = hashlib.sha256(given[0].encode("utf-8", "surrogatepass")).digest()
        if not hmac.compare_digest(digest, hashlib.sha256(self.token.encode()).digest()):
            return ("a wrong session token: this console needs its session token: open the "
                    "URL hmrcs operate printed")
        return None

    def _host_allowed(self, request: Any) -> bool:
        """Whether the request's ``Host`` names this server: a loopback name or the bound
        address with the port (bound to all addresses: the address the request came to,
        or this machine's name)."""
        host = request.host or ""
        if host.startswith("["):  # [::1]:PORT
            end = host.find("]") + 1
            name, port = host[:end], host[end + 1:] if host[end:end + 1] == ":" else "80"
        else:
            name, colon, port = host.partition(":")
            port = port if colon else "80"  # (a browser leaves out the default port)
        if port != str(self.port):
            return False
        if name in self._host_names:
            return True
        sockname = request.transport.get_extra_info("sockname") if (
            self._all_addresses and request.transport) else None
        return bool(sockname) and name in (sockname[0], f"[{sockname[0]}]")

    def _log_refusal(self, text: str) -> None:
        """Log a refused request, at most :data:`REFUSAL_LOG_BURST` lines per
        :data:`REFUSAL_LOG_PERIOD_S` s; the lines left out are counted in the next one."""
        self.refused_count += 1
        now, logged = self.clock(), self._refusals_logged
        while logged and now - logged[0] >= REFUSAL_LOG_PERIOD_S:
            logged.popleft()
        if len(logged) >= REFUSAL_LOG_BURST:
            self._refusals_unlogged += 1
            return
        logged.append(now)
        if self._refusals_unlogged:
            text += (f" (and {self._refusals_unlogged} more refused requests not logged: at "
                     f"most {REFUSAL_LOG_BURST} lines per {REFUSAL_LOG_PERIOD_S:g} s)")
            self._refusals_unlogged = 0
        log.warning("%s", text)

    async def start(self) -> str:
        """Listen in the running event loop; returns :attr:`url`. An address other than a
        loopback one logs a warning: anyone on that network with the URL can drive."""
        from aiohttp import web

        self._all_addresses = self.host in ("0.0.0.0", "::", "")
        self._host_names = {*LOOPBACK_NAMES, self.host, f"[{self.host}]"}
        if self._all_addresses:  # (looked up once: getfqdn may wait on a name server)
            self._host_names |= {socket.gethostname(), socket.getfqdn()}
        if not _is_loopback(self.host):
            log.warning("listening on %s, not on a loopback address: anyone on the network "
                        "who has the URL (with its token) can drive the robots", self.host)
        self._loop = asyncio.get_running_loop()
        self._runner = web.AppRunner(self.app(), handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as err:
            await self._runner.cleanup()
            raise OSError(err.errno, f"cannot listen on {self.host}:{self.port} ({err.strerror}"
                                     "): pass another --port") from None
        self.port = self._runner.addresses[0][1]  # (port 0: the one chosen)
        return self.url

    async def stop(self) -> None:
        """Close every page's connection (abort one that does not close within a second),
        then end the pages' writers, and stop listening. (Closing first: with the writers
        cancelled first, about one Ctrl-C in eight left a page that never saw its connection
        close.)"""
        pages = list(self.clients.values())
        for page in pages:
            try:
                await asyncio.wait_for(page.ws.close(), 1.0)
            except (asyncio.TimeoutError, ConnectionError, RuntimeError):
                page.transport.abort()
        writers = [page.writer for page in pages if page.writer is not None]
        for task in writers:
            task.cancel()
        await asyncio.gather(*writers, return_exceptions=True)
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    def start_in_thread(self) -> str:
        """Serve from a background thread with its own event loop
        (:class:`~hmrcs_marl.human_models.web.operator.WebOperator` used from a plain Python
        loop); returns :attr:`url` once listening."""
        if self._thread is not None:
            return self.url
        ready: dict[str, Any] = {}
        started = threading.Event()

        def serve() -> None:
            loop = asyncio.new_event_loop()
            try:
                ready["url"] = loop.run_until_complete(self.start())
            except BaseException as err:  # noqa: BLE001 - reported to the caller
                ready["error"] = err
                started.set()
                loop.close()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self.stop())
            loop.close()

        self._thread = threading.Thread(target=serve, name="hmrcs-console", daemon=True)
        self._thread.start()
        started.wait()
        if "error" in ready:
            self._thread = None
            raise ready["error"]
        return ready["url"]

    @property
    def serving_in_thread(self) -> bool:
        """Whether :meth:`start_in_thread` serves the console."""
        return self._thread is not None

    def stop_thread(self) -> None:
        """Stop the background server of :meth:`start_in_thread`."""
        if self._thread is not None and self._loop is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
            self._thread = None

    async def _page(self, request: Any) -> Any:
        from aiohttp import web

        text = _read_static("index.html").replace("__TOKEN__", self.token)
        return web.Response(text=text, content_type="text/html",
                            headers={"Cache-Control": "no-store"})

    async def _static(self, request: Any) -> Any:
        from aiohttp import web

        name = request.path.lstrip("/")
        return web.Response(text=_read_static(name), content_type=_STATIC[name],
                            headers={"Cache-Control": "no-store"})

    # ------------------------------------------------------------------ the WebSocket
    async def _websocket(self, request: Any) -> Any:
        from aiohttp import WSMsgType, web

        if len(self.clients) + self._connecting >= MAX_PAGES:
            self._log_refusal(f"refused a page from {request.remote}: {MAX_PAGES} pages are "
                              "connected already")
            raise web.HTTPServiceUnavailable(text=f"503: {MAX_PAGES} pages are connected "
                                                  "already; close one\n")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES)
        self._connecting += 1  # (until the page is counted: handshakes that come together)
        try:
            await ws.prepare(request)
        finally:
            self._connecting -= 1
        self._next_id += 1
        page = _Page(self._next_id, ws, request.transport, refilled=self.clock())
        self.clients[ws] = page
        if self.controller is None and not self.ended:
            self._make_controller(ws, page)
        log.info("page %d connected (%s)", page.id, page.role)
        self._send(page, self._init_message(page))
        if self._end_message is not None:
            self._send(page, self._end_message)
        elif self.last_state is not None:
            page.post(json.dumps(self._with_status(self.last_state), allow_nan=False), True)
        page.writer = asyncio.create_task(self._write(page))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    try:
                        self._handle(ws, page, msg.data)
                    except Exception:  # noqa: BLE001 - a bug must not drop the page
                        log.exception("page %d: error handling %.80r", page.id, msg.data)
                        self._reject(page, "the server failed on this message (logged)")
                elif msg.type == WSMsgType.BINARY:
                    self._reject(page, "expected a JSON text message, got binary data")
                elif msg.type == WSMsgType.ERROR:
                    log.warning("page %d: connection error: %s", page.id, ws.exception())
        finally:
            page.writer.cancel()
            del self.clients[ws]
            if self.controller is ws:
                self.controller = None
                log.warning("page %d (the controller) disconnected: the simulation pauses "
                            "until a page controls it again", page.id)
        return ws

    async def _write(self, page: _Page) -> None:
        """The page's writer: send its outbox in order; drop the page when one send does
        not complete within :attr:`send_timeout_s` (it stopped reading)."""
        while True:
            if not page.outbox:
                page.wake.clear()
                await page.wake.wait()
                continue
            is_state, text = page.outbox.popleft()
            page.sending = True
            start = time.perf_counter()
            try:
                await asyncio.wait_for(page.ws.send_str(text), self.send_timeout_s)
                if is_state:
                    self.send_s.append(time.perf_counter() - start)
            except asyncio.TimeoutError:
                self._drop(page, f"it has read nothing for {self.send_timeout_s:g} s")
                return
            except (ConnectionError, RuntimeError):  # closing: its handler removes it
                return
            finally:
                page.sending = False

    def _drop(self, page: _Page, why: str) -> None:
        """Abort a page's connection (its handler then removes it)."""
        self.dropped.append((page.id, why))
        log.warning("page %d dropped: %s", page.id, why)
        page.outbox.clear()
        page.transport.abort()

    def _make_controller(self, ws: Any, page: _Page) -> None:
        self.controller = ws
        page.role = "control"
        # input arrives from now on; until then the run waits (stale)
        self.input.received = -math.inf

    def _init_message(self, page: _Page) -> dict[str, Any]:
        return {"type": "init", "role": page.role, "client": page.id, "scene": self.scene,
                "trail": self.trail, "settings": {
                    "stale_input_s": STALE_INPUT_S, "input_hz": INPUT_HZ, "pad_hz": PAD_HZ,
                    "trail_step_m": TRAIL_STEP_M, "speed_range": SPEED_RANGE,
                    "speeds": SPEEDS, "speed": self.speed, "alert_hold_s": ALERT_HOLD_S}}

    def _handle(self, ws: Any, page: _Page, text: str) -> None:
        now = self.clock()
        page.tokens = min(RATE_LIMIT_BURST,
                          page.tokens + (now - page.refilled) * RATE_LIMIT_PER_S)
        page.refilled = now
        if page.tokens < 1.0:
            reason = f"rate limit: at most {RATE_LIMIT_PER_S:g} messages per second"
            self.rejected.append((page.id, reason))
            self.rejected_count += 1
            if now - page.last_limited_log >= 1.0:  # one log line (and answer) per second
                page.last_limited_log = now
                log.warning("page %d: rejected message: %s", page.id, reason)
                self._send(page, {"type": "rejected", "reason": reason})
            return
        page.tokens -= 1.0
        try:
            msg = parse_message(text, self.num_robots)
        except MessageError as err:
            self._reject(page, str(err))
            return
        kind = msg["type"]
        if kind == "claim":
            if self.controller is not None and self.controller is not ws:
                self._reject(page, "claim: another page controls this run")
                return
            self._make_controller(ws, page)
            log.info("page %d now controls the run", page.id)
            self._send(page, {"type": "role", "role": "control"})
            return
        if ws is not self.controller:
            self._reject(page, f"{kind}: read-only: another page controls this run (this "
                               "page watches)")
            return
        loop_now = asyncio.get_running_loop().time()
        if kind == "input":
            fresh = self.input.received == -math.inf  # (a new controller's first input)
            if msg["seq"] > self.input.seq or fresh:
                if msg["seq"] != self.input.seq or fresh:
                    self.input.seq_received = loop_now
                self.input.seq = msg["seq"]
                self.input.velocity = np.array([msg["vx"], msg["vy"]], dtype=float)
            self.input.received = loop_now
        elif kind == "take_over":
            self.input.take_over = msg["robot"]
        elif kind == "hand_back":
            self.input.hand_back = True
        elif kind in ("start", "resume"):
            self.started, self.paused = True, False
        elif kind == "pause":
            self.paused = True
        elif kind == "speed":
            self.speed = float(msg["value"])
            self._due = None  # the new pace from now
        if kind != "input":
            log.info("page %d: %s", page.id, json.dumps(msg))
            if self.last_state is not None:  # every page sees the change at once
                self.publish(self.last_state, record=False)

    def _reject(self, page: _Page, reason: str) -> None:
        self.rejected.append((page.id, reason))
        self.rejected_count += 1
        log.warning("page %d: rejected message: %s", page.id, reason)
        self._send(page, {"type": "rejected", "reason": reason})

    def _send(self, page: _Page, message: dict[str, Any]) -> None:
        """Queue a message for one page (never waits); too many queued: the page is
        dropped."""
        page.post(json.dumps(message, allow_nan=False))
        if len(page.outbox) > PAGE_OUTBOX_LIMIT:
            self._drop(page, f"more than {PAGE_OUTBOX_LIMIT} messages wait to be sent to it")

    async def drain(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s) until every page has been sent all it has queued;
        True if they have."""
        deadline = asyncio.get_running_loop().time() + timeout
        while not all(page.idle for page in self.clients.values()):
            if asyncio.get_running_loop().time() > deadline:
                return False
            await asyncio.sleep(0.01)
        return True

    # ------------------------------------------------------------------ the pace
    @property
    def period(self) -> float:
        """Wall seconds between two steps: ``dt / speed``."""
        return self.dt / self.speed

    def pause_reason(self, now: float) -> str | None:
        """Why no step may run now (None: it may); ``now`` on the event loop's clock."""
        if self.ended:
            return "the run has ended"
        if not self.started:
            return "press Space (or ▶) to start"
        if self.controller is None:
            return "no controlling page: open the console's URL (the run waits)"
        if self.paused:
            return "paused"
        if now - self.input.received > STALE_INPUT_S:
            return (f"{_WAITING_FOR_INPUT} (none for more than "
                    f"{STALE_INPUT_S * 1000:.0f} ms)")
        return None

    async def next_tick(self) -> PersonInput:
        """Wait until the next step may run — its time has come at the current speed, the run
        is started and not paused, a page controls it and its input is fresh — and return
        the person's input latched for that step (a take-over or hand-back request is
        consumed). While the run may not step, the pages get the reason at once."""
        loop = asyncio.get_running_loop()
        while True:
            now = loop.time()
            reason = self.pause_reason(now)
            if reason is not None:
                self._due = None
                if not reason.startswith(_WAITING_FOR_INPUT):  # (not the person's own delay)
                    self.held_at = now
                if reason != self._shown_reason:
                    self._shown_reason = reason
                    if self.last_state is not None:
                        self.publish(self.last_state, record=False)
                await asyncio.sleep(0.005)
                continue
            if self._due is None:
                self._due = now
            if now < self._due - 2e-4:
                await asyncio.sleep(self._due - now)
                continue
            break
        self._shown_reason = None
        tick = loop.time()
        self.tick_due = self._due
        self._due += self.period
        if tick - self._due > self.period:  # far behind (a long step): no burst to catch up
            self._due = tick + self.period
        latched = PersonInput(seq=self.input.seq, velocity=self.input.velocity.copy(),
                              received=self.input.received,
                              seq_received=self.input.seq_received,
                              take_over=self.input.take_over, hand_back=self.input.hand_back)
        self.input.take_over, self.input.hand_back = None, False
        self.input_ages.append(tick - latched.received)
        if latched.seq != self.applied_seq:  # from its first arrival (not a heartbeat), or
            # from when the run could step again (input sent before the start, while paused
            # or during a long step waits for the run, not for the console)
            self.apply_delays.append(tick - max(latched.seq_received, self.held_at))
            self.apply_speeds.append(self.speed)
            self.applied_seq = latched.seq
        return latched

    def next_tick_blocking(self) -> PersonInput:
        """:meth:`next_tick` from another thread than the server's (see
        :meth:`start_in_thread`)."""
        return asyncio.run_coroutine_threadsafe(self.next_tick(), self._loop).result()

    # ------------------------------------------------------------------ publishing
    def _with_status(self, state: dict[str, Any]) -> dict[str, Any]:
        loop = self._loop
        now = loop.time() if loop is not None else 0.0
        reason = self.busy or self.pause_reason(now)
        return {**state, "running": reason is None, "reason": reason,
                "busy": self.busy is not None, "speed": self.speed,
                "applied_seq": self.applied_seq, "watchers": len(self.clients) - (
                    self.controller is not None), "controlled_by_page": self.controller
                is not None}

    def publish(self, state: dict[str, Any], record: bool = True) -> None:
        """Queue a ``state`` message for every page (and keep the trail, when ``record``);
        never waits on a page: each page's writer sends the newest state it has."""
        if record:
            self.last_state = state
            self._extend_trail(state)
        text = json.dumps(self._with_status(state), allow_nan=False)
        for page in self.clients.values():
            page.post(text, state=True)

    def publish_threadsafe(self, state: dict[str, Any]) -> None:
        """:meth:`publish` from another thread than the server's."""
        self._loop.call_soon_threadsafe(self.publish, state)

    def finish(self, result: dict[str, Any]) -> None:
        """The run has ended: queue the ``end`` message (the Table 2 row) for every page
        (:meth:`drain` waits until they have it)."""
        self.ended = True
        self._end_message = {"type": "end", "result": result}
        for page in list(self.clients.values()):
            self._send(page, self._end_message)

    def _extend_trail(self, state: dict[str, Any]) -> None:
        modes = self.scene.get("mode_names", [])
        for r, robot in enumerate(state["robots"]):
            while len(self.trail) <= r:
                self.trail.append([])
            pts = self.trail[r]
            x, y = robot["p"]
            m = modes.index(robot["mode"]) if robot["mode"] in modes else -1
            if (not pts or math.hypot(x - pts[-1][0], y - pts[-1][1]) >= TRAIL_STEP_M
                    or m != pts[-1][2]):
                pts.append([round(x, 3), round(y, 3), m])

    def reset_episode(self, scene: dict[str, Any], num_robots: int, dt: float) -> None:
        """A new episode: its scene, no trail."""
        self.scene, self.num_robots, self.dt = scene, num_robots, dt
        self.trail, self.last_state, self._end_message = [], None, None
        self.ended = False


