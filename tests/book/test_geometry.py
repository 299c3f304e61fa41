"""The book's stylesheet uses the page geometry that the figures and demos are drawn for."""

import re
from pathlib import Path

from ekf_display import geometry

CSS = Path(__file__).resolve().parents[2] / "book" / "_static" / "custom.css"
MEDIA = re.compile(r"@media[^{]*\((min|max)-width:\s*(\d+)px\)")


def test_every_media_query_is_a_named_breakpoint():
    queries = MEDIA.findall(CSS.read_text(encoding="utf-8"))
    assert queries, "custom.css has no width media query: the phone layout is gone"
    for kind, px in queries:
        if kind == "max":
            assert int(px) == geometry.NARROW_BREAKPOINT_PX, (
                f"a phone layout below {px} px, not the named one"
            )
        else:
            assert int(px) in (geometry.NARROW_BREAKPOINT_PX + 1, geometry.SIDEBAR_BREAKPOINT_PX), px


def test_the_demos_and_the_figure_hook_read_the_same_numbers():
    from ekf_course import figures
    from ekf_display.demos import forms

    for name in ("LEGIBLE_PX", "PHONE_COLUMN_PX"):
        assert getattr(figures, name) is getattr(geometry, name) is getattr(forms, name)
    assert forms.NARROW_BREAKPOINT_PX == geometry.NARROW_BREAKPOINT_PX
