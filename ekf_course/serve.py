"""``ekf-course serve``: the built book over HTTP on loopback, with the standard library.

Opened from a file (``file://``), a page of the book reads, and its search works because the book
answers the search page's downloads itself (``book/_ext/static/ekf-search.js``); but browsers
refuse a ``file://`` page anything fetched, so a page served is the form every web host gives and
the one to use. The server listens on 127.0.0.1 only (nothing on the network can reach it),
serves only ``book/_build/html``, logs nothing but errors, and stops with Ctrl-C.

Text (HTML, CSS, JavaScript, JSON, SVG, notebooks) is sent gzip-compressed to a client that
accepts it, as a web host would (book/README.md, "Serving", has the sizes measured). Each file is
compressed once per change.
"""

from __future__ import annotations

import functools
import gzip
import http.server
import io
import os
from pathlib import Path

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 8000
#: What is worth compressing (images and fonts are compressed formats already).
COMPRESSIBLE = (".html", ".css", ".js", ".json", ".svg", ".txt", ".ipynb", ".map", ".xml")
#: Smaller files are sent as they are (the gzip header would eat the gain).
MIN_GZIP_BYTES = 1024
GZIP_LEVEL = 6


@functools.lru_cache(maxsize=256)
def _gzipped(path: str, mtime_ns: int, size: int) -> bytes:
    with open(path, "rb") as f:
        return gzip.compress(f.read(), compresslevel=GZIP_LEVEL, mtime=0)


def accepts_gzip(header: str | None) -> bool:
    """True if an ``Accept-Encoding`` header accepts gzip (and does not refuse it with ``q=0``)."""
    for part in (header or "").split(","):
        name, _, params = part.strip().partition(";")
        if name.strip().lower() in ("gzip", "*"):
            q = params.strip().removeprefix("q=")
            try:
                return float(q) > 0 if params.strip().startswith("q=") else True
            except ValueError:
                return True
    return False


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Serves files, text gzip-compressed when the client accepts it, without a log line per request."""

    def log_message(self, format, *args):  # noqa: A002 - the standard library's name
        pass

    def send_head(self):
        path = self.translate_path(self.path)
        if os.path.isdir(path):
            index = os.path.join(path, "index.html")
            if not self.path.split("?", 1)[0].endswith("/") or not os.path.isfile(index):
                return super().send_head()  # the redirect to "dir/", or a listing
            path = index
        if not (
            path.endswith(COMPRESSIBLE)
            and os.path.isfile(path)
            and accepts_gzip(self.headers.get("Accept-Encoding"))
        ):
            return super().send_head()
        stat = os.stat(path)
        if stat.st_size < MIN_GZIP_BYTES:
            return super().send_head()
        body = _gzipped(path, stat.st_mtime_ns, stat.st_size)
        self.send_response(200)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Encoding", "gzip")
        self.send_header("Vary", "Accept-Encoding")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Last-Modified", self.date_time_string(int(stat.st_mtime)))
        self.end_headers()
        return io.BytesIO(body)


def make_server(html: Path, port: int = DEFAULT_PORT) -> http.server.ThreadingHTTPServer:
    """A server of ``html`` on 127.0.0.1:``port`` (0: a free port), not yet serving."""
    handler = functools.partial(QuietHandler, directory=str(html))
    return http.server.ThreadingHTTPServer((LOOPBACK, port), handler)


def url_of(server: http.server.HTTPServer) -> str:
    return f"http://{LOOPBACK}:{server.server_address[1]}/"
