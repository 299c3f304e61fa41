"""The reference-use watch: which forbidden reference function, if any, ran while a learner's function
ran. It runs where the learner's code runs (the kernel, or the learner's own Python for a test cell),
so it is a learning aid, not a defence: code that wants to can switch it off or hide from it, and
then only its own exercise's rule goes unapplied (autograder/SECURITY.md).

How a call is recognised. :func:`sys.setprofile` sees every Python function that starts while the
learner's function runs. A function is forbidden if its code comes from the same file and has the
same qualified name as one of the rule's targets (dotted names, ``ekf_ref.filters._update``), so it is
seen however it was reached: ``ekf_ref.kf_update(...)``, ``from ekf_ref import kf_update``, an alias,
or another reference function that calls it (every update of ``ekf_ref`` goes through ``_update``).
A call is the learner's when, going up the stack from it, a frame of the learner's own code (any file
outside ``ekf_ref`` and ``autograder``) comes before one of the functions the check handed over (its
``h``, ``H_jac``...: those may use the reference), or when the function *is* the reference function.

Cost: the profile function runs at every call and return while the learner's function runs, about
1.5× an unwatched call (``bench/bench_reference_use.py``); loops of thousands of calls watch the first
few only (:class:`autograder.kernel.calls.Recorder`'s ``watch``).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from typing import NamedTuple

#: The packages whose frames are "ours": a call made from one of their files is not the learner's
#: (unless the candidate is that function itself, or the learner's code called into them).
_OUR_PACKAGES = ("ekf_ref", "autograder")


def resolve(dotted: str):
    """The function a dotted name points to: the longest importable module prefix, then attributes."""
    parts = dotted.split(".")
    for k in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(f"cannot resolve {dotted!r}")


def code_of(fn):
    while hasattr(fn, "__wrapped__"):  # a decorated function: the code that does the work
        fn = fn.__wrapped__
    return fn.__code__


_TARGETS: dict[tuple, dict] = {}


def targets(forbidden: tuple[str, ...]) -> dict[str, dict[str, str]]:
    """``{file: {qualname: dotted name}}`` of forbidden functions, as the profile function looks
    them up (cached: ``forbidden`` is a tuple of strings)."""
    cached = _TARGETS.get(forbidden)
    if cached is None:
        cached = {}
        for dotted in forbidden:
            code = code_of(resolve(dotted))
            cached.setdefault(code.co_filename, {})[code.co_qualname] = dotted
        _TARGETS[forbidden] = cached
    return cached


def _our_files() -> tuple[str, ...]:
    """Folder prefixes of ekf_ref and autograder, as their code objects spell their files."""
    roots = []
    for package in _OUR_PACKAGES:
        mod = sys.modules.get(package) or importlib.import_module(package)
        roots.append(mod.__file__.rsplit("__init__.py", 1)[0])
    return tuple(roots)


def public_name(module: str, qualname: str) -> str:
    """``ekf_ref.kf_update`` for ``ekf_ref.filters.kf_update`` (the name the lesson uses), else the
    full dotted name."""
    package = module.split(".")[0]
    top = sys.modules.get(package)
    fn = getattr(top, qualname, None) if top is not None and "." not in qualname else None
    code = getattr(fn, "__code__", None)
    if code is not None and getattr(fn, "__module__", None) == module:
        return f"{package}.{qualname}"
    return f"{module}.{qualname}"


class Hit(NamedTuple):
    """A forbidden function that ran: its dotted name, the reference function the learner's code
    called to reach it (the same one, or e.g. ``ekf_ref.ekf_step`` for ``_update``), and whether
    the candidate itself is that function."""

    target: str
    via: str
    is_candidate: bool


class Watch:
    """A context manager that records the first forbidden call made while it is active;
    ``callbacks``: the functions the check hands to the learner's function (they may use the
    reference)."""

    def __init__(self, forbidden: tuple[str, ...], callbacks: Sequence = ()):
        self.hit: Hit | None = None
        self.switched_off = False
        self._targets = targets(tuple(forbidden))
        self._ours = _our_files()
        self._callbacks = {
            id(c): c for c in (getattr(f, "__code__", None) for f in callbacks) if c is not None
        }
        self._boundary = None
        self._saved = None
        self._profile = None

    def __enter__(self) -> Watch:
        self._boundary = sys._getframe(1)  # the frame that calls the candidate
        self._saved = sys.getprofile()
        self._profile = self._profile_function()
        sys.setprofile(self._profile)
        return self

    def __exit__(self, *exc) -> bool:
        if sys.getprofile() is not self._profile:
            self.switched_off = True
        sys.setprofile(self._saved)
        self._boundary = self._saved = self._profile = None
        return False

    def _profile_function(self):
        """The function sys.setprofile calls at every call, return and C call while the learner's code
        runs: a closure over local names, as lean as Python allows (see bench/bench_reference_use.py)."""
        files = self._targets.get
        judge = self._judge

        def profile(frame, event, arg):
            if event == "call":
                names = files(frame.f_code.co_filename)
                if names is not None and frame.f_code.co_qualname in names:
                    judge(frame, names[frame.f_code.co_qualname])

        return profile

    def _judge(self, frame, target: str) -> None:
        """Walk up from a forbidden function's frame: the learner's if a frame of the learner's code
        (or the caller of the candidate) comes before one of the check's callbacks."""
        if self.hit is not None:
            return  # the first one is the one reported
        via = frame
        f = frame
        while f is not None:
            code = f.f_code
            if id(code) in self._callbacks and self._callbacks[id(code)] is code:
                return  # the check's own callback (h, H_jac...) uses the reference: allowed
            if f is self._boundary or not code.co_filename.startswith(self._ours):
                mod = via.f_globals.get("__name__", "?")
                self.hit = Hit(target, public_name(mod, via.f_code.co_qualname), f is self._boundary)
                return
            via = f
            f = f.f_back
