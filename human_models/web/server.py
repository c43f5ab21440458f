"""A real person as the operator: :class:`WebOperator`, driven from a browser console.

The person watches the robots on a web page (``hmrcs_marl/human_models/web/console/``: plain
HTML, JavaScript and CSS served by the package, no build step, no CDN, works offline), is
alerted when a robot is in distress, takes it over, drives it and hands it back. To the env
the person is one more human model under the operator protocol (:mod:`.base`), so
supervisors, the knowledge base, the metrics, recordings and traces work unchanged::

    from hmrcs_marl.human_models.web.server import WebOperator
    human = WebOperator(port=8765)          # prints http://127.0.0.1:8765/?token=...
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human=human)

``hmrcs operate`` (:mod:`hmrcs_marl.eval.operate`) is the usual way in: it runs the episode
in the server's own event loop and shows the supervisor's modes and the metrics too.

Why aiohttp: one dependency (the ``[operate]`` extra) gives the HTTP server, the WebSocket
server and the test client, and the simulation tick runs as a task in the same asyncio loop
as the server, so nothing needs a second process or a message queue.

What the person's input means
    While the person drives robot r, its answer is HUMAN with ρ_hd = p̂ and ρ̇_hd = v (eq 22,
    as the scripted human's control): the human task's velocity reference is exactly the
    person's ``v``. The page sends ``v`` as a direction of norm ≤ 1 (arrow keys / WASD, or
    the joystick pad); the server scales it by the scenario's ``human.speed`` (paper_sim
    0.6 m/s). No key held: ``v = 0``, the person holds the robot where it is.

One person, one robot at a time
    The person drives at most one robot. The others in distress wait in a queue, first come
    first served (the page shows it; the person may pick any of them, as the person decides
    whom to help), and their decision waiting time counts — the env measures it from each
    robot's own distress onset, as for :class:`~.operators.SharedOperator`. A take-over is
    refused (and the page says why) for a robot that is not in distress (the human only acts
    when asked), while another robot is being driven (hand that one back first), and for a
    robot the knowledge base is replaying (it is hidden from the person). Handing back is
    the person's decision (key H or Esc): a robot stays driven after its distress ends
    until the person hands it back.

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
    * Every message is validated (:func:`parse_message`): malformed JSON, an unknown type,
      a missing, extra or ill-typed field, an out-of-range velocity, robot or speed is
      rejected, logged (logger ``hmrcs_marl.operate``) and answered with a ``rejected``
      message; the run goes on. A page may send at most :data:`RATE_LIMIT_PER_S` messages
      per second (a token bucket of :data:`RATE_LIMIT_BURST`); more are rejected.
    * Stale input bound: the controlling page sends its held input at :data:`INPUT_HZ` Hz
      when it has sent nothing else for that long (and at once on every key change; a
      joystick drag at most :data:`PAD_HZ` times a second, so a drag stays within the rate
      limit); a step runs only when the latest input is at most
      :data:`STALE_INPUT_S` seconds old. Otherwise — the page closed, crashed, lost its
      connection or stalled (a frozen or hidden tab) — the simulation pauses: no step runs,
      so the robot under control holds where it is and no robot's clock advances, until
      fresh input arrives. No step ever runs on input older than the bound.
    * A page that stops reading cannot hold up the run: the tick never waits on a page.
      Each page has its own writer task and outbox; a newer ``state`` replaces one the page
      has not been sent yet (a slow page sees fewer states, never stale ones), and a page
      whose send has not completed for :data:`PAGE_SEND_TIMEOUT_S` seconds (its socket's
      buffers are full: it stopped reading) or whose outbox passes
      :data:`PAGE_OUTBOX_LIMIT` messages is dropped (its connection aborted).

The run is real-time at the chosen speed: one step every ``dt / speed`` seconds (20 Hz × the
speed for paper_sim), speed 0.25×–2× (:data:`SPEED_RANGE`).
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
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, HumanModel, OperatorCommand

__all__ = ["WebOperator", "Console", "PersonInput", "MessageError", "parse_message",
           "MESSAGES", "STALE_INPUT_S", "INPUT_HZ", "PAD_HZ", "TRAIL_STEP_M", "SPEED_RANGE",
           "SPEEDS",
           "RATE_LIMIT_PER_S", "RATE_LIMIT_BURST", "MAX_MESSAGE_BYTES", "MAX_INT",
           "PAGE_SEND_TIMEOUT_S",
           "PAGE_OUTBOX_LIMIT", "MAX_PAGES", "REFUSAL_LOG_BURST", "REFUSAL_LOG_PERIOD_S",
           "ALERT_HOLD_S", "CONTENT_SECURITY_POLICY", "require_aiohttp",
           "mode_colours", "scene_of", "state_message", "DistressTimes", "check_speed"]

log = logging.getLogger("hmrcs_marl.operate")

#: A step runs only on input at most this old (s); older, the simulation pauses.
STALE_INPUT_S = 0.25
#: How often the controlling page sends its held input (Hz), as a heartbeat too.
INPUT_HZ = 20
#: The most joystick moves a page sends per second (the latest position, on a timer): with
#: the heartbeat and key changes, well under :data:`RATE_LIMIT_PER_S`.
PAD_HZ = 30
#: A trail gains a point when its robot has moved this far (m) or changed mode.
TRAIL_STEP_M = 0.05
#: The simulation speed range (× real time).
SPEED_RANGE = (0.25, 2.0)
#: The speeds the page's − / + step through.
SPEEDS = (0.25, 0.5, 1.0, 1.5, 2.0)
#: Messages a page may send per second (token bucket rate), and the bucket's size.
RATE_LIMIT_PER_S = 60.0
RATE_LIMIT_BURST = 60
#: The largest message a page may send (bytes); a larger one closes its connection.
MAX_MESSAGE_BYTES = 4096
#: A page whose send has not completed for this long (s) has stopped reading: it is dropped.
PAGE_SEND_TIMEOUT_S = 5.0
#: A page with more messages than this waiting to be sent is dropped.
PAGE_OUTBOX_LIMIT = 256
#: The most pages connected at once (controller and watchers); more are refused (503).
MAX_PAGES = 16
#: Refused requests (a wrong token, Host or Origin) logged per period (s); then one count.
REFUSAL_LOG_BURST = 10
REFUSAL_LOG_PERIOD_S = 60.0
#: A robot that was waiting or driven within this many simulated seconds does not raise a
#: new alert (beep, "needs help" line) when it is queued again: its distress flickers.
ALERT_HOLD_S = 2.0
#: Every response's Content-Security-Policy: nothing but the page's own script, style and
#: WebSocket; no inline script or style markup, no plugins, no framing, no form posts.
CONTENT_SECURITY_POLICY = ("default-src 'none'; script-src 'self'; style-src 'self'; "
                           "img-src 'self' data:; connect-src 'self' ws://{host}; "
                           "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
#: Host names that mean this machine (the console listens on them with any address).
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")

#: The largest integer a message may hold (2**53 − 1, JavaScript's largest exact
#: integer): ``seq`` is 0 to this, a number ("num") a float or an integer within ± this.
MAX_INT = 2**53 - 1
#: The messages a page may send: type → {field: kind} ("int", "num"). Nothing else is
#: accepted.
MESSAGES: dict[str, dict[str, str]] = {
    "input": {"seq": "int", "vx": "num", "vy": "num"},  # held direction, norm <= 1
    "take_over": {"robot": "int"},
    "hand_back": {},
    "start": {},
    "pause": {},
    "resume": {},
    "speed": {"value": "num"},
    "claim": {},  # a watcher asks to become the controller (when none is connected)
}

_STATIC = {"index.html": "text/html", "console.js": "text/javascript",
           "console.css": "text/css"}


def require_aiohttp(what: str = "the operator console") -> None:
    """Import aiohttp, or raise the one-line ``MissingExtraError`` naming ``[operate]``."""
    from hmrcs_marl.extras import require_extra

    require_extra(what, "operate", ("aiohttp",))


def mode_colours(mode_names: list[str]) -> dict[str, str]:
    """Each mode's colour as ``#rrggbb`` (and ``""``: no mode yet), from the core's table
    (:data:`hmrcs_marl.style.MODE_COLOURS`), so the page and the videos agree."""
    from matplotlib.colors import to_hex

    from hmrcs_marl.style import mode_colour

    return {n: to_hex(mode_colour(n)) for n in mode_names} | {"": to_hex(mode_colour(None))}


class MessageError(ValueError):
    """A page's message is invalid; the message says what was expected."""


def parse_message(text: str | bytes, num_robots: int) -> dict[str, Any]:
    """A page's message, validated: the JSON object as a dict.

    Raises:
        MessageError: not JSON, not an object, an unknown ``type``, a missing, extra or
            ill-typed field (``seq`` an integer 0 to :data:`MAX_INT`; a number a float, or
            an integer within ± :data:`MAX_INT`), a velocity of norm > 1, a robot outside
            ``0..num_robots − 1``, a speed outside :data:`SPEED_RANGE`.
    """
    if isinstance(text, bytes):
        raise MessageError("expected a JSON text message, got binary data")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as err:  # (ValueError: also an int of > 4300 digits)
        raise MessageError(f"malformed JSON: {getattr(err, 'msg', err)}") from None
    if not isinstance(data, dict):
        raise MessageError(f"expected a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in MESSAGES:
        raise MessageError(f"unknown type {kind!r} (expected one of {', '.join(MESSAGES)})")
    want = MESSAGES[kind]
    extra = sorted(set(data) - set(want) - {"type"})
    if extra:
        raise MessageError(f"{kind}: unknown field(s) {', '.join(extra)}")
    for key, what in want.items():
        if key not in data:
            raise MessageError(f"{kind}: missing field {key!r}")
        v = data[key]
        if what == "int":  # (robot is range-checked below, with its own message)
            ok = type(v) is int and (key == "robot" or 0 <= v <= MAX_INT)
            expected = "an integer" if key == "robot" else f"an integer from 0 to {MAX_INT}"
        else:  # a JSON integer may be any size: only those a float holds exactly
            ok = (type(v) is float and math.isfinite(v)) or (type(v) is int
                                                             and abs(v) <= MAX_INT)
            expected = "a finite number"
        if not ok:
            shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:30] + "…"
            raise MessageError(f"{kind}: {key}: expected {expected}, got {shown}")
    if kind == "input" and math.hypot(data["vx"], data["vy"]) > 1.0 + 1e-9:
        raise MessageError(f"input: velocity ({data['vx']}, {data['vy']}) out of range: "
                           "expected a direction of norm <= 1")
    if kind == "take_over" and not 0 <= data["robot"] < num_robots:
        raise MessageError(f"take_over: robot {data['robot']} out of range (robot_0.."
                           f"robot_{num_robots - 1})")
    if kind == "speed" and not SPEED_RANGE[0] <= data["value"] <= SPEED_RANGE[1]:
        raise MessageError(f"speed: {data['value']} out of range (expected "
                           f"{SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g})")
    return data


@dataclass
class PersonInput:
    """What the person asked for, latched for one step (:meth:`Console.next_tick`)."""

    seq: int = -1  #: the latest input message's number
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  #: direction, norm ≤ 1
    received: float = -math.inf  #: when it last came, heartbeats too (the loop's clock, s)
    seq_received: float = -math.inf  #: when this ``seq`` first came (the loop's clock, s)
    take_over: int | None = None  #: a robot the person asked to take over
    hand_back: bool = False  #: the person handed back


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
    pacing of the steps. Used by :class:`WebOperator` and :mod:`hmrcs_marl.eval.operate`.

    Args:
        host, port: where to listen (port 0: a free port; :attr:`url` has the real one).
        token: the session token (default: a random one).
        speed: the initial simulation speed (× real time, :data:`SPEED_RANGE`).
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
            import socket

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
        """Serve from a background thread with its own event loop (:class:`WebOperator`
        used from a plain Python loop); returns :attr:`url` once listening."""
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


_WAITING_FOR_INPUT = "waiting for the person's input"


def _is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_speed(speed: float) -> float:
    """``speed`` if within :data:`SPEED_RANGE`, else a ValueError naming ``--speed``."""
    if (isinstance(speed, bool) or not isinstance(speed, (int, float))
            or not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]):
        raise ValueError(f"--speed: expected {SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g} (× real "
                         f"time), got {speed!r}")
    return float(speed)


def _read_static(name: str) -> str:
    return (resources.files("hmrcs_marl.human_models.web") / "console" / name).read_text(
        encoding="utf-8")


class DistressTimes:
    """Per robot: since when it has been in distress (the queue's order, the page's "time in
    distress")."""

    def __init__(self, num_robots: int):
        self.since = np.full(num_robots, np.nan)

    def update(self, t: float, distress: np.ndarray) -> np.ndarray:
        """Seconds in distress per robot at time ``t`` (0 when not)."""
        self.since = np.where(distress, np.where(np.isnan(self.since), t, self.since), np.nan)
        return np.where(distress, t - self.since, 0.0)


def state_message(t: float, step: int, positions: np.ndarray, desired: np.ndarray,
                  modes: list[str | None], operator: np.ndarray, error: np.ndarray,
                  distress: np.ndarray, distress_s: np.ndarray, since: np.ndarray,
                  alive: np.ndarray, extra: dict[str, np.ndarray], detected: np.ndarray,
                  controlled: int, velocity: np.ndarray, step_ms: float) -> dict[str, Any]:
    """The ``state`` message of one step (arrays over robots). The queue: the robots in
    distress that no one drives, first come first served."""
    from hmrcs_marl.human_models.base import STATUS_NAMES

    waiting = distress & alive & (operator == DECIDING)
    order = np.argsort(np.where(waiting, since, np.inf), kind="stable")
    robots = []
    for r in range(len(positions)):
        row = {"p": [float(positions[r, 0]), float(positions[r, 1])],
               "d": [float(desired[r, 0]), float(desired[r, 1])], "mode": modes[r],
               "op": STATUS_NAMES[int(operator[r])], "err": float(error[r]),
               "distress": bool(distress[r]), "distress_s": float(distress_s[r]),
               "alive": bool(alive[r])}
        for key, arr in extra.items():
            v = arr[r]
            row[key] = v.item() if hasattr(v, "item") else v
        robots.append(row)
    return {"type": "state", "t": float(t), "step": int(step), "robots": robots,
            "queue": [int(r) for r in order if waiting[r]], "controlled": int(controlled),
            "input": [float(velocity[0]), float(velocity[1])],
            "detected": [bool(d) for d in detected], "step_ms": round(float(step_ms), 3)}


class WebOperator(HumanModel):
    """A person at a browser as the operator (see the module docstring).

    Args:
        port, host: where the console listens (port 0: a free one).
        speed: the initial simulation speed (× real time).
        token: the session token (default: random).
        open_browser: open the console in the default browser at the first reset.

    Used on its own (``human=WebOperator(port=...)`` in any env loop), it serves the
    console from a background thread at its first reset, prints the URL, and its
    :meth:`step` waits for the next tick (real time, fresh input, not paused); the page then
    shows what an operator sees (positions, distress, the operator's state; the
    supervisor's own mode only as "WT" when it asks for help). :mod:`hmrcs_marl.eval.operate`
    instead runs the console in its own event loop, paces the steps and sets
    :attr:`paced_externally`.
    """

    name = "web"

    def __init__(self, port: int = 0, host: str = "127.0.0.1", speed: float = 1.0,
                 token: str | None = None, open_browser: bool = False):
        self.console = Console(host, port, token, speed)
        self.open_browser = open_browser
        self.paced_externally = False
        self.latched = PersonInput()
        self.notes: list[str] = []  #: what the person asked for and could not have

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        if num_worlds != 1:
            raise ValueError(f"WebOperator: one person operates one world (num_worlds = 1), "
                             f"got {num_worlds}")
        self.driving = -1
        self.human_speed = float(scenario.human.speed)
        self.latched = PersonInput()
        self.notes = []
        self._step = 0
        self._distress = DistressTimes(num_robots)
        self._detected = np.zeros(len(scenario.obstacles), dtype=bool)
        if not self.paced_externally:
            self.console.reset_episode(scene_of(scenario, human=self.name), num_robots,
                                       scenario.dt)
            if not self.console.serving_in_thread:
                url = self.console.start_in_thread()
                print(f"hmrcs operator console: {url}", flush=True)
                if self.open_browser:
                    import webbrowser

                    webbrowser.open(url)

    def latch(self, person: PersonInput) -> None:
        """The person's input for the next step (:meth:`Console.next_tick`'s answer)."""
        self.latched = person

    def close(self) -> None:
        """Stop the console's background server (when this model started it)."""
        self.console.stop_thread()

    def step(self, s: Any) -> OperatorCommand:
        if not self.paced_externally:
            self.latch(self.console.next_tick_blocking())
        cmd = self.command(s)
        if not self.paced_externally:
            self.console.publish_threadsafe(self._situation_state(s, cmd))
        return cmd

    def command(self, s: Any) -> OperatorCommand:
        """The answer for one step from the latched input (see the module docstring)."""
        person, R = self.latched, self.num_robots
        asking = s.in_distress[0] & s.alive[0]
        if person.hand_back and self.driving >= 0:
            self.driving = -1
        r = person.take_over
        if r is not None and r != self.driving:
            if self.driving >= 0:
                self._note(f"robot_{r}: hand back robot_{self.driving} first (one robot at a "
                           "time)")
            elif not asking[r]:
                self._note(f"robot_{r} is not asking for help (the operator acts only when "
                           "asked, or the memory drives it)")
            else:
                self.driving = r
        if self.driving >= 0 and not s.alive[0, self.driving]:
            self._note(f"robot_{self.driving} has stopped: handed back")
            self.driving = -1
        status = np.where(asking, DECIDING, IDLE).astype(np.int8)
        ref_pos, ref_vel = np.zeros((1, R, 2)), np.zeros((1, R, 2))
        if self.driving >= 0:  # ρ_hd = p̂, ρ̇_hd = v: eq 22 gives v_h = v
            d = self.driving
            status[d] = HUMAN
            ref_pos[0, d] = s.position[0, d]
            ref_vel[0, d] = person.velocity * self.human_speed
        return OperatorCommand(status=status[None], reference_position=ref_pos,
                               reference_velocity=ref_vel)

    def _note(self, text: str) -> None:
        self.notes.append(text)
        log.info("take-over refused: %s", text)

    def _situation_state(self, s: Any, cmd: OperatorCommand) -> dict[str, Any]:
        """The ``state`` message from what an operator sees (used on its own)."""
        self._step += 1
        t = float(s.time[0])
        distress = s.in_distress[0]
        self._detected |= s.obstacle_visible[0].any(axis=0)
        op = np.asarray(cmd.status[0])
        modes = ["HT" if o == HUMAN else "WT" if h else None
                 for o, h in zip(op, s.help_requested[0])]
        return state_message(t, self._step, s.position[0], s.desired_position[0], modes, op,
                             s.decision_information[0], distress,
                             self._distress.update(t, distress), self._distress.since,
                             s.alive[0], {}, self._detected, self.driving,
                             self.latched.velocity, 0.0) | {"notes": self.take_notes()}

    def take_notes(self) -> list[str]:
        """The notes since the last call (the page shows them), emptied."""
        notes, self.notes = self.notes, []
        return notes


def scene_of(scenario: Any, *, supervisor: str | None = None, human: str | None = None,
             seed: int | None = None) -> dict[str, Any]:
    """The page's scene of a :class:`~hmrcs_marl.config.Scenario`: what does not change in an
    episode, and the view's bounds (obstacles, starts, targets and the motion tasks' paths,
    padded by d_safe + 0.5 m, as the videos frame it)."""
    from hmrcs_marl.human_models.base import STATUS_NAMES

    sc = scenario
    offset = np.array([r.motion_offset for r in sc.robots], dtype=float)
    velocity = np.array([r.motion_velocity for r in sc.robots], dtype=float)
    obstacles = np.array([o.position for o in sc.obstacles], dtype=float).reshape(-1, 2)
    starts = np.array([r.start for r in sc.robots], dtype=float)
    targets = np.array([r.target for r in sc.robots], dtype=float)
    pts = np.concatenate([obstacles, starts, targets, offset,
                          offset + velocity * sc.scenario.horizon])
    pad = sc.safety.d_safe + 0.5
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    return {"scenario": sc.name, "supervisor": supervisor, "human": human, "seed": seed,
            "dt": sc.dt, "robots": [f"robot_{i}" for i in range(len(sc.robots))],
            "mode_names": list(sc.mode_names), "operator_states": list(STATUS_NAMES),
            "obstacles": obstacles.tolist(), "obstacle_radius": sc.safety.obstacle_radius,
            "robot_radius": sc.safety.robot_radius, "d_safe": sc.safety.d_safe,
            "alert_level": sc.decision.alert_level, "starts": starts.tolist(),
            "targets": targets.tolist(), "human_speed": sc.human.speed,
            "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])],
            "colours": mode_colours(list(sc.mode_names))}
