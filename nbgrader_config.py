"""nbgrader configuration of the course. Run nbgrader from the repository root (it reads this file
from the current directory only); `ekf-course release` and `ekf-course grade` do that for you.

Autograde and feedback get the course's protections (autograder/run/pipeline.py): the guarded executor,
each kernel in a bubblewrap sandbox (set EKF_NO_SANDBOX=1 to grade without one: a warning is logged
for every notebook), deleted test cells put back, hidden tests cleared from the feedback, sanitized
HTML. Grade into a course directory outside this clone (see README, Instructor): the course root
here is the repository only for `generate_assignment` (solutions/ -> lessons/)."""

import os

from autograder.run.pipeline import configure, sandbox_wanted

c = get_config()  # noqa: F821 - injected by nbgrader

here = os.path.dirname(os.path.abspath(__file__))
c.CourseDirectory.root = here
c.CourseDirectory.source_directory = "solutions"
c.CourseDirectory.release_directory = "lessons"
c.CourseDirectory.course_id = "ekf-lesson7"

# Grading: a cell that runs longer than this is interrupted and its tests score 0; the rest of
# the notebook still runs.
configure(c, sandbox=sandbox_wanted(), timeout=60)
