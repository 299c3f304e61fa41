"""Answers that call the reference: which functions each exercise may not use, and the watch that
sees a call to one of them while the learner's code runs.

An exercise asks the learner to write one function of the EKF (H, the update, the wrap...). The
reference package ``ekf_ref`` has every one of them, so ``return ekf_ref.range_bearing_H(x,
landmark)`` would pass any comparison with it. Each check therefore declares, in :data:`RULES`, the
functions its exercise may not call (the one it asks for and its close relatives: for H also
``range_bearing_H_multi`` and ``fd_jacobian``), and calls the learner through
``common.call(..., forbid=RULES["check_x"])``, which runs the learner's function under a
:class:`Watch` and answers with :class:`CheckFailed` (0 points for the exercise) if one of them ran.
The notebook's statement of each exercise says what it may use; :data:`RULES` is the same list as
data (``tests/autograder/test_reference_use.py`` checks the two agree).

How a call is recognised. :func:`sys.setprofile` sees every Python function that starts while the
learner's function runs. A function is forbidden if its code comes from the same file and has the
same qualified name as one of the rule's targets, so it is seen however it was reached:
``ekf_ref.kf_update(...)``, ``from ekf_ref import kf_update``, an alias, an ``ekf_ref`` module held
from before :func:`autograder.guard.fresh_checks` re-imported a fresh one (old and fresh function
objects differ, their file and name do not), or another reference function that calls it (a target
``ekf_ref.filters._update`` catches ``kf_update``, ``ekf_update``, ``ekf_step`` and their batched
forms: every update goes through it). A call is the learner's when, going up the stack from it, a
frame of the learner's own code (any file outside ``ekf_ref`` and ``autograder``) comes before one
of the functions the check handed over (its ``h``, ``H_jac``...: the check's own callbacks may use
the reference, e.g. an ``H_jac`` built on ``ekf_ref.range_bearing_H``), or when the candidate *is*
the reference function.

Cost. The profile function runs at every Python call and return (and every C call) while the
learner's function runs, and any profile function puts the interpreter in its slower tracing mode:
a watched call of a learner's ``ekf_step`` costs about 1.5× an unwatched one, a few milliseconds
per check (``bench/bench_reference_use.py``; the numbers are in bench/README.md). Every call of the
per-exercise checks is watched. The Monte Carlo checks call learner code thousands of times; they
may watch some calls only (a function that calls the reference does so on every call): chapter 6's
localizer check watches one call, on a run cut to a few ticks
(:func:`.harness.refuse_reference_localizer`), and none of the runs it judges.

Not covered (see autograder/SECURITY.md): a learner who copies the reference's source text into a
cell (another file name), who calls it from another thread, or who switches the profile function
off and back on around the call (switching it off alone is reported), and a localizer written to
call the reference loop only on runs longer than the watched one.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from typing import NamedTuple

#: The packages whose frames are "ours": a call made from one of their files is not the learner's
#: (unless the candidate is that function itself, or the learner's code called into them).
_OUR_PACKAGES = ("ekf_ref", "autograder")


class Rule(NamedTuple):
    """What one exercise asks for, which reference functions it may not call, and what it may use.

    ``task``: what the learner writes, as the message names it ("the Jacobian H"). ``forbidden``:
    dotted names ``package.module.qualname`` (a public alias such as ``ekf_ref.kf_update`` works
    too). ``allowed``: what the statement allows, in markdown (code in backticks), quoted in the
    message without them. ``shown``: the reference functions the notebook's statement names as
    off limits (default: the public ``ekf_ref`` names among ``forbidden``; the private ones the
    public ones call, and the checker's own twins, are caught without being named).
    """

    task: str
    forbidden: tuple[str, ...]
    allowed: str = ""
    shown: tuple[str, ...] = ()

    def named(self) -> tuple[str, ...]:
        """The functions the statement names as off limits."""
        return self.shown or tuple(
            f for f in self.forbidden if f.startswith("ekf_ref.") and f.count(".") == 1
        )


_UPDATE = "ekf_ref.filters._update"  # every update of ekf_ref (kf, ekf, step, batched) runs it
_GAIN = "ekf_ref.filters._gain"  # ... and every gain
_PREDICT = "ekf_ref.filters._predict_cov"  # every predict (kf, ekf, step, batched) runs it

_NUMPY = "numpy"
_WRAP = "`ekf_ref.wrap_angle`"

#: The rule of each check that calls a learner's function, by the check's name. An exercise whose
#: answer is data (a dict, a number, a matrix) has none: it may compute its answer any way it likes.
#: The notebook states each rule in the exercise's statement, in the words of :func:`statement`.
RULES: dict[str, Rule] = {
    # chapter 0
    "check_range_to": Rule("the distance", ("ekf_ref.range_to",), _NUMPY),
    "check_slope_column": Rule(
        "the change per metre",
        ("autograder.checks.finite_difference.reference_slope_column",),
        "your `range_to`, `ekf_ref.range_to` and numpy",
    ),
    # chapter 1
    "check_kf_predict": Rule(
        "the predict step",
        (_PREDICT, "ekf_ref.filters._ekf_predict"),
        _NUMPY,
        ("ekf_ref.kf_predict", "ekf_ref.ekf_predict"),
    ),
    "check_kf_update": Rule(
        "the update step", (_UPDATE, _GAIN), _NUMPY, ("ekf_ref.kf_update", "ekf_ref.ekf_update")
    ),
    # chapter 2
    "check_unicycle_f": Rule(
        "the motion model", ("ekf_ref.unicycle_f", "autograder.checks.models._unicycle"), f"{_WRAP} and numpy"
    ),
    "check_range_bearing_h": Rule(
        "the measurement model",
        ("ekf_ref.range_bearing_h", "autograder.checks.models._bearing"),
        f"{_WRAP} and numpy",
        ("ekf_ref.range_bearing_h", "ekf_ref.range_bearing_h_multi"),
    ),
    # chapter 3
    "check_tangent": Rule("the tangent", ("autograder.checks.linearization.reference_tangent",), _NUMPY),
    "check_max_step_within": Rule(
        "the search for the reach",
        ("autograder.checks.linearization.reference_max_step",),
        "numpy and `scipy.optimize` (`brentq`)",
    ),
    # chapter 4
    "check_unicycle_F": Rule("the Jacobian F", ("ekf_ref.unicycle_F", "ekf_ref.fd_jacobian"), _NUMPY),
    "check_ekf_predict": Rule(
        "the predict step",
        (_PREDICT, "ekf_ref.filters._ekf_predict"),
        "numpy and the `f` and `F_jac` you are given",
        ("ekf_ref.ekf_predict", "ekf_ref.kf_predict", "ekf_ref.ekf_step"),
    ),
    # chapter 5 (and chapter 9's repaired H, which is checked as chapter 5's)
    "check_range_bearing_H": Rule(
        "the Jacobian H",
        ("ekf_ref.range_bearing_H", "ekf_ref.range_bearing_H_multi", "ekf_ref.fd_jacobian"),
        "`ekf_ref.range_bearing_h` and numpy",
    ),
    "check_forward_jacobian": Rule(
        "the forward difference", ("ekf_ref.fd_jacobian", "autograder.checks.finite_difference._fd"), _NUMPY
    ),
    "check_scalar_update": Rule(
        "the scalar update",
        (_UPDATE, _GAIN, "autograder.checks.update._scalar_reference"),
        f"{_WRAP} and numpy",
        ("ekf_ref.ekf_update", "ekf_ref.kf_update"),
    ),
    "check_ekf_update": Rule(
        "the EKF update",
        (_UPDATE, _GAIN),
        f"{_WRAP}, numpy and the `h` and `H_jac` you are given",
        ("ekf_ref.ekf_update", "ekf_ref.kf_update", "ekf_ref.ekf_step"),
    ),
    # chapter 6
    "check_ekf_step": Rule(
        "the whole step (predict, then update)",
        (_PREDICT, _UPDATE, _GAIN, "ekf_ref.filters._ekf_predict"),
        f"{_WRAP}, numpy and the `f`, `h`, `F_jac` and `H_jac` you are given",
        ("ekf_ref.ekf_step", "ekf_ref.ekf_predict", "ekf_ref.ekf_update"),
    ),
    # chapter 6's localizer: declared here, applied by harness.refuse_reference_localizer (one
    # watched call on a short run before the consistency check's judged runs)
    "check_localizer_consistency": Rule(
        "the localizer loop",
        ("ekf_ref.run_localizer",),
        "`ekf_ref.ekf_predict`, `ekf_ref.ekf_update` and the models `ekf_ref.unicycle_f`, `ekf_ref.unicycle_F`, "
        "`ekf_ref.range_bearing_h`, `ekf_ref.range_bearing_H`",
    ),
    # chapter 8
    "check_wrap_angle": Rule("the wrap", ("ekf_ref.wrap_angle",), _NUMPY),
    "check_fd_jacobian": Rule(
        "the central difference", ("ekf_ref.fd_jacobian", "autograder.checks.finite_difference._fd"), _NUMPY
    ),
    # chapter 9
    "check_nis": Rule(
        "the NIS", ("ekf_ref.consistency._quadratic_form",), _NUMPY, ("ekf_ref.nis", "ekf_ref.nees")
    ),
    "check_chi2_bounds": Rule("the band", ("ekf_ref.chi2_bounds",), "`scipy.stats.chi2`"),
    "check_wrapped_residual": Rule(
        "the wrapped residual", ("ekf_ref.range_bearing_residual",), f"{_WRAP} and numpy"
    ),
    # chapter 10
    "check_kalman_gain": Rule("the gain", (_GAIN,), _NUMPY, ("ekf_ref.kf_update", "ekf_ref.ekf_update")),
}


def statement(rule: Rule) -> str:
    """The sentence an exercise's statement says its rule with (markdown)."""
    text = f"*Reference functions:* you may use {rule.allowed}"
    named = rule.named()
    if named:
        listed = (
            ", ".join(f"`{n}`" for n in named[:-1]) + (" or " if len(named) > 1 else "") + f"`{named[-1]}`"
        )
        text += f"; an answer that calls {listed} gets no points for this exercise"
    return text + "."


# --- resolving a rule's targets ------------------------------------------------------------------------


def _resolve(dotted: str):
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


def _code(fn):
    while hasattr(fn, "__wrapped__"):  # a decorated function: the code that does the work
        fn = fn.__wrapped__
    return fn.__code__


def targets(rule: Rule) -> dict[str, dict[str, str]]:
    """``{file: {qualname: dotted name}}`` of a rule's forbidden functions, as the profile function
    looks them up (cached per rule: a rule is a tuple of strings)."""
    cached = _TARGETS.get(rule)
    if cached is None:
        cached = {}
        for dotted in rule.forbidden:
            code = _code(_resolve(dotted))
            cached.setdefault(code.co_filename, {})[code.co_qualname] = dotted
        _TARGETS[rule] = cached
    return cached


_TARGETS: dict[Rule, dict] = {}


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


# --- the watch -----------------------------------------------------------------------------------------


class Hit(NamedTuple):
    """A forbidden function that ran: its dotted name, the reference function the learner's code
    called to reach it (the same one, or e.g. ``ekf_ref.ekf_step`` for ``_update``), and whether
    the candidate itself is that function."""

    target: str
    via: str
    is_candidate: bool


class Watch:
    """A context manager that records the first forbidden call (see the module's docstring) made
    while it is active; ``callbacks``: the functions the check hands to the learner's function."""

    def __init__(self, rule: Rule, callbacks: Sequence = ()):
        self.rule = rule
        self.hit: Hit | None = None
        self.switched_off = False
        self._targets = targets(rule)
        self._ours = _our_files()
        self._callbacks = {
            id(c): c for c in (getattr(f, "__code__", None) for f in callbacks) if c is not None
        }
        self._boundary = None
        self._saved = None
        self._profile = None

    def __enter__(self) -> Watch:
        self._boundary = sys._getframe(1)  # the frame that calls the candidate (common.call)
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


def refusal(name: str, rule: Rule, hit: Hit) -> str:
    """The message for an answer that called a forbidden function (the course's message shape: the
    diagnosis is the whole message)."""
    target = _display(hit.target)
    used = f"{name} is {hit.via} itself" if hit.is_candidate else f"{name} calls {hit.via}"
    if hit.via != target and not target.rsplit(".", 1)[-1].startswith("_"):  # a private helper: no news
        used += f", which runs {target}"
    allowed = f" You may use {rule.allowed.replace('`', '')}." if rule.allowed else ""
    return (
        f"{used}: this exercise asks you to write {rule.task} yourself, and an answer that calls the "
        f"reference gets no points.{allowed}"
    )


def _display(dotted: str) -> str:
    fn = _resolve(dotted)
    return public_name(fn.__module__, _code(fn).co_qualname)


def problem(name: str, watch: Watch) -> str | None:
    """What to tell the learner after ``watch`` ended: a forbidden call, a switched-off watch, or None."""
    if watch.hit is not None:
        return refusal(name, watch.rule, watch.hit)
    if watch.switched_off:
        return switched_off(name)
    return None


def switched_off(name: str) -> str:
    return (
        f"{name} switched off the grader's watch on the functions it calls (sys.setprofile): the check "
        "must see which reference functions your code uses; remove the code that changes the profiler."
    )
