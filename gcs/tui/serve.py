"""`gcs tui --serve [HOST:]PORT`: the console in a web browser.

The page and its terminal are textual-serve's (`textual_serve/templates/app_index.html`,
`static/js/textual.js`: xterm.js speaking ``["stdin", text]``, ``["resize", {"width",
"height"}]``, ``["ping", x]``, ``["focus"]`` / ``["blur"]`` as JSON text frames, the screen
coming back as binary frames); what is behind it is ours: one console and one engine for
every browser (`gcs.tui.screen_share.SharedConsole`: the first browser is the operator, the
others watch), opened when the command starts, before anyone connects.

Access:
- HOST defaults to 127.0.0.1 (this computer only). Any other address needs `live.serve_token`
  (or ``--token``): the configuration check refuses it otherwise, before anything starts.
- With a token, every request (the page, its scripts, the WebSocket) must carry it, as
  ``?token=TOKEN`` (the page then sets it as a cookie and reloads without it) or as that
  cookie; anything else gets 403 and nothing more. The comparison is `hmac.compare_digest`.
  This is plain HTTP: the token gates who opens the console, it encrypts nothing (use an SSH
  tunnel or a TLS proxy across a network you do not trust).
- Without a token (loopback only), a request must name a loopback host (no DNS rebinding),
  and a WebSocket opened by a web page must come from the console's own page (its Origin): a
  site in the operator's browser cannot reach the console.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import signal
import socket
import sys
from pathlib import Path
from urllib.parse import urlsplit

__all__ = ["COOKIE", "serve_console"]

COOKIE = "kilc_gcs_token"
"""The cookie that carries the token after the first page load."""

_FORBIDDEN = "403: Forbidden\n"


def _template_dirs() -> tuple[Path, Path]:
    import textual_serve

    base = Path(textual_serve.__file__).parent
    return base / "templates", base / "static"


class _Site:
    """The HTTP side: the page, the static files, the WebSocket of each browser."""

    def __init__(self, console, host: str, token: str, title: str):
        self.console = console  # a gcs.tui.screen_share.SharedConsole
        self.host = host
        self.token = token  # "": loopback only, checked by Host and Origin instead
        self.title = title

    # ------------------------------------------------------------------ access
    def _token_ok(self, given: str | None) -> bool:
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def allowed(self, request) -> bool:
        """Whether `request` may see anything at all."""
        if self.token:
            return self._token_ok(request.query.get("token")) or self._token_ok(
                request.cookies.get(COOKIE)
            )
        from mission.config import is_loopback

        name = (request.host or "").rsplit(":", 1)[0].strip("[]")
        if not (is_loopback(name) or name in ("::1", self.host)):
            return False
        origin = request.headers.get("Origin")
        if origin is not None and request.path == "/ws":
            return urlsplit(origin).netloc == request.host
        return True

    def application(self):
        from aiohttp import web

        templates, static = _template_dirs()
        self._page = (templates / "app_index.html").read_text()

        @web.middleware
        async def gate(request, handler):
            if not self.allowed(request):
                return web.Response(status=403, text=_FORBIDDEN)
            return await handler(request)

        app = web.Application(middlewares=[gate])
        app.add_routes(
            [
                web.get("/", self.page),
                web.get("/ws", self.websocket),
                web.static("/static", static),
            ]
        )
        return app

    # ------------------------------------------------------------------ handlers
    async def page(self, request):
        """The console's page (textual-serve's), its WebSocket URL on the host the browser
        asked for; a ``?token=`` becomes a cookie and the page reloads without it."""
        import jinja2
        from aiohttp import web

        if "token" in request.query:
            query = request.query.copy()
            del query["token"]
            response = web.HTTPSeeOther(request.rel_url.with_query(query).human_repr())
            response.set_cookie(COOKIE, self.token, httponly=True, samesite="Strict", path="/")
            raise response
        font = request.query.get("fontsize", "16")
        ws = f"{'wss' if request.secure else 'ws'}://{request.host}/ws"
        html = jinja2.Template(self._page, autoescape=True).render(
            font_size=int(font) if font.isdigit() else 16,
            app_websocket_url=ws,
            config={"static": {"url": "/static/"}},
            application={"name": self.title},
            ping_url="",
        )
        return web.Response(text=html, content_type="text/html")

    async def websocket(self, request):
        """One browser: a viewer of the shared console while its WebSocket is open."""
        from aiohttp import WSMsgType, web

        from gcs.tui.screen_share import Viewer

        ws = web.WebSocketResponse(heartbeat=15)
        await ws.prepare(request)
        viewer = Viewer(send=ws.send_bytes, close=ws.close, size=_size(request.query))
        role = "the operator" if await self.console.attach(viewer) else "watching"
        _say(f"browser {viewer.id} ({request.remote}): {role}")
        try:
            async for message in ws:
                if message.type != WSMsgType.TEXT:
                    continue
                with contextlib.suppress(ValueError, TypeError, KeyError, IndexError):
                    await self._on_message(viewer, ws, json.loads(message.data))
        finally:
            now = await self.console.detach(viewer)
            _say(f"browser {viewer.id} has gone" + (f"; browser {now.id} is the operator now"
                                                     if now is not None else ""))  # fmt: skip
        return ws

    async def _on_message(self, viewer, ws, envelope: list) -> None:
        kind = envelope[0]
        if kind == "stdin":
            await self.console.keys(viewer, str(envelope[1]))
        elif kind == "resize":
            await self.console.resize(viewer, int(envelope[1]["width"]),
                                      int(envelope[1]["height"]))  # fmt: skip
        elif kind == "ping":
            await ws.send_json(["pong", envelope[1]])
        elif kind in ("focus", "blur"):
            await self.console.focus(viewer, kind == "focus")


def _say(line: str) -> None:
    """A line for the person at the terminal of `gcs tui --serve`."""
    print(line, file=sys.stderr, flush=True)


def _size(query) -> tuple[int, int]:
    try:
        return max(1, int(query.get("width", 80))), max(1, int(query.get("height", 24)))
    except ValueError:
        return 80, 24


def serve_console(options, host: str, port: int, token: str, log_levels: dict[str, int]) -> int:
    """Serve the console of `options` (a `gcs.runner.FlyOptions`, already checked) on
    http://`host`:`port`/ until the console ends (`q` in the operator's browser, Ctrl-C or
    SIGTERM here: the campaign's shutdown lands first); returns the console's exit code (those
    of `gcs tui`). The port is taken before the campaign opens: a port in use is an OSError
    and nothing has started."""
    sock = socket.create_server((host, port), reuse_port=False)
    sock.setblocking(False)
    try:
        return asyncio.run(_serve(options, sock, token, log_levels))
    finally:
        sock.close()


async def _serve(options, sock, token: str, log_levels: dict[str, int]) -> int:
    from aiohttp import web

    from gcs.tui.link import lower_console_priority
    from gcs.tui.screen_share import ConsoleFailed, SharedConsole

    host, port = sock.getsockname()[:2]
    console = SharedConsole(options, log_levels)
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stopping.set)
    try:
        await console.start()
    except ConsoleFailed as exc:
        return exc.code
    lower_console_priority()  # the engine (started by the console) keeps its priority
    site_app = _Site(console, host, token, "kilc-gcs operator console").application()
    runner = web.AppRunner(site_app, handle_signals=False, access_log=None, shutdown_timeout=5.0)
    await runner.setup()
    await web.SockSite(runner, sock).start()
    where = f"http://{host}:{port}/" + ("?token=..." if token else "")
    _say(f"console served on {where} (Ctrl-C: land and quit)")
    ended = asyncio.ensure_future(console.ended.wait())
    stop = asyncio.ensure_future(stopping.wait())
    await asyncio.wait([ended, stop], return_when=asyncio.FIRST_COMPLETED)
    if not console.ended.is_set():
        _say("landing (if needed) and closing the session ...")
        await console.quit()
    code = await console.wait()
    stop.cancel()
    await runner.cleanup()
    return code
