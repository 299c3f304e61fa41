"""The book page's geometry, named once.

The demos draw their frames for these sizes (:mod:`ekf_display.demos.base`), the book's figure hook
re-lays out a figure for a phone with them (:mod:`ekf_course.figures`), the book's stylesheet switches
to the phone layout at :data:`NARROW_BREAKPOINT_PX` (``book/_static/custom.css``, checked against this
module by ``tests/book/test_geometry.py``), and the browser tests measure what a reader sees against
them.
"""

#: Smallest text height on screen the book aims at, in CSS pixels.
LEGIBLE_PX = 9.0
#: Width of the text column on a 390 px phone (the viewport less the page's margins), in CSS pixels.
PHONE_COLUMN_PX = 358
#: Width of the text column on a 1280 px desktop, in CSS pixels.
DESKTOP_COLUMN_PX = 688
#: Up to this window width the page shows a figure's or a demo's phone form (the CSS breakpoint).
NARROW_BREAKPOINT_PX = 720
#: From this window width the theme (pydata-sphinx-theme's ``lg`` breakpoint) shows the left sidebar.
SIDEBAR_BREAKPOINT_PX = 960
