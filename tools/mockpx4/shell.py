"""PX4's MAVLink shell: a NuttX ``nsh`` session behind SERIAL_CONTROL (device 10).

Follows PX4's ``src/modules/mavlink/mavlink_receiver.cpp`` ``handle_message_serial_control``
(only SERIAL_CONTROL_DEV_SHELL without SERIAL_CONTROL_FLAG_REPLY is taken; the first message
starts the shell; ``count`` bytes go to the shell's input; a message without
SERIAL_CONTROL_FLAG_RESPOND closes the shell), ``src/modules/mavlink/mavlink_shell.cpp`` (the
shell task runs ``nsh_consolemain`` on pipes) and ``mavlink_main.cpp`` (each pass of the MAVLink
loop sends what the shell wrote as one SERIAL_CONTROL, flags SERIAL_CONTROL_FLAG_REPLY, device
10, at most 70 bytes; PX4 addresses it to the sender, fields the mock's MAVLink dialect lacks).

The session is NuttX's ``apps/nshlib/nsh_session.c``: the greeting, the prompt ``nsh> ``, input
echoed as readline reads it (a line typed while a command runs waits for it), and
``nsh: foo: command not found``. Commands: ``uorb top`` and ``uorb status``
(``tools.mockpx4.uorb``); ``uorb`` alone or with another command prints the usage of
``src/systemcmds/uorb/uorb.cpp``.
"""

from __future__ import annotations

from .uorb import START, Topics, TopSampler, status

GREETING = "\nNuttShell (NSH) NuttX-11.0.0\n"  # g_nshgreeting (PX4 v1.15 builds NuttX 11.0.0)
PROMPT = "nsh> "
CHUNK = 70  # bytes of SERIAL_CONTROL.data

UORB_USAGE = """Usage: uorb <command> [arguments...]
 Commands:

   status        Print topic statistics

   top           Monitor topic publication rates
     [-a]        print all instead of only currently publishing topics with
                 subscribers
     [-1]        run only once, then exit
     [<filter1> [<filter2>]] topic(s) to match (implies -a)
"""


class MavlinkShell:
    """One shell session. ``write(data)`` is the shell's input, ``tick(now)`` runs it (call it
    each pass of the loop, ``now`` monotonic [s]), ``read()`` takes up to 70 bytes of output."""

    def __init__(self, topics: Topics, now: float) -> None:
        self.topics = topics
        self._in = bytearray()
        self._line = bytearray()
        self._out = bytearray((GREETING + PROMPT).encode())
        self._job: TopSampler | None = None
        self._now = now

    def write(self, data: bytes) -> None:
        self._in += data

    def available(self) -> int:
        return len(self._out)

    def read(self, n: int = CHUNK) -> bytes:
        out, self._out = bytes(self._out[:n]), self._out[n:]
        return out

    def _print(self, text: str) -> None:
        self._out += text.encode()

    def tick(self, now: float) -> None:
        """Advance the running command, then read (and echo) input while no command runs."""
        self._now = now
        job = self._job
        if job is not None:
            if not job.once and self._in:  # interactive top: any key quits (it reads one)
                del self._in[:1]
                self._finish()
            elif job.due(now):
                self._print(job.table(now))
                if job.once:
                    self._finish()
        while self._job is None and self._in:
            c = self._in[0]
            del self._in[:1]
            if c == ord("\n"):
                self._print("\n")
                line, self._line = self._line.decode(errors="replace"), bytearray()
                self._execute(line.split())
            elif c in (8, 127):  # backspace
                if self._line:
                    del self._line[-1:]
                    self._print("\b \b")
            elif c != ord("\r"):
                self._line.append(c)
                self._out.append(c)

    def _finish(self) -> None:
        self._job = None
        self._print(PROMPT)

    def _execute(self, argv: list[str]) -> None:
        if not argv:
            self._print(PROMPT)
            return
        if argv[0] != "uorb":
            self._print(f"nsh: {argv[0]}: command not found\n")
            self._print(PROMPT)
            return
        sub = argv[1] if len(argv) > 1 else ""
        if sub == "top":
            self._print(START)
            self._job = TopSampler(self.topics, argv[2:], self._now)
            return
        self._print(status(self.topics) if sub == "status" else UORB_USAGE)
        self._print(PROMPT)
