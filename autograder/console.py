"""What the course's commands print while a user waits, and the escape sequences of what they read.

- :data:`ANSI`: a terminal's escape sequences (colours, cursor moves), stripped from text that is
  read back: a check's message, a test cell's error, Jupyter Book's log.
- :func:`printable`: text a learner chose (a file name, an exception's message, a heading) with
  the control characters a terminal would obey written out instead (``\\x1b``): shown, never run.
- :func:`wrap`: a message as lines of a width, continuation lines indented, a short vector
  ``[5.00, 5.00]`` or a quoted line of code never broken inside (the self-check's report and
  nbgrader's validate).
- :class:`Heartbeat`: a "still ..." line during a long silence: ``ekf-course check`` while a cell
  runs long (:class:`autograder.selfcheck.report.Streamer`), ``ekf-course build`` while Sphinx reads
  chapters in parallel (:class:`ekf_course.book.Progress`), ``ekf-course grade`` while no job ends
  (:mod:`autograder.grading.batch`).

This module imports nothing of ours (the kernel imports :data:`ANSI` through
:mod:`autograder.nbgrader_validate`).
"""

from __future__ import annotations

import re
import textwrap
import threading
import time

ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: Erase to the end of the line: after a ``\r``, the line is rewritten in place.
ERASE_LINE = "\x1b[K"


#: A vector or a short list as a check quotes it, ``[5.00, 5.00]``, or a short piece of code in
#: backticks, ``F = F_jac(u, x)``: wrapped as one word.
_BRACKETED = re.compile(r"\[[^\[\]\n]{0,40}\]|`[^`\n]{1,60}`")
_KEPT = "\x00"  # stands for a space inside a bracketed vector while the text is wrapped


def wrap(text: str, width: int) -> list[str]:
    """``text`` as lines of at most ``width`` characters (a longer unbreakable word aside): each line
    wrapped on its own, continuation lines indented two more spaces than the line they continue,
    blank lines kept, a bracketed vector of up to 40 characters and a piece of code in backticks of
    up to 60 kept on one line; control characters written out (:func:`printable`)."""
    lines = []
    text = printable(text)
    rows = text.split("\n")  # at newlines only: a \x0c or \u2028 in a quoted value is not a line end
    if len(rows) > 1 and text.endswith("\n"):
        rows.pop()  # a final newline ends the last line, as str.splitlines reads it
    for raw in rows:
        lead = re.match(r"\s*", raw).group(0)
        kept = _BRACKETED.sub(lambda m: m.group(0).replace(" ", _KEPT), raw.replace(_KEPT, ""))
        wrapped = textwrap.wrap(
            kept, width, subsequent_indent=lead + "  ", break_on_hyphens=False, drop_whitespace=True
        )
        lines += [line.replace(_KEPT, " ") for line in wrapped] or [""]
    return lines


#: The characters a terminal acts on: C0 controls but tab and newline, DEL, and the C1 controls
#: (an escape sequence can set the window's title, clear the screen or write the clipboard).
_CONTROLS = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def printable(text: str) -> str:
    """``text`` with every control character a terminal would act on written as ``\\xNN``, so that
    what a learner chose (a file name, an exception's message, a heading) is shown, never obeyed."""
    return _CONTROLS.sub(lambda m: f"\\x{ord(m.group(0)):02x}", str(text))


def say(msg: str = "") -> None:
    """Print one line of a command's output at once (flushed: a log or a pipe sees it as it
    happens), its control characters written out (:func:`printable`)."""
    print(printable(msg), flush=True)


class Heartbeat:
    """Calls ``beat(seconds)`` once nothing has been said for ``after`` seconds, then every
    ``every`` seconds (``after`` by default) while that silence lasts.

    A silence starts at :meth:`restart` (a wait begins, or a line was printed) and ends at
    :meth:`stop` (nothing is waited for: no beat until the next restart); ``seconds`` is how long it
    has lasted. :meth:`tick` looks once and beats if one is due. Used as a context manager, a daemon
    thread ticks every ``poll`` seconds; a caller that must not run a thread (one that forks its
    workers) calls :meth:`tick` from its own loop instead. A tick holds :attr:`lock` while it
    beats: print under it too, and a beat never lands inside another line."""

    def __init__(
        self, beat, after: float, every: float | None = None, clock=time.monotonic, poll: float = 0.5
    ):
        self.beat = beat
        self.after = after
        self.every = after if every is None else every
        self.clock = clock
        self.poll = poll
        self.lock = threading.RLock()
        self._since: float | None = None  # when the silence started; None: nothing is waited for
        self._last: float | None = None  # the last beat of this silence
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def restart(self) -> None:
        """A silence starts now (a wait began, or a line was just printed)."""
        with self.lock:
            self._since, self._last = self.clock(), None

    def stop(self) -> None:
        """Nothing is waited for: no beat until the next :meth:`restart`."""
        with self.lock:
            self._since = None

    def tick(self) -> None:
        """Beat if one is due: the silence has lasted ``after`` seconds, and ``every`` since the last beat."""
        with self.lock:
            if self._since is None:
                return
            now = self.clock()
            if now - self._since < self.after or (self._last is not None and now - self._last < self.every):
                return
            self._last = now
            self.beat(now - self._since)

    def __enter__(self):
        self._done.clear()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()
        self._thread = None

    def _run(self) -> None:
        while not self._done.wait(min(self.poll, self.every)):
            self.tick()
