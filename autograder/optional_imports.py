"""Optional imports that cost seconds and that nothing in the course uses, kept out of a process.

jsonschema, which nbformat validates notebooks with, imports ``rfc3987_syntax`` when it is installed
(it checks the "iri" string format), and that module builds a grammar when it is imported: 0.7-3 s
of CPU here, in every process that imports nbformat (``ekf-course check``, ``grade``, ``build``, a
Dask worker's forkserver). No notebook schema uses that format. A module named here and not yet
imported is made unimportable; jsonschema then goes without that one format check, as it does
when the package is not installed.
"""

from __future__ import annotations

import sys

SLOW_OPTIONAL_MODULES = ("rfc3987_syntax",)


def skip_slow_optional_imports() -> None:
    """Make :data:`SLOW_OPTIONAL_MODULES` unimportable in this process (unless already imported)."""
    for name in SLOW_OPTIONAL_MODULES:
        sys.modules.setdefault(name, None)
