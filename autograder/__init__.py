"""The course's autograder: checks for nbgrader test cells, the learner self-check and classroom
grading. It imports ekf_ref (what is true); ekf_ref never imports it."""
