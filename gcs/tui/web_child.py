"""The one console process of `gcs tui --serve`: `gcs tui` itself, drawing for browsers.

`gcs.tui.screen_share.SharedConsole` starts ``python -m gcs.tui.web_child FD`` with the
pickled ``(FlyOptions, log levels)`` readable on the inherited file descriptor FD. This
process then runs `gcs.tui.app.run_console` unchanged (its engine process, its shutdown that
lands first) with Textual's web driver (``TEXTUAL_DRIVER`` names `SharedWebDriver`, set by
`SharedConsole`) (`textual/drivers/web_driver.py`, the protocol of
textual-serve's `app_service.py`): screen updates are ``D`` / ``M`` packets (1 type byte, a
4-byte big-endian length, the payload) on the pipe that was standard output, and the browser's
keys and sizes come back the same way on standard input.

That pipe carries the screen alone: whatever the engine process and the simulator it starts
write to standard output goes to standard error instead (`SharedWebDriver` keeps the
original pipe on a private descriptor). Once the app has ended ("exit" meta packet) standard
output is that pipe again, so the closing lines of `run_console` (the session folder, the
final table) reach the terminal of `gcs tui --serve` as plain text.
"""

from __future__ import annotations

import logging
import os
import pickle
import sys
from functools import partial

from textual.drivers.web_driver import WebDriver

__all__ = ["SharedWebDriver", "main"]

_SCREEN_FD: int | None = None
"""The descriptor of the pipe to `SharedConsole` (the original standard output)."""


class SharedWebDriver(WebDriver):
    """Textual's web driver writing to `_SCREEN_FD` (not to whatever fd 1 is now); when the app
    stops, fd 1 is that pipe again. The end of its input (the server has gone) ends the app,
    and so the campaign (`run_console` lands first)."""

    def __init__(self, app, **kwargs):
        super().__init__(app, **kwargs)
        if _SCREEN_FD is not None:
            self.fileno = _SCREEN_FD
            self._write = partial(os.write, _SCREEN_FD)

    def run_input_thread(self) -> None:
        super().run_input_thread()
        if not self.exit_event.is_set():  # end of input: `gcs tui --serve` has gone
            from textual import messages

            self._app.post_message(messages.ExitApp())

    def stop_application_mode(self) -> None:
        super().stop_application_mode()  # writes the "exit" meta packet
        if _SCREEN_FD is not None:
            sys.stdout.flush()
            os.dup2(_SCREEN_FD, 1)


def main(argv: list[str]) -> int:
    """Read the options from descriptor `argv[0]`, run the console, return its exit code
    (those of `gcs tui`: 0, 3 some trial aborted; 1 error, 2 bad configuration)."""
    global _SCREEN_FD
    with os.fdopen(int(argv[0]), "rb") as f:
        options, levels = pickle.load(f)
    _SCREEN_FD = os.dup(1)
    os.dup2(2, 1)  # the engine and the simulator inherit this: their output is not the screen
    logging.basicConfig(
        level=levels.get("", logging.WARNING),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    for name, level in levels.items():
        logging.getLogger(name or None).setLevel(level)
    from gcs.exits import Exit
    from gcs.tui.app import run_console
    from mission.config import ConfigError

    try:
        return run_console(options)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return Exit.BAD_INPUT
    except Exception as exc:  # one line, as `gcs tui` says it (the traceback with -vv)
        logging.getLogger(__name__).debug("the console failed", exc_info=True)
        print(f"error: {' '.join(str(exc).split()) or type(exc).__name__}", file=sys.stderr)
        return Exit.FAILED


if __name__ == "__main__":
    sys.modules.setdefault("gcs.tui.web_child", sys.modules[__name__])  # TEXTUAL_DRIVER's
    raise SystemExit(main(sys.argv[1:]))
