"""The HMI's web side: an aiohttp server on its own thread and event loop.

It serves the page (``static/``), Plotly's own ``plotly.min.js`` from the
installed ``plotly`` package (never copied into this repository), a
WebSocket that carries JSON frames to every open page and commands back,
and the history as CSV.

Nothing here touches the HMI's model or Zenoh: the service loop owns those.
``run_on_service(fn)`` hands a call to that loop (``Service.post``) and
awaits its result; the service loop hands frames over with
``broadcast(text)``, which is thread-safe (``call_soon_threadsafe``).

Who may do what is decided here, before anything reaches the service loop:

* every request must name this host (an IP address, ``localhost``, this
  host's name or one of ``allowed_hosts``): a page of another site that got
  its name resolved to this address (DNS rebinding) is refused;
* the WebSocket refuses a browser page of any other origin than its own (or
  ``allowed_origins``): WebSockets are not bound by the same-origin policy,
  so without this any page the user visits could read and steer the HMI;
* ``POST /login`` (user and password, JSON or form) gives an operator a
  session cookie (HttpOnly, SameSite=Strict); ``POST /logout`` ends it;
* commands that change something (``WRITE_COMMANDS``) are taken only on a
  WebSocket opened with an operator's session, and refused with a ``denied``
  frame otherwise; reading stays open to all (unless not ``public_read``).
"""

from __future__ import annotations

import asyncio
import importlib.resources
import ipaddress
import json
import socket
import ssl
import threading
import time
from pathlib import Path
from typing import Callable

from aiohttp import WSMsgType, web

from services.hmi.login import Sessions

STATIC = Path(__file__).resolve().parent / "static"
PAGE_FILES = {"app.js": "text/javascript", "style.css": "text/css", "vehicle.js": "text/javascript"}
WRITE_COMMANDS = ("calib_put", "nav_swap")
COOKIE = "ins_hmi_session"
MAX_COMMAND_BYTES = 16384


def _host_name(host_header: str) -> str:
    """The name in a Host header, without port or IPv6 brackets, lower case."""
    host = host_header.strip().lower()
    if host.startswith("["):
        return host[1:host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def host_allowed(host_header: str | None, extra: tuple[str, ...]) -> bool:
    """Whether a request naming ``host_header`` is for this HMI (see module docstring)."""
    if not host_header:
        return False
    name = _host_name(host_header)
    try:
        ipaddress.ip_address(name)
        return True  # an address cannot be rebound to another site
    except ValueError:
        pass
    own = socket.gethostname().lower()
    return name in {"localhost", own, f"{own}.local", *(h.lower() for h in extra)}


def plotly_js_path() -> Path:
    """``plotly.min.js`` as shipped inside the installed plotly package."""
    path = importlib.resources.files("plotly") / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise FileNotFoundError(f"plotly.min.js is not in the plotly package ({path})")
    return Path(str(path))


class WebServer:
    """The HTTP and WebSocket server of the HMI.

    post: thread-safe ``post(fn)`` that runs ``fn()`` on the service loop.
    hello: returns the JSON text a newly connected page gets (run on the
        service loop).
    csv: returns the history as CSV text (run on the service loop).
    command: ``command(msg)`` for each JSON map a page sends (run on the
        service loop).
    csv_name: file name offered for the CSV download.
    """

    def __init__(self, host: str, port: int, post: Callable, hello: Callable[[], str],
                 csv: Callable[[], str], command: Callable[[dict, str | None], None],
                 csv_name: str, sessions: Sessions, public_read: bool = True,
                 nav_swap: bool = False, allowed_origins: tuple[str, ...] = (),
                 allowed_hosts: tuple[str, ...] = (), ssl_context: ssl.SSLContext | None = None,
                 denied: Callable[[str], None] = lambda reason: None, timeout_s: float = 5.0):
        self.host, self.port = host, port
        self._post, self._hello, self._csv, self._command = post, hello, csv, command
        self._csv_name = csv_name
        self._sessions = sessions
        self._public_read = public_read
        self._nav_swap = nav_swap
        self._allowed_origins = {o.rstrip("/").lower() for o in allowed_origins}
        self._allowed_hosts = allowed_hosts
        self._ssl = ssl_context
        self._denied = denied
        self._timeout_s = timeout_s
        self._plotly = plotly_js_path()
        self._clients: set[web.WebSocketResponse] = set()
        self._sending: set[web.WebSocketResponse] = set()
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="hmi-web",
                                        daemon=True)

    # ---- lifecycle ----------------------------------------------------------
    def start(self):
        """Bind and serve; raises OSError when the address cannot be bound."""
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._start(), self._loop).result(timeout=10)

    async def _start(self):
        app = web.Application(middlewares=[self._check_host], client_max_size=MAX_COMMAND_BYTES)
        app.router.add_get("/", self._index)
        app.router.add_post("/login", self._login)
        app.router.add_post("/logout", self._logout)
        app.router.add_get("/whoami", self._whoami)
        app.router.add_get("/plotly.min.js", self._plotly_js)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/history.csv", self._history_csv)
        app.router.add_get("/favicon.ico", self._no_icon)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        try:
            await web.TCPSite(self._runner, self.host, self.port, ssl_context=self._ssl).start()
        except OSError:
            await self._runner.cleanup()
            raise

    def stop(self):
        if self._thread.is_alive():
            if self._runner is not None:
                asyncio.run_coroutine_threadsafe(self._close(), self._loop).result(timeout=10)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)

    async def _close(self):
        for ws in list(self._clients):
            await ws.close()
        await self._runner.cleanup()

    # ---- service loop <-> web loop -----------------------------------------
    async def run_on_service(self, fn: Callable, *args):
        """Run ``fn(*args)`` on the service loop; its result here."""
        fut = self._loop.create_future()

        def settle(ok: bool, value):
            if not fut.done():
                (fut.set_result if ok else fut.set_exception)(value)

        def call():
            try:
                value, ok = fn(*args), True
            except Exception as exc:  # noqa: BLE001 - handed to the awaiting request
                value, ok = exc, False
            self._loop.call_soon_threadsafe(settle, ok, value)

        self._post(call)
        return await asyncio.wait_for(fut, self._timeout_s)

    def broadcast(self, text: str):
        """Send ``text`` to every open page; callable from any thread."""
        self._loop.call_soon_threadsafe(self._send_all, text)

    def _send_all(self, text: str):
        for ws in list(self._clients):
            if ws.closed:
                self._clients.discard(ws)
            elif ws not in self._sending:
                # A page still taking the previous frame (slow or vanished) skips this
                # one: frames never pile up in memory behind a dead connection.
                self._sending.add(ws)
                self._loop.create_task(self._send(ws, text))

    async def _send(self, ws: web.WebSocketResponse, text: str):
        try:
            await ws.send_str(text)
        except ConnectionError:
            self._clients.discard(ws)
        finally:
            self._sending.discard(ws)

    # ---- who may ------------------------------------------------------------
    @web.middleware
    async def _check_host(self, request, handler):
        if not host_allowed(request.headers.get("Host"), self._allowed_hosts):
            self._post(self._denied, f"request for host {request.headers.get('Host')!r}")
            raise web.HTTPForbidden(text="unknown host name\n")
        return await handler(request)

    def _origin_allowed(self, request) -> bool:
        """No Origin (not a browser page) or the page's own, or an allowed one."""
        origin = request.headers.get("Origin")
        if origin is None:
            return True
        origin = origin.rstrip("/").lower()
        own = f"{'https' if self._ssl else 'http'}://{request.headers.get('Host', '')}".lower()
        return origin == own or origin in self._allowed_origins

    def user_of(self, request) -> str | None:
        return self._sessions.user_of(request.cookies.get(COOKIE), time.monotonic())

    def _may_read(self, request) -> bool:
        return self._public_read or self.user_of(request) is not None

    async def _login(self, request):
        if not self._origin_allowed(request):
            self._post(self._denied, f"login from origin {request.headers.get('Origin')!r}")
            raise web.HTTPForbidden(text="login from another site\n")
        try:
            form = await (request.json() if request.content_type == "application/json"
                          else request.post())
            name, password = str(form["user"]), str(form["password"])
        except (ValueError, KeyError, TypeError):
            raise web.HTTPBadRequest(text="login needs user and password\n") from None
        # PBKDF2 takes a fifth of a second: off the event loop.
        token = await asyncio.get_running_loop().run_in_executor(
            None, self._sessions.login, name, password, time.monotonic())
        if token is None:
            self._post(self._denied, f"failed login as {name[:64]!r}")
            raise web.HTTPForbidden(text="wrong name or password\n")
        resp = web.json_response({"user": name})
        resp.set_cookie(COOKIE, token, httponly=True, samesite="Strict", secure=bool(self._ssl),
                        max_age=int(self._sessions.lifetime_s))
        return resp

    async def _logout(self, request):
        self._sessions.logout(request.cookies.get(COOKIE))
        resp = web.json_response({"user": None})
        resp.del_cookie(COOKIE)
        return resp

    async def _whoami(self, request):
        return web.json_response(self._access(request))

    def _access(self, request) -> dict:
        user = self.user_of(request)
        return {"type": "access", "user": user, "mode": "operator" if user else "read-only",
                "operators": bool(self._sessions.operators), "public_read": self._public_read,
                "nav_swap": self._nav_swap}

    # ---- handlers -----------------------------------------------------------
    async def _index(self, request):
        return web.FileResponse(STATIC / "index.html")

    async def _no_icon(self, request):
        return web.Response(status=204)

    async def _plotly_js(self, request):
        return web.FileResponse(self._plotly, headers={"Content-Type": "text/javascript"})

    async def _static(self, request):
        name = request.match_info["name"]
        if name not in PAGE_FILES:
            raise web.HTTPNotFound()
        return web.FileResponse(STATIC / name, headers={"Content-Type": PAGE_FILES[name]})

    async def _history_csv(self, request):
        if not self._may_read(request):
            raise web.HTTPUnauthorized(text="log in to download the history\n")
        if request.headers.get("Sec-Fetch-Site") == "cross-site":
            raise web.HTTPForbidden(text="the history is not served to other sites\n")
        text = await self.run_on_service(self._csv)
        return web.Response(text=text, content_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="{self._csv_name}"'})

    async def _ws(self, request):
        if not self._origin_allowed(request):
            self._post(self._denied, f"WebSocket from origin {request.headers.get('Origin')!r}")
            raise web.HTTPForbidden(text="WebSocket from another site\n")
        if not self._may_read(request):
            raise web.HTTPUnauthorized(text="log in to watch\n")
        token = request.cookies.get(COOKIE)
        ws = web.WebSocketResponse(max_msg_size=MAX_COMMAND_BYTES)
        await ws.prepare(request)
        await ws.send_str(json.dumps(self._access(request)))
        await ws.send_str(await self.run_on_service(self._hello))
        self._clients.add(ws)
        try:
            async for m in ws:
                if m.type != WSMsgType.TEXT:
                    continue
                try:
                    msg = json.loads(m.data)
                except ValueError:
                    continue  # a page never sends this; nothing to do with it
                if not isinstance(msg, dict):
                    continue
                # Checked on every command: a session can end while the page stays open.
                user = self._sessions.user_of(token, time.monotonic())
                if msg.get("type") in WRITE_COMMANDS and user is None:
                    self._post(self._denied, f"{msg.get('type')} from a read-only page")
                    await ws.send_str(json.dumps({"type": "denied", "command": msg.get("type"),
                                                  "reason": "log in as an operator first"}))
                    continue
                self._post(self._command, msg, user)
        finally:
            self._clients.discard(ws)
        return ws
