"""The catch-rate measurement of the power analysis (``autograder/checks/POWER.md``), shared by the
slow test ``tests/autograder/test_power.py`` and ``bench/catch_rates.py`` (which also runs it on an
older checkout of the checks, to measure the rates before a change).

Each check is run as a hidden cell runs it, at seeds 0..N−1, on a learner variant of
:mod:`learner_variants`; a seed counts as caught when the check raises CheckFailed.
"""

from __future__ import annotations


def checks(consistency, harness, variants):
    """{check name: (variant names, run(variant, seed))}: each run raises CheckFailed or returns."""
    localizer_runs = getattr(consistency, "localizer_runs", None) or (lambda s: harness.simulate_runs(s))
    step_runs = getattr(consistency, "step_runs", None) or (lambda s: harness.simulate_runs(s))

    def kf(bug, seed):
        consistency.check_kf_consistency(*variants.kf_pair(bug), seed=seed)

    def step(bug, seed):
        consistency.check_ekf_step_consistency(
            variants.served_step(step_runs(seed), bug), seed=seed, show=False
        )

    def localizer(bug, seed):
        fn = variants.served_localizer(localizer_runs(seed), bug)
        consistency.check_localizer_consistency(fn, seed=seed, show=False)

    return {
        "kf": ((None, *variants.KF_BUGS), kf),
        "step": ((None, *variants.STEP_BUGS), step),
        "localizer": (
            (None, *variants.LOCALIZER_ALTERNATIVES, *variants.LOCALIZER_BUGS, *variants.NIS_BUGS),
            localizer,
        ),
    }


def catch_rate(run, bug, seeds, failed) -> tuple[float, int]:
    """Fraction of ``seeds`` at which ``run(bug, seed)`` raised ``failed``; and how many raised
    anything else (a crash of the check)."""
    caught = crashed = 0
    for seed in seeds:
        try:
            run(bug, seed)
        except failed:
            caught += 1
        except Exception:  # noqa: BLE001 - counted and reported
            crashed += 1
    return caught / len(seeds), crashed
