"""The check CONTRIBUTING.md shows a course author ("Adding a check in about 30 lines") works as it says."""

import re
from pathlib import Path

import numpy as np
import pytest
from check_helpers import diagnosed

from autograder.checks.kit import CHECKS

TEXT = (Path(__file__).resolve().parents[2] / "CONTRIBUTING.md").read_text(encoding="utf-8")
SECTION = TEXT[TEXT.index("### Adding a check in about 30 lines") :]
CODE = re.search(r"```python\n(.*?)```", SECTION, re.S).group(1)


@pytest.fixture(scope="module")
def check_cv_F():
    namespace: dict = {}
    exec(compile(CODE, "CONTRIBUTING.md", "exec"), namespace)
    yield namespace["check_cv_F"]
    CHECKS.pop("check_cv_F", None)


def test_the_example_is_about_30_lines():
    assert len(CODE.strip().splitlines()) <= 40


def test_the_example_passes_a_right_answer_in_double_and_single_precision(check_cv_F, capsys):
    check_cv_F(lambda dt: np.array([[1.0, dt], [0.0, 1.0]]))
    check_cv_F(lambda dt: np.array([[1.0, dt], [0.0, 1.0]], dtype=np.float32))
    assert capsys.readouterr().out.count("✓ cv_F matches") == 2


@pytest.mark.parametrize(
    "answer, fragment",
    [
        (lambda dt: np.array([[1.0, 1.0], [0.0, 1.0]]), "dt is missing"),
        (lambda dt: np.array([[1.0, 0.0], [dt, 1.0]]), "F is transposed"),
        (lambda dt: np.eye(3), "shape (3, 3), expected (2, 2)"),
        (lambda dt: None, "forget `return`"),
    ],
)
def test_the_example_names_each_mistake(check_cv_F, answer, fragment):
    diagnosed(check_cv_F, answer, fragment)
