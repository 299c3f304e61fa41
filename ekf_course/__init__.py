"""Course tooling: the `ekf-course` command (build, release, check, grade)."""
