"""Answers that call the reference: which functions each exercise may not use, and what a learner is
told when theirs does.

An exercise asks the learner to write one function of the EKF (H, the update, the wrap...). The
reference package ``ekf_ref`` has every one of them, so ``return ekf_ref.range_bearing_H(x,
landmark)`` would pass any comparison with it. Each check declares, in :data:`RULES`, the functions
its exercise may not call (the one it asks for and its close relatives: for H also
``range_bearing_H_multi`` and ``fd_jacobian``). The learner's function is then called under the
watch of :mod:`autograder.kernel.watch`, where it runs, and an answer that called one of them gets
:func:`refusal` (0 points for the exercise). The notebook's statement of each exercise says what it
may use, in the words :func:`statement` gives (``tests/autograder/test_reference_use.py`` checks
the two agree).

The watch runs in the learner's kernel, so it is a learning aid, not a defence: code that switches
it off (reported), calls the reference from another thread, or carries a copy of the reference's
source is not seen (autograder/SECURITY.md). Copying a right answer is beyond any grader.
"""

from __future__ import annotations

from typing import NamedTuple

from ..kernel.watch import Hit, code_of, public_name, resolve

__all__ = ["RULES", "Hit", "Rule", "refusal", "statement", "switched_off"]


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
        "the motion model",
        ("ekf_ref.unicycle_f", "autograder.checks.model_mistakes._unicycle"),
        f"{_WRAP} and numpy",
    ),
    "check_range_bearing_h": Rule(
        "the measurement model",
        ("ekf_ref.range_bearing_h", "autograder.checks.model_mistakes._bearing"),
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
        "the forward difference",
        ("ekf_ref.fd_jacobian", "autograder.checks.difference_mistakes.difference_quotient"),
        _NUMPY,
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
        "your own `ekf_step` from Exercise 1, `ekf_ref.ekf_step`, `ekf_ref.ekf_predict`, `ekf_ref.ekf_update` "
        "and the models `ekf_ref.unicycle_f`, `ekf_ref.unicycle_F`, `ekf_ref.range_bearing_h`, "
        "`ekf_ref.range_bearing_H`",
    ),
    # chapter 8
    "check_wrap_angle": Rule("the wrap", ("ekf_ref.wrap_angle",), _NUMPY),
    "check_fd_jacobian": Rule(
        "the central difference",
        ("ekf_ref.fd_jacobian", "autograder.checks.difference_mistakes.difference_quotient"),
        _NUMPY,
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
    fn = resolve(dotted)
    return public_name(fn.__module__, code_of(fn).co_qualname)


def switched_off(name: str) -> str:
    return (
        f"{name} switched off the grader's watch on the functions it calls (sys.setprofile): the check "
        "must see which reference functions your code uses; remove the code that changes the profiler."
    )
