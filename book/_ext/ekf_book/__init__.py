"""The book's own Sphinx extension: a page fetches nothing from the network, reads on a phone,
searches cleanly and passes an accessibility audit. One module per job:

- :mod:`.offline`: serves ``book/_vendor/`` (MathJax, require.js, the widget manager; made by
  ``ekf-course setup``) and stops the build with a clear message if it is missing; switches
  sphinx-thebe off (it points at unpkg.com); strips the Font Awesome stylesheet that matplotlib's
  animations link from a CDN, and names their slider;
- :mod:`.images`: a figure's alt text from its PNG, and a figure's phone layout as a second image
  (the kernels' half is ``ekf_course/figures.py``);
- :mod:`.search`: math is not indexed, and the search page's snippets come from the pages' own text
  (``static/ekf-search.js``);
- :mod:`.accessibility`: myst-nb's "Show solution" toggle with a name that contains its visible
  text (the theme's buttons are redrawn by ``book/_templates/``);
- :mod:`.launch`: the lesson notebook and a Launch menu in a chapter page's header;
- :mod:`.glossary`: the first use of each symbol on a chapter page links to its glossary entry.

It is loaded through ``sphinx.local_extensions`` in ``_config.yml`` (``book/_ext`` is on the path).
"""

from __future__ import annotations

from sphinx.application import Sphinx

from . import accessibility, glossary, images, launch, offline, search

#: Extensions Jupyter Book loads that do not declare whether Sphinx may read pages in parallel
#: (Sphinx then warns, which fails the build, and reads serially). Both are: multitoc-numbering only
#: replaces ``TocTreeCollector.assign_section_numbers``, which Sphinx calls in the main process after
#: merging the pages read; jupyterbook-latex only acts when the builder is LaTeX.
PARALLEL_SAFE_UNDECLARED = ("sphinx_multitoc_numbering", "sphinx_jupyterbook_latex")


def declare_parallel_safe(app: Sphinx, config) -> None:
    for name in PARALLEL_SAFE_UNDECLARED:
        extension = app.extensions.get(name)
        if extension is not None:
            extension.parallel_read_safe = True
            extension.parallel_write_safe = True


def setup(app: Sphinx):
    from myst_nb.sphinx_ import HideCodeCellNode
    from sphinx.search import IndexBuilder

    offline.disable_thebe(app)
    app.connect("config-inited", offline.check_vendor)
    app.connect("config-inited", declare_parallel_safe)
    app.connect("doctree-read", offline.clean_raw_html)
    # Before Sphinx's image collector (priority 500), which records each image's file.
    app.connect("doctree-read", images.describe_figures, priority=400)
    app.connect("doctree-read", search.collect_search_text)
    app.connect("env-purge-doc", search.purge_search_text)
    app.connect("env-merge-info", search.merge_search_text)
    app.connect("html-page-context", search.search_page_scripts)
    # After sphinx-book-theme's own header buttons (priority 501), before the page is written.
    app.connect("html-page-context", launch.add_lesson_buttons, priority=502)
    app.connect("doctree-resolved", glossary.link_glossary)
    app.connect("build-finished", search.write_search_text)
    app.add_js_file("ekf-book.js", loading_method="defer")
    app.add_node(
        HideCodeCellNode, override=True, html=(accessibility.visit_hide_cell, accessibility.depart_hide_cell)
    )
    if not hasattr(IndexBuilder.feed, "__wrapped__"):
        IndexBuilder.feed = search.index_without_math(IndexBuilder.feed)
    return {"version": "2", "env_version": 2, "parallel_read_safe": True, "parallel_write_safe": True}
