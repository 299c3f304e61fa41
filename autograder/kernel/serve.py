"""The kernel's side of judging: answer the judge's request with what the learner's functions returned.

The judge evaluates ``answer(REQUEST)`` in the kernel (a silent ``execute_request`` with one user
expression). ``REQUEST`` is a :func:`autograder.wire.dumps` text of::

    {"v": 1, "program": "each", "data": <encoded>, "parts": {"fn": {"name": "kf_update",
     "params": ["x", "P", "z", "H", "R"], "forbid": [...], "watch": null, "value": false}}}

and the answer is the same kind of text of ``{"v": 1, "outcomes": {part: [...]}, "stopped": null}``:
the :class:`~autograder.wire.Outcome` of every call each part got, until the program ended or was
stopped (the name of the exception that stopped the program: ``"KeyboardInterrupt"`` for the judge's
interrupt and for one the learner's code raised alike, since only the judge knows whether it sent
one). Nothing the learner's code prints leaves the kernel while it runs. Whatever this function is
replaced by, the judge reads its answer as untrusted data (:func:`autograder.wire.decode_outcomes`).
"""

from __future__ import annotations

import contextlib
import io
import json

from ..errors import CheckFailed
from ..wire import decode, dumps, encode_outcomes, loads
from .callbacks import build
from .calls import quiet, recorder_for
from .programs import PROGRAMS

VERSION = 1


class _Discard(io.TextIOBase):
    """Where the learner's prints go while the judge's calls run: nowhere."""

    def writable(self) -> bool:
        return True

    def write(self, text) -> int:
        return len(text)


def respond(request: dict, namespace: dict) -> dict:
    """The answer to a decoded request, calling the functions of ``namespace`` (a notebook's globals)."""
    data = decode(request["data"], build=build)
    parts = {key: recorder_for(namespace, spec) for key, spec in request["parts"].items()}
    stopped = None
    sink = _Discard()
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink), quiet():
            PROGRAMS[request["program"]](data, **parts)
    except CheckFailed:
        pass  # the learner's answer stopped the program; the judge's replay stops at the same place
    except KeyboardInterrupt:
        stopped = "KeyboardInterrupt"  # the judge's timeout, or the learner's code: the judge says which
    except Exception as exc:  # noqa: BLE001 - a learner's object that breaks the loop: the replay says how
        stopped = f"{type(exc).__name__}"
    return {
        "v": VERSION,
        "outcomes": {key: encode_outcomes(rec.outcomes) for key, rec in parts.items()},
        "stopped": stopped,
    }


def answer(request_text: str) -> str:
    """``respond`` to a :func:`~autograder.wire.dumps` text in the running IPython kernel."""
    from IPython import get_ipython

    request = loads(request_text)
    return dumps(respond(request, get_ipython().user_ns))


def roundtrip(response: dict) -> dict:
    """``response`` as it arrives on the other side (JSON text and back): the in-process transport
    uses it, so a check reads exactly what it would read from a kernel."""
    return json.loads(json.dumps(response, allow_nan=False))
