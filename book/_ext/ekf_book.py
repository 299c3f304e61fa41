"""The book's own Sphinx extension: a page fetches nothing from the network.

- serves ``book/_vendor/`` (MathJax, require.js, the widget manager; made by ``ekf-course setup``)
  as an extra static path, and stops the build with a clear message if it is missing;
- switches sphinx-thebe off entirely: Jupyter Book always loads it, and it declares
  ``THEBE_JS_URL`` twice per page (a console error) and points at unpkg.com;
- removes the Font Awesome 4 stylesheet that matplotlib's HTML animations link from a CDN (the
  theme's own Font Awesome draws their buttons).

It is loaded through ``sphinx.local_extensions`` in ``_config.yml``.
"""

from __future__ import annotations

import re

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.errors import ConfigError

from ekf_course import vendor

#: ``<link rel="stylesheet" href="https://.../font-awesome...css">`` as matplotlib writes it.
CDN_STYLESHEET = re.compile(r"<link\b[^>]*\bhref=\"https?://[^\"]*font-awesome[^\"]*\"[^>]*>\s*", re.I | re.S)


def check_vendor(app: Sphinx, config) -> None:
    absent = vendor.missing()
    if absent:
        raise ConfigError(
            f"the book's offline assets are missing from {vendor.VENDOR} ({', '.join(absent)}): {vendor.SETUP_HINT}"
        )
    wanted = [config.mathjax_path, *getattr(config, "nb_ipywidgets_js", {})]
    for path in wanted:
        if "://" in path or not (vendor.VENDOR / path).is_file():
            raise ConfigError(
                f"{path!r} (mathjax_path / nb_ipywidgets_js in _config.yml) is not a vendored file"
            )
    config.html_static_path.append(str(vendor.VENDOR))


def disable_thebe(app: Sphinx) -> None:
    for listeners in app.events.listeners.values():
        for listener in list(listeners):
            if getattr(listener.handler, "__module__", "").startswith("sphinx_thebe"):
                app.disconnect(listener.id)
    app.registry.css_files = [(name, attrs) for name, attrs in app.registry.css_files if "thebe" not in name]


def strip_cdn_stylesheets(app: Sphinx, doctree: nodes.document) -> None:
    for node in list(doctree.findall(nodes.raw)):
        if "html" not in node.get("format", "").split():
            continue
        text = node.astext()
        cleaned = CDN_STYLESHEET.sub("", text)
        if cleaned != text:
            node.replace_self(nodes.raw(cleaned, cleaned, format=node["format"]))


def setup(app: Sphinx):
    disable_thebe(app)
    app.connect("config-inited", check_vendor)
    app.connect("doctree-read", strip_cdn_stylesheets)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
