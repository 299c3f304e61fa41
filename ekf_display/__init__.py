"""ekf_display: how the course shows the reference EKF.

:mod:`ekf_display.plotting` draws the lesson's figures on a matplotlib ``ax``; :mod:`ekf_display.demos`
holds the interactive demos (ipywidgets live in Jupyter, a scrubbable animation in the book);
:mod:`ekf_display.geometry` names the book page's sizes that the figures are drawn for and that the
book's CSS uses. The numerics are in :mod:`ekf_ref`, which never imports this package.
"""
