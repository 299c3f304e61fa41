"""The book page's geometry, named once.

The demos draw their frames for these sizes (:mod:`ekf_display.demos.forms`), the book's figure hook
re-lays out a figure for a phone with them (:mod:`ekf_course.figures`), the book's stylesheet switches
to the phone layout at :data:`NARROW_BREAKPOINT_PX` (``book/_static/custom.css``, checked against this
module by ``tests/book/test_geometry.py``), and the browser tests measure what a reader sees against
them.
"""

#: Smallest text height on screen the book aims at, in CSS pixels (11 px at 360 px wide).
LEGIBLE_PX = 11.0
#: Width of the text column on the narrowest phone the book is made for, a 360 px window (the window
#: less the page's margins; 358 px on a 390 px phone), in CSS pixels.
PHONE_COLUMN_PX = 328
#: Width of the text column where a figure's wide form is shown at its smallest: a 1280 px desktop
#: (688 px) and a window just above the breakpoint (about 690 px).
DESKTOP_COLUMN_PX = 688
#: The smallest phone screen the book is made for (CSS px): a two-panel demo's phone form, its slider
#: and its buttons fit in it at once, under the page's top bar (:data:`PHONE_TOP_BAR_PX`).
PHONE_SCREEN_PX = (360, 740)
#: Height of the book's top bar on a phone, and of a player's controls under its frame (slider,
#: buttons, repetition mode), measured in Chromium at 360 px.
PHONE_TOP_BAR_PX = 48
PLAYER_CONTROLS_PX = 150
#: Up to this window width the page shows a figure's or a demo's phone form (the CSS breakpoint).
NARROW_BREAKPOINT_PX = 720
#: From this window width the theme (pydata-sphinx-theme's ``lg`` breakpoint) shows the left sidebar.
SIDEBAR_BREAKPOINT_PX = 960
