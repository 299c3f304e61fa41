"""The book form of a solution notebook, and the chapters of the book written from them.

Jupyter Book cannot read outside ``book/`` and would show nbgrader's markers as they are, so each
solution notebook is copied into ``book/chapters/`` in its book form first (:func:`prepare`):

- solution cells lose their ``### BEGIN/END SOLUTION`` lines and fold, with their output, behind
  "Show solution" (markdown answers fold into a "Solution" dropdown);
- test cells lose their hidden block entirely (it never reaches the HTML);
- a note under the title links the downloadable lesson notebook (the release) and says how to
  check it;
- a removed cell carries a fingerprint of ``ekf_ref`` and ``autograder``, so the execution cache
  is invalidated when the code a chapter runs changes, not only when the notebook does.

A book form is rewritten only when it changed, so a rebuild with nothing changed re-reads nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

from autograder.course_files import RELEASE, REPO, chapter_notebook, chapters, files_digest, tree_files

SOLUTION_MARKER = re.compile(r"^\s*### (BEGIN|END) SOLUTION\s*$")
HIDDEN_BLOCK = re.compile(
    r"^[ \t]*### BEGIN HIDDEN TESTS.*?^[ \t]*### END HIDDEN TESTS[ \t]*\n?", re.M | re.S
)
MARK_SCHEME = re.compile(
    r"^[ \t]*=== BEGIN MARK SCHEME ===.*?^[ \t]*=== END MARK SCHEME ===[ \t]*\n?", re.M | re.S
)
FINGERPRINT_PACKAGES = ("ekf_ref", "autograder")
#: Files outside those packages that change what a chapter's outputs are: how the book's kernels
#: render figures.
FINGERPRINT_FILES = ("ekf_course/figures.py", "ekf_course/prose.py")
#: Folding prompts of a solution cell (other folded cells keep myst-nb's "Show code cell ...").
SOLUTION_PROMPTS = {"code_prompt_show": "Show solution", "code_prompt_hide": "Hide solution"}


class BuildError(RuntimeError):
    """The book did not build; the message carries the tail of Jupyter Book's log."""


def library_fingerprint(root: Path = REPO) -> str:
    """Digest of every Python file of the packages the chapters import, and of the kernels' figure code."""
    files = [path for pkg in FINGERPRINT_PACKAGES for path in tree_files(root / pkg, "**/*.py")]
    files += [path for name in FINGERPRINT_FILES for path in tree_files(root / name)]
    return files_digest(files, root)


def strip_solution_markers(source: str) -> str:
    return "\n".join(line for line in source.splitlines() if not SOLUTION_MARKER.match(line))


def strip_hidden_tests(source: str) -> str:
    return HIDDEN_BLOCK.sub("", source).rstrip() + "\n"


def fold_markdown_answer(source: str) -> str:
    """A written answer (a markdown solution cell) as a dropdown, without nbgrader's mark scheme."""
    body = MARK_SCHEME.sub("", source).strip()
    fence = "`" * max(4, 1 + max((len(m) for m in re.findall(r"`{3,}", body)), default=0))
    return f"{fence}{{admonition}} Solution\n:class: dropdown solution\n\n{body}\n{fence}"


def book_form(nb, name: str, fingerprint: str):
    """The book version of a solution notebook (a new notebook object)."""
    import nbformat

    nb = nbformat.from_dict(nb)
    for cell in nb.cells:
        meta = cell.metadata.get("nbgrader", {})
        if cell.cell_type == "code" and meta.get("solution"):
            cell.source = strip_solution_markers(cell.source)
            # hide-cell folds the output too: a solution cell that prints would show the answer.
            tags = set(cell.metadata.get("tags", [])) - {"hide-input", "hide-output"}
            cell.metadata["tags"] = sorted(tags | {"hide-cell"})
            cell.metadata["mystnb"] = {**cell.metadata.get("mystnb", {}), **SOLUTION_PROMPTS}
        if cell.cell_type == "markdown" and meta.get("solution"):
            cell.source = fold_markdown_answer(cell.source)
        if cell.cell_type == "code" and meta.get("grade"):
            cell.source = strip_hidden_tests(cell.source).rstrip("\n")
        cell.metadata.pop("nbgrader", None)
    note = nbformat.v4.new_markdown_cell(
        ":::{note}\n"
        f"This chapter is an exercise notebook. {{download}}`Download the lesson notebook <downloads/{name}.ipynb>`, "
        "open it in JupyterLab, fill in the exercise cells and run the test cell under each one; then check "
        f"the whole notebook from a terminal with `ekf-course check {name}.ipynb`. "
        "Here, each solution is folded behind *Show solution*.\n:::"
    )
    stamp = nbformat.v4.new_code_cell(
        f"# library fingerprint {fingerprint}: re-executes the page when the code changes"
    )
    stamp.metadata["tags"] = ["remove-cell"]
    first_md = next((i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"), -1)
    nb.cells.insert(first_md + 1, note)
    nb.cells.insert(first_md + 2, stamp)
    for cell in nb.cells:  # deterministic ids keep the cache key stable between runs
        cell.pop("id", None)
    nb.nbformat_minor = 4
    return nb


#: The table of contents: parts in the order of the lesson, each holding chapter numbers.
PARTS = (
    ("Foundations", range(0, 4)),
    ("The extended Kalman filter", range(4, 7)),
    ("In practice", range(7, 11)),
)


def write_toc(root: Path, names: list[str]) -> Path:
    """Generate ``book/_toc.yml`` from the chapters that exist, so it can never list a missing one."""
    lines = [
        "# Generated by `ekf-course build` from solutions/: do not edit.",
        "format: jb-book",
        "root: intro",
        "parts:",
    ]
    for caption, numbers in PARTS:
        members = [n for n in names if int(n[2:4]) in numbers]
        if members:
            lines += [f'  - caption: "{caption}"', "    chapters:"]
            lines += [f"      - file: chapters/{n}" for n in members]
    if (root / "book" / "glossary.md").is_file():
        lines += ['  - caption: "Reference"', "    chapters:", "      - file: glossary"]
    write_if_changed(root / "book" / "_toc.yml", ("\n".join(lines) + "\n").encode())
    return root / "book" / "_toc.yml"


def write_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` unless the file already holds it: an untouched file keeps its mtime, so Sphinx
    does not re-read the page."""
    if path.is_file() and path.read_bytes() == data:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return True


def prepare(root: Path = REPO, names: list[str] | None = None, log=None) -> list[Path]:
    """Write the book forms, the downloadable lessons and the table of contents (each only if it
    changed; ``log`` hears which did)."""
    import nbformat

    names = names or chapters(root)
    out = root / "book" / "chapters"
    downloads = out / "downloads"
    fingerprint = library_fingerprint(root)
    written = []
    for name in names:
        lesson = chapter_notebook(name, root, RELEASE)
        if not lesson.exists():
            raise BuildError(f"{lesson.relative_to(root)} is missing: run `ekf-course release` first")
        src = nbformat.read(chapter_notebook(name, root), as_version=4)
        target = out / f"{name}.ipynb"
        changed = write_if_changed(
            target, (nbformat.writes(book_form(src, name, fingerprint)) + "\n").encode()
        )
        changed |= write_if_changed(downloads / lesson.name, lesson.read_bytes())
        if changed and log:
            log(f"    changed: {name}")
        written.append(target)
    keep = {f"{n}.ipynb" for n in names}
    for stale in [*out.glob("*.ipynb"), *downloads.glob("*.ipynb")]:
        if stale.name not in keep:
            stale.unlink()
    write_toc(root, names)
    return written
