"""A page fetches nothing from the network: the vendored assets are served (and required), sphinx-thebe
is switched off, and matplotlib's animations lose their CDN stylesheet (and get a name for their
slider)."""

from __future__ import annotations

import re
from pathlib import Path

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.errors import ConfigError

from ekf_course import vendor

STATIC = Path(__file__).parent.parent / "static"

#: ``<link rel="stylesheet" href="https://.../font-awesome...css">`` as matplotlib writes it.
CDN_STYLESHEET = re.compile(r"<link\b[^>]*\bhref=\"https?://[^\"]*font-awesome[^\"]*\"[^>]*>\s*", re.I | re.S)
#: matplotlib's animation slider, which has no label.
ANIM_SLIDER = re.compile(r'<input (id="_anim_slider\w+" type="range")')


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
    config.html_static_path.append(str(STATIC))


def disable_thebe(app: Sphinx) -> None:
    for listeners in app.events.listeners.values():
        for listener in list(listeners):
            if getattr(listener.handler, "__module__", "").startswith("sphinx_thebe"):
                app.disconnect(listener.id)
    app.registry.css_files = [(name, attrs) for name, attrs in app.registry.css_files if "thebe" not in name]


def clean_raw_html(app: Sphinx, doctree: nodes.document) -> None:
    """Matplotlib's animations: no CDN stylesheet, and a name for the slider."""
    for node in list(doctree.findall(nodes.raw)):
        if "html" not in node.get("format", "").split():
            continue
        text = node.astext()
        cleaned = CDN_STYLESHEET.sub("", text)
        cleaned = ANIM_SLIDER.sub(r'<input \1 aria-label="Frame of the animation"', cleaned)
        if cleaned != text:
            node.replace_self(nodes.raw(cleaned, cleaned, format=node["format"]))
