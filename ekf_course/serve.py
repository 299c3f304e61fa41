"""``ekf-course serve``: the built book over HTTP on loopback, with the standard library.

Opened from a file (``file://``), a page of the book reads, and its search works because the book
answers the search page's downloads itself (``book/_ext/static/ekf-search.js``); but browsers
refuse a ``file://`` page anything fetched, so a page served is the form every web host gives and
the one to use. The server listens on 127.0.0.1 only (nothing on the network can reach it),
serves only ``book/_build/html``, logs nothing but errors, and stops with Ctrl-C.
"""

from __future__ import annotations

import functools
import http.server
from pathlib import Path

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 8000


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Serves files, without a log line per request."""

    def log_message(self, format, *args):  # noqa: A002 - the standard library's name
        pass


def make_server(html: Path, port: int = DEFAULT_PORT) -> http.server.ThreadingHTTPServer:
    """A server of ``html`` on 127.0.0.1:``port`` (0: a free port), not yet serving."""
    handler = functools.partial(QuietHandler, directory=str(html))
    return http.server.ThreadingHTTPServer((LOOPBACK, port), handler)


def url_of(server: http.server.HTTPServer) -> str:
    return f"http://{LOOPBACK}:{server.server_address[1]}/"
