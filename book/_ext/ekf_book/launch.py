"""A chapter page's header: a button for its lesson notebook, and a Launch menu (the learner's
JupyterLab, the course's JupyterHub if configured, the download, why no Binder or Colab)."""

from __future__ import annotations

from sphinx.application import Sphinx

#: Chapter pages are ``chapters/<name>``; their lesson notebook is ``chapters/downloads/<name>.ipynb``.
CHAPTER_PREFIX = "chapters/"
#: Where a learner's own JupyterLab listens by default (``jupyter lab`` in the course folder).
DEFAULT_JUPYTERLAB_URL = "http://localhost:8888"


def _context_option(app: Sphinx, key: str, default: str = "") -> str:
    return str((app.config.html_context or {}).get(key, default) or "").rstrip("/")


def _download_uri(app: Sphinx, source: str, pathto) -> str | None:
    """Where Sphinx put a file the page's ``{download}`` role names (``_downloads/<hash>/<name>``)."""
    entry = app.env.dlfiles.get(source)
    return None if entry is None else pathto(f"_downloads/{entry[1]}", 1)


def launch_links(app: Sphinx, pagename: str, pathto) -> list[dict]:
    """The header's buttons of a chapter page: the lesson notebook, and a Launch menu."""
    name = pagename[len(CHAPTER_PREFIX) :]
    lesson = f"lessons/{name}/{name}.ipynb"
    url = _download_uri(app, f"{CHAPTER_PREFIX}downloads/{name}.ipynb", pathto)
    if url is None:  # the page's note links the lesson; without it there is nothing to offer
        return []
    download = {
        "type": "link",
        "url": url,
        "tooltip": "Download the lesson notebook (.ipynb)",
        "icon": "fas fa-download",
        "label": "ekf-download-lesson",
    }
    group = {
        "type": "group",
        "tooltip": "Launch the lesson notebook",
        "icon": "fas fa-rocket",
        "buttons": _launch_menu(app, lesson, download, pathto),
        "label": "ekf-launch-buttons",
    }
    return [download, group]


def _launch_menu(app: Sphinx, lesson: str, download: dict, pathto) -> list[dict]:
    """The Launch menu: the learner's JupyterLab, the course's JupyterHub (when the book names one
    and the repository), the download, and why Binder and Colab are not offered."""
    lab = _context_option(app, "ekf_jupyterlab_url", DEFAULT_JUPYTERLAB_URL)
    menu = [
        {
            "type": "link",
            "url": f"{lab}/lab/tree/{lesson}",
            "text": "JupyterLab on this computer",
            "tooltip": "Open the lesson in your JupyterLab, started with `jupyter lab` in the course folder",
            "icon": "fas fa-laptop-code",
            "label": "ekf-launch-jupyterlab",
        }
    ]
    hub, repo = _context_option(app, "ekf_jupyterhub_url"), _context_option(app, "ekf_repository_url")
    if hub and repo:
        from urllib.parse import quote

        folder = repo.rsplit("/", 1)[-1].removesuffix(".git")
        menu.append(
            {
                "type": "link",
                "url": f"{hub}/hub/user-redirect/git-pull?repo={quote(repo, safe='')}"
                f"&urlpath={quote(f'lab/tree/{folder}/{lesson}', safe='')}",
                "text": "Your JupyterHub",
                "tooltip": "Copy the course to your JupyterHub (nbgitpuller) and open the lesson",
                "icon": "fas fa-server",
                "label": "ekf-launch-jupyterhub",
            }
        )
    return menu + [
        {**download, "text": "Download the lesson notebook", "label": "ekf-launch-download"},
        {
            "type": "link",
            "url": pathto("glossary") + "#running-a-chapter",
            "text": "Why no Binder or Colab?",
            "tooltip": "Where a chapter can run, and why Binder and Colab are not offered",
            "icon": "fas fa-circle-question",
            "label": "ekf-launch-why",
        },
    ]


def add_lesson_buttons(app: Sphinx, pagename, templatename, context, doctree) -> None:
    if not pagename.startswith(CHAPTER_PREFIX) or "header_buttons" not in context:
        return
    context["header_buttons"][:0] = launch_links(app, pagename, context["pathto"])
