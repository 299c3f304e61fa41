"""nbgrader for the hub's students (this folder is their JUPYTER_CONFIG_PATH; see ekf_course/hub.py)."""

from ekf_course.hub import nbgrader_settings

nbgrader_settings(get_config(), role="student")  # noqa: F821 - injected by nbgrader
