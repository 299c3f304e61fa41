"""Classroom grading, one module per job: :mod:`.collect` (what was handed in), :mod:`.course` (the
course directory), :mod:`.job` (one submission, the bottom of the batch), :mod:`.pool` (the local
processes), :mod:`.cluster` (a Dask cluster), :mod:`.merge` (into the main gradebook), :mod:`.report`
(report.csv, grades, the LMS export) and :mod:`.batch` (``ekf-course grade``: all of it, with a runner)."""
