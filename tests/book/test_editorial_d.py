"""Issue 23, a second read of chapters 1 to 4, 7 and 10: each sentence that still disagreed with
the code or the chapters beside it, held to its fixed form.

As in ``test_editorial_a``–``c``, the claim is recomputed on its own (``ekf_ref`` or a closed form)
and compared with what the notebook says, so that the old sentence fails here.
"""

from __future__ import annotations

import re

import nbformat
import numpy as np

import ekf_ref
from autograder.course_files import REPO

CH10 = "ch10_connections"


def notebook(name: str):
    return nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)


def markdown(name: str, cell_id: str) -> str:
    [cell] = [c for c in notebook(name).cells if c.get("id") == cell_id]
    assert cell.cell_type == "markdown"
    return cell.source


# --- chapter 10 -----------------------------------------------------------------------------------------


def _cheat_sheet_models(text: str) -> tuple[str, str]:
    """The heading row of the cheat sheet's f and the bearing row of its h, as written."""
    models = text[text.index("**The lesson's models**") : text.index("**Health.**")]
    f_row = re.search(r"y \+ v\\sin\\theta \\\\ (.+?) \\end\{bmatrix\}", models).group(1)
    h_row = re.search(r"h &= \\begin\{bmatrix\} r \\\\ (.+?) \\end\{bmatrix\}", models).group(1)
    return f_row.strip(), h_row.strip()


def cheat_sheet_problems(text: str) -> list[str]:
    """The cheat sheet's f and h are the models the lesson runs: both wrap their angle."""
    problems = []
    # the models as the lesson defines and runs them: a heading past π comes back negative, and so
    # does a bearing whose raw difference is below −π (chapter 2's robot facing 170°, landmark at −170°)
    heading = ekf_ref.unicycle_f(np.array([0.0, 0.0, 3.0]), np.array([1.0, 0.5]))[2]
    bearing = ekf_ref.range_bearing_h(
        np.array([0.0, 0.0, np.deg2rad(170.0)]), np.array([-1.0, -np.tan(np.deg2rad(10))])
    )[1]
    assert np.isclose(heading, 3.5 - 2 * np.pi) and np.isclose(np.degrees(bearing), 20.0)
    f_row, h_row = _cheat_sheet_models(text)
    if "wrap" not in f_row:
        problems.append(f"f's heading is written {f_row}, but the lesson's f wraps it")
    if "wrap" not in h_row:
        problems.append(f"h's bearing is written {h_row}, but the lesson's h wraps it")
    return problems


OLD_MODELS = r"""**The lesson's models** (pose):

$$
\begin{aligned}
f &= \begin{bmatrix} x + v\cos\theta \\ y + v\sin\theta \\ \theta + \omega \end{bmatrix}, &
F &= \begin{bmatrix} 1 & 0 & -v\sin\theta \\ 0 & 1 & v\cos\theta \\ 0 & 0 & 1 \end{bmatrix},\\[4pt]
h &= \begin{bmatrix} r \\ \operatorname{atan2}(d_y, d_x) - \theta \end{bmatrix}, &
H &= \begin{bmatrix} -d_x/r & -d_y/r & 0 \\ d_y/r^2 & -d_x/r^2 & -1 \end{bmatrix}.
\end{aligned}
$$

**Health.**"""


def test_the_old_unwrapped_cheat_sheet_is_caught():
    assert cheat_sheet_problems(OLD_MODELS) == [
        "f's heading is written \\theta + \\omega, but the lesson's f wraps it",
        "h's bearing is written \\operatorname{atan2}(d_y, d_x) - \\theta, but the lesson's h wraps it",
    ]


def test_ch10_the_cheat_sheet_models_wrap_their_angles_as_the_lesson_does():
    """Was: "f = [x + v cos θ; y + v sin θ; θ + ω]" and "h = [r; atan2(d_y, d_x) − θ]", against chapters
    2, 4 and 5 (and ``ekf_ref``), whose f and h wrap the heading and the bearing into (−π, π]."""
    text = markdown(CH10, "e388b780")
    assert cheat_sheet_problems(text) == []
    assert r"\operatorname{wrap}" in markdown("ch02_nonlinear_models", "f4b54edb")
