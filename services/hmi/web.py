"""The HMI's web side: an aiohttp server on its own thread and event loop.

It serves the page (``static/``), Plotly's own ``plotly.min.js`` from the
installed ``plotly`` package (never copied into this repository), a
WebSocket that carries JSON frames to every open page and commands back,
and the history as CSV.

Nothing here touches the HMI's model or Zenoh: the service loop owns those.
``run_on_service(fn)`` hands a call to that loop (``Service.post``) and
awaits its result; the service loop hands frames over with
``broadcast(text)``, which is thread-safe (``call_soon_threadsafe``).
"""

from __future__ import annotations

import asyncio
import importlib.resources
import json
import threading
from pathlib import Path
from typing import Callable

from aiohttp import WSMsgType, web

STATIC = Path(__file__).resolve().parent / "static"
PAGE_FILES = {"app.js": "text/javascript", "style.css": "text/css", "vehicle.js": "text/javascript"}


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
                 csv: Callable[[], str], command: Callable[[dict], None], csv_name: str,
                 timeout_s: float = 5.0):
        self.host, self.port = host, port
        self._post, self._hello, self._csv, self._command = post, hello, csv, command
        self._csv_name = csv_name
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
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/plotly.min.js", self._plotly_js)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/history.csv", self._history_csv)
        app.router.add_get("/favicon.ico", self._no_icon)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        try:
            await web.TCPSite(self._runner, self.host, self.port).start()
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
        text = await self.run_on_service(self._csv)
        return web.Response(text=text, content_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="{self._csv_name}"'})

    async def _ws(self, request):
        ws = web.WebSocketResponse()
        await ws.prepare(request)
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
                if isinstance(msg, dict):
                    self._post(self._command, msg)
        finally:
            self._clients.discard(ws)
        return ws
