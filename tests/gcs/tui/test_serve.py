"""`gcs tui --serve`: the console in a browser, as a browser reaches it: real HTTP and
WebSocket requests (aiohttp) to a real `gcs tui --sim --serve` process, the browser protocol
of textual-serve (``["stdin", keys]``, ``["resize", size]``; the screen as binary frames)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import pytest
from aiohttp import web

from gcs.tui.serve import COOKIE, _Site

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[3]
_ESCAPES = re.compile(r"\x1b\[[0-9;?<>=$]*[ -/]*[@-~]|\x1b\][^\x07]*\x07|\x1b[()][0-9A-Za-z]")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def gcs(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs", *args], cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, **kwargs,
    )  # fmt: skip


class Screen:
    """What one browser's WebSocket has shown so far, as plain text."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse):
        self.ws = ws
        self.data = bytearray()
        self.task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        async for message in self.ws:
            if message.type == aiohttp.WSMsgType.BINARY:
                self.data += message.data

    @property
    def text(self) -> str:
        return _ESCAPES.sub("", self.data.decode("utf-8", "replace"))

    async def press(self, key: str) -> None:
        await self.ws.send_json(["stdin", key])

    async def shows(self, text: str, timeout: float) -> bool:
        t0 = time.monotonic()
        while text not in self.text:
            if time.monotonic() - t0 > timeout:
                return False
            await asyncio.sleep(0.1)
        return True


async def wait_listening(session, url: str, process: subprocess.Popen, timeout: float) -> None:
    t0 = time.monotonic()
    while True:
        with contextlib.suppress(aiohttp.ClientConnectorError):
            async with session.get(url):
                return
        if process.poll() is not None:
            raise AssertionError(f"gcs tui --serve ended: {process.communicate()}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"nothing served at {url} within {timeout:.0f} s")
        await asyncio.sleep(0.25)


@pytest.mark.timeout(120)
async def test_the_served_console_has_one_operator_and_the_others_watch(tmp_path):
    port, token = free_port(), "s3cret-t0ken"
    base = f"http://127.0.0.1:{port}"
    proc = gcs("tui", "--sim", "--trials", "1", "--out", str(tmp_path / "sessions"),
               "--serve", f"127.0.0.1:{port}", "--token", token,
               "--sim-log", str(tmp_path / "mockpx4.log"))  # fmt: skip
    jar = aiohttp.CookieJar(unsafe=True)  # cookies for an IP address
    try:
        async with aiohttp.ClientSession(cookie_jar=jar) as browser:
            await wait_listening(browser, base + "/", proc, 60)
            # without the token, or with a wrong one: 403 and nothing else, for every route
            for path in ("/", "/?token=wrong", "/static/js/textual.js", "/ws"):
                async with browser.get(base + path) as r:
                    assert (r.status, await r.text()) == (403, "403: Forbidden\n"), path
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await browser.ws_connect(base + "/ws", headers={"Cookie": f"{COOKIE}=wrong"})
            assert refused.value.status == 403
            # the token in the address: the page sets it as a cookie and reloads without it
            async with browser.get(f"{base}/?token={token}") as r:
                page = await r.text()
                assert r.status == 200 and r.url.query.get("token") is None
            assert f'data-session-websocket-url="ws://127.0.0.1:{port}/ws"' in page
            async with browser.get(base + "/static/js/textual.js") as r:
                assert r.status == 200

            operator = Screen(await browser.ws_connect(base + "/ws?width=120&height=40"))
            assert await operator.shows("kilc-gcs", 20), operator.text[-2000:]
            watcher = Screen(await browser.ws_connect(base + "/ws?width=100&height=30"))
            assert await watcher.shows("kilc-gcs", 10), "a late browser sees the whole console"
            # the watcher's key does not reach the console; the operator's does, both see it
            await watcher.press("h")
            await asyncio.sleep(1.5)
            await operator.press("l")
            assert await operator.shows("l land: not flying", 10), operator.text[-2000:]
            assert await watcher.shows("l land: not flying", 5)
            assert "h hold:" not in operator.text and "h hold:" not in watcher.text
            # the operator leaves: the watcher has control now
            await operator.ws.close()
            await watcher.press("h")
            assert await watcher.shows("h hold: not flying", 10), watcher.text[-2000:]
            await watcher.press("q")  # on the ground: quits at once
            out, err = await asyncio.to_thread(proc.communicate, timeout=60)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)  # lands (if needed) and ends the campaign
            proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "session: " in out, out  # the closing lines reach the server's terminal
    said = re.findall(r"^browser .*$", err, re.M)  # the terminal says who has control
    assert [line.split("): ")[-1] for line in said[:2]] == ["the operator", "watching"], err
    assert any(line.endswith("is the operator now") for line in said), err
    assert len(list((tmp_path / "sessions").iterdir())) == 1


@pytest.mark.timeout(60)
def test_serving_beyond_this_computer_needs_a_token(tmp_path):
    port = free_port()
    env = {**os.environ}
    proc = gcs("tui", "--sim", "--out", str(tmp_path / "sessions"), "--serve", f"0.0.0.0:{port}",
               env=env)  # fmt: skip
    out, err = proc.communicate(timeout=50)
    assert proc.returncode == 2, (out, err)
    assert "live.serve" in err and "token" in err, err
    assert not (tmp_path / "sessions").exists()  # nothing started
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0  # nothing listens
    proc = gcs("tui", "--sim", "--token", "abc", env=env)
    out, err = proc.communicate(timeout=50)
    assert proc.returncode == 2 and "--token" in err, err


async def test_without_a_token_only_this_computer_and_the_consoles_own_page_get_in():
    """Loopback without a token: a page request naming another host (DNS rebinding) and a
    WebSocket opened by another site's page (its Origin) get 403; the page itself loads."""
    app = _Site(console=None, host="127.0.0.1", token="", title="t").application()
    runner = web.AppRunner(app)
    await runner.setup()
    port = free_port()
    await web.TCPSite(runner, "127.0.0.1", port).start()
    base = f"http://127.0.0.1:{port}"
    try:
        async with aiohttp.ClientSession() as browser:
            async with browser.get(base + "/") as r:
                assert r.status == 200 and "textual-terminal" in await r.text()
            async with browser.get(base + "/", headers={"Host": f"evil.example:{port}"}) as r:
                assert r.status == 403
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await browser.ws_connect(base + "/ws", origin="http://evil.example")
            assert refused.value.status == 403
    finally:
        await runner.cleanup()
