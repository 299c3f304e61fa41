"""How a demo's frames become images: the render settings, the figure whose PNGs are
palette-quantized, and the thinning of a static animation to at most :data:`MAX_FRAMES` frames."""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from PIL import Image

STATIC_DPI = 90  # as the live figures: at 72 the axis labels of the book's animations were hard to read
LIVE_DPI = 90
#: A static animation has at most this many frames (each is an embedded PNG).
MAX_FRAMES = 30
#: The static HTML embeds every frame; this ceiling (MB) is far above what the demos need.
EMBED_LIMIT_MB = 20.0

_RENDER_RC = {
    "animation.embed_limit": EMBED_LIMIT_MB,
    "savefig.bbox": "standard",
    "savefig.facecolor": "white",
}


#: Colours kept when a PNG is palette-quantized: line art has few colours, and a palette PNG is
#: about a third of the size of the RGBA one matplotlib writes.
PNG_COLORS = 128


def _compact_png(data: bytes) -> bytes:
    """Re-encode PNG bytes with a palette of :data:`PNG_COLORS` colours."""
    # Maximum coverage keeps small, rare colours (a thin red innovation) that median cut merges away.
    with Image.open(io.BytesIO(data)) as im:
        pal = im.convert("RGB").quantize(colors=PNG_COLORS, method=Image.Quantize.MAXCOVERAGE)
    out = io.BytesIO()
    pal.save(out, format="png", optimize=True)
    return out.getvalue()


class _CompactFigure(Figure):
    """A figure whose PNGs written to a file object are palette-quantized.

    The static animation's writer saves each frame with ``savefig(buffer, format="png")``; this is
    the one place to shrink every embedded frame without touching the writer.
    """

    def savefig(self, fname, *args, **kwargs):
        if kwargs.get("format") != "png" or not hasattr(fname, "write"):
            return super().savefig(fname, *args, **kwargs)
        buf = io.BytesIO()
        super().savefig(buf, *args, **kwargs)
        fname.write(_compact_png(buf.getvalue()))


def _png(fig: Figure, dpi: float) -> bytes:
    """A drawn figure as PNG bytes (the figure is cleared: it is not drawn again)."""
    buf = io.BytesIO()
    with mpl.rc_context(_RENDER_RC):
        fig.savefig(buf, format="png", dpi=dpi)
    fig.clear()
    return buf.getvalue()


def _thin(frames: Sequence, max_frames: int) -> list:
    """At most ``max_frames`` of ``frames``, evenly spaced, always keeping the first and the last."""
    if max_frames < 1:
        raise ValueError(f"max_frames: expected >= 1, got {max_frames}")
    frames = list(frames)
    if len(frames) <= max_frames:
        return frames
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, max_frames)).astype(int))
    return [frames[i] for i in idx]
