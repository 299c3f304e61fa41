"""nbgrader as the course runs it: one configuration for ``ekf-course grade`` and for plain nbgrader.

The repository's ``nbgrader_config.py`` calls :func:`configure`, and so does classroom grading, so an
instructor who runs ``nbgrader autograde`` / ``generate_feedback`` directly gets the same protections:

- the guarded executor (:class:`autograder.executor.GuardedExecute`) instead of ``Execute``, with each
  kernel in a bubblewrap sandbox (:mod:`autograder.sandbox`) unless ``sandbox=False`` (for plain nbgrader:
  the environment variable ``EKF_NO_SANDBOX=1``, which logs a warning for every notebook);
- a deleted test cell put back from the source (``OverwriteCells.add_missing_cells``);
- feedback with hidden tests cleared and HTML sanitized;
- :class:`RestoreHiddenTests` before ``OverwriteCells``, so that nbgrader's "checksum has changed"
  warning fires only for a test cell a student actually edited.

Why that warning fired for every test cell: ``generate_assignment`` records each locked cell's source and
checksum in the gradebook *with* its hidden tests, then removes them (``ClearHiddenTests``) for the
release. At autograde ``OverwriteCells`` compares the submitted cell (without hidden tests) with that
checksum: they always differ for a cell that had hidden tests, so nbgrader warned and restored the
source even for an untouched notebook. :class:`RestoreHiddenTests` puts the recorded source back
silently where the submitted cell is exactly what the release handed out, which nbgrader would have
done anyway; an edited cell still differs and is still reported and restored by nbgrader.
"""

from __future__ import annotations

import os

from nbgrader.preprocessors import NbGraderPreprocessor

from .sandbox import NO_SANDBOX_ENV


class RestoreHiddenTests(NbGraderPreprocessor):
    """Give an untouched locked cell back the source the gradebook recorded (hidden tests included)."""

    def preprocess(self, nb, resources):
        from nbgrader.api import Gradebook

        self._notebook = resources["nbgrader"]["notebook"]
        self._assignment = resources["nbgrader"]["assignment"]
        with Gradebook(resources["nbgrader"]["db_url"]) as gb:
            self._gradebook = gb
            return super().preprocess(nb, resources)

    def preprocess_cell(self, cell, resources, index):
        from nbgrader.api import MissingEntry
        from nbgrader.preprocessors import ClearHiddenTests

        meta = cell.metadata.get("nbgrader", {})
        gid = meta.get("grade_id")
        if not gid or not meta.get("locked"):
            return cell, resources
        try:
            source = self._gradebook.find_source_cell(gid, self._notebook, self._assignment)
        except MissingEntry:
            return cell, resources
        if not source.locked or source.cell_type != cell.cell_type or cell.source == source.source:
            return cell, resources
        released = type(cell)(source=source.source, cell_type=source.cell_type, metadata={})
        try:
            ClearHiddenTests(enforce_metadata=False)._remove_hidden_test_region(released)
        except RuntimeError:  # unbalanced markers in the source: leave it to nbgrader
            return cell, resources
        if cell.source == released.source:
            cell.source = source.source
        return cell, resources


def configure(cfg, *, sandbox: bool = True, limits=None, timeout: int | None = None):
    """Set the course's autograde and feedback pipeline on the traitlets config ``cfg``."""
    from nbconvert.preprocessors import CSSHTMLHeaderPreprocessor
    from nbgrader.converters.autograde import Autograde
    from nbgrader.preprocessors import ClearHiddenTests, Execute, GetGrades, OverwriteCells

    from .executor import GuardedExecute

    if timeout is not None:
        cfg.Execute.timeout = timeout
    cfg.Execute.interrupt_on_timeout = True
    cfg.Execute.raise_on_iopub_timeout = False
    cfg.OverwriteCells.add_missing_cells = True
    traits = Autograde.class_traits()
    sanitize = traits["sanitize_preprocessors"].default()
    at = sanitize.index(OverwriteCells)
    cfg.Autograde.sanitize_preprocessors = sanitize[:at] + [RestoreHiddenTests] + sanitize[at:]
    cfg.Autograde.autograde_preprocessors = [
        GuardedExecute if p is Execute else p for p in traits["autograde_preprocessors"].default()
    ]
    cfg.GuardedExecute.sandbox = bool(sandbox)
    if limits is not None:
        cfg.SandboxedKernelManager.memory = str(limits.memory)
        cfg.SandboxedKernelManager.max_procs = limits.procs
        cfg.SandboxedKernelManager.max_file_size = str(limits.file_size)
        cfg.SandboxedKernelManager.cpu_time = limits.cpu_time
        cfg.SandboxedKernelManager.scratch = str(limits.scratch)
    cfg.GenerateFeedback.preprocessors = [GetGrades, ClearHiddenTests, CSSHTMLHeaderPreprocessor]
    cfg.HTMLExporter.sanitize_html = True  # a cell's <script> output must not run in the reader's browser
    return cfg


def sandbox_wanted() -> bool:
    """For plain nbgrader: sandboxed unless ``EKF_NO_SANDBOX=1``."""
    return os.environ.get(NO_SANDBOX_ENV, "").strip() not in ("1", "true", "yes")
