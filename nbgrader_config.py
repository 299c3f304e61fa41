"""nbgrader configuration of the course. Run nbgrader from the repository root (it reads this file
from the current directory only); `ekf-course release` and `ekf-course grade` do that for you."""

import os

c = get_config()  # noqa: F821 - injected by nbgrader

here = os.path.dirname(os.path.abspath(__file__))
c.CourseDirectory.root = here
c.CourseDirectory.source_directory = "solutions"
c.CourseDirectory.release_directory = "lessons"
c.CourseDirectory.course_id = "ekf-lesson7"

# Grading: a cell that runs longer than this is interrupted and its tests score 0; the rest of
# the notebook still runs.
c.Execute.timeout = 60
c.Execute.interrupt_on_timeout = True
c.Execute.raise_on_iopub_timeout = False
# A deleted test cell is put back from the source instead of being left for manual grading.
c.OverwriteCells.add_missing_cells = True
