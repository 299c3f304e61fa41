"""Plot helpers: ellipse geometry against closed forms, NIS bounds against scipy, input errors."""

import warnings

import numpy as np
import pytest
from colour_vision import CVD, seen_lab
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from scipy import stats

from ekf_display import plotting as pl


@pytest.fixture
def ax():
    fig = Figure()
    yield fig.add_subplot()
    fig.clear()


def _rot(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _rotated_diag(deg=30.0, major=4.0, minor=1.0):
    R = _rot(deg)
    return R @ np.diag([major, minor]) @ R.T


# --- cov_ellipse ------------------------------------------------------------------------------------


def test_ellipse_of_rotated_diag_has_its_axes_and_angle(ax):
    # diag(4, 1) rotated by 30°: semi-axes n·2 and n·1 along (cos 30°, sin 30°) and its normal.
    patch = pl.cov_ellipse(ax, (1.0, -2.0), _rotated_diag(), n_sigma=2.0)
    assert isinstance(patch, Ellipse)
    assert patch.center == pytest.approx((1.0, -2.0))
    assert patch.width == pytest.approx(2 * 2.0 * 2.0)
    assert patch.height == pytest.approx(2 * 2.0 * 1.0)
    assert patch.angle == pytest.approx(30.0)
    assert patch in ax.patches


def test_ellipse_boundary_points_have_mahalanobis_radius_n_sigma(ax):
    cov = _rotated_diag(-65.0, 9.0, 0.25)
    patch = pl.cov_ellipse(ax, (0.0, 0.0), cov, n_sigma=3.0)
    # The patch maps the unit circle onto its boundary; there pᵀ C⁻¹ p must equal n².
    t = np.linspace(0, 2 * np.pi, 37)
    pts = patch.get_patch_transform().transform(np.column_stack([np.cos(t), np.sin(t)]))
    d2 = np.einsum("ni,ij,nj->n", pts, np.linalg.inv(cov), pts)
    assert d2 == pytest.approx(np.full(len(t), 9.0), rel=1e-9)


def test_n_sigma_scales_both_widths_linearly(ax):
    one = pl.cov_ellipse(ax, (0, 0), _rotated_diag(), n_sigma=1.0)
    three = pl.cov_ellipse(ax, (0, 0), _rotated_diag(), n_sigma=3.0)
    assert three.width == pytest.approx(3 * one.width)
    assert three.height == pytest.approx(3 * one.height)
    assert three.angle == pytest.approx(one.angle)


def test_vertical_major_axis_has_angle_90(ax):
    patch = pl.cov_ellipse(ax, (0, 0), np.diag([1.0, 4.0]), n_sigma=1.0)
    assert (patch.width, patch.height) == pytest.approx((4.0, 2.0))
    assert patch.angle == pytest.approx(90.0)


def test_pose_covariance_draws_its_position_block(ax):
    P = np.zeros((3, 3))
    P[:2, :2] = _rotated_diag(30.0)
    P[2, 2] = 100.0  # a huge heading variance must not change the position ellipse
    P[0, 2] = P[2, 0] = 0.5
    patch = pl.cov_ellipse(ax, (2.0, 1.0, 0.3), P, n_sigma=2.0)
    assert patch.center == pytest.approx((2.0, 1.0))
    assert (patch.width, patch.height, patch.angle) == pytest.approx((8.0, 4.0, 30.0))


def test_style_keywords_reach_the_patch(ax):
    patch = pl.cov_ellipse(ax, (0, 0), np.eye(2), linestyle="--", edgecolor="red")
    assert patch.get_linestyle() == "--"
    assert patch.get_edgecolor()[:3] == pytest.approx((1.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "mean, cov, n_sigma, match",
    [
        ((0, 0), [[1.0, 0.5], [0.0, 1.0]], 2.0, "not symmetric"),
        ((0, 0), [[1.0, 0.0], [0.0, -1.0]], 2.0, "positive semi-definite"),
        ((0, 0), np.eye(4), 2.0, r"\(2, 2\) position or \(3, 3\) pose"),
        ((0, 0, 0, 0), np.eye(2), 2.0, "mean"),
        ((0, np.nan), np.eye(2), 2.0, "non-finite"),
        ((0, 0), np.eye(2), 0.0, "n_sigma"),
        ((0, 0), np.eye(2), -1.0, "n_sigma"),
        ((0, 0), np.ones(3), 2.0, "cov"),
    ],
)
def test_cov_ellipse_rejects_bad_input_with_a_named_error(ax, mean, cov, n_sigma, match):
    with pytest.raises(ValueError, match=match):
        pl.cov_ellipse(ax, mean, cov, n_sigma=n_sigma)


# --- plot_trajectory --------------------------------------------------------------------------------


def _path(T=25):
    t = np.linspace(0, np.pi, T)
    return np.column_stack([np.cos(t), np.sin(t), t])


def test_trajectory_draws_an_ellipse_every_nth_step(ax):
    truth = _path()
    covs = np.broadcast_to(np.diag([0.01, 0.02, 0.001]), (25, 3, 3))
    out = pl.plot_trajectory(ax, truth, truth + 0.05, covs, landmarks=[[0, 0], [1, 2]], every=10)
    assert len(out["ellipses"]) == 3  # steps 0, 10, 20
    assert [e.center for e in out["ellipses"]] == [
        pytest.approx(tuple(truth[k, :2] + 0.05)) for k in (0, 10, 20)
    ]
    assert out["truth"].get_xydata() == pytest.approx(truth[:, :2])
    assert out["est"].get_color() == pl.ESTIMATE_COLOR
    assert out["truth"].get_color() == pl.TRUTH_COLOR
    assert out["landmarks"].get_offsets().shape == (2, 2)
    assert ax.get_aspect() == 1.0


def test_trajectory_with_truth_only_has_no_estimate_parts(ax):
    out = pl.plot_trajectory(ax, _path()[:, :2])
    assert out["est"] is None and out["ellipses"] == [] and out["landmarks"] is None


def test_trajectory_rejects_ellipses_without_estimate_and_bad_every(ax):
    with pytest.raises(ValueError, match="need est"):
        pl.plot_trajectory(ax, _path(), covs=np.zeros((25, 3, 3)))
    with pytest.raises(ValueError, match="every"):
        pl.plot_trajectory(ax, _path(), every=0)
    with pytest.raises(ValueError, match="truth"):
        pl.plot_trajectory(ax, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="covs"):
        pl.plot_trajectory(ax, _path(), _path(), covs=np.zeros((24, 3, 3)))


# --- plot_nis ---------------------------------------------------------------------------------------


def _hline_y(line):
    return float(np.unique(line.get_ydata())[0])


def test_nis_bounds_are_the_chi2_interval_of_one_value(ax):
    nis = np.random.default_rng(0).chisquare(2, size=50)
    out = pl.plot_nis(ax, nis, dof=2)
    assert _hline_y(out["low"]) == pytest.approx(stats.chi2.ppf(0.025, 2))
    assert _hline_y(out["high"]) == pytest.approx(stats.chi2.ppf(0.975, 2))
    assert _hline_y(out["expected"]) == 2.0
    assert out["nis"].get_ydata() == pytest.approx(nis)
    assert out["low"].get_linestyle() == "-." and out["high"].get_linestyle() == "-."
    assert ax.get_xlabel() and ax.get_ylabel()


def test_nis_of_runs_is_averaged_ignoring_nan_with_bounds_of_the_average(ax):
    runs = np.array([[1.0, 2.0, np.nan, 4.0], [3.0, np.nan, np.nan, 0.0], [2.0, 5.0, np.nan, 2.0]])
    out = pl.plot_nis(ax, runs, dof=2, confidence=0.9)
    got = out["nis"].get_ydata()
    assert got[[0, 1, 3]] == pytest.approx([2.0, 3.5, 2.0])
    assert np.isnan(got[2])
    # The mean of N chi²(2) values, times N, is chi²(2N).
    assert _hline_y(out["low"]) == pytest.approx(stats.chi2.ppf(0.05, 6) / 3)
    assert _hline_y(out["high"]) == pytest.approx(stats.chi2.ppf(0.95, 6) / 3)


def test_nis_explicit_run_count_sets_the_bounds(ax):
    out = pl.plot_nis(ax, np.ones(10), dof=3, n_runs=50)
    assert _hline_y(out["high"]) == pytest.approx(stats.chi2.ppf(0.975, 150) / 50)


def test_nis_all_nan_step_warns_nothing(ax):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pl.plot_nis(ax, np.full((4, 3), np.nan), dof=2)


@pytest.mark.parametrize(
    "values, dof, match",
    [
        ([1.0, -0.5], 2, "NIS is a squared norm"),
        ([1.0, np.inf], 2, "NIS is a squared norm"),
        (np.ones((2, 2, 2)), 2, "nis_values"),
        ([], 2, "nis_values"),
        ([1.0], 0, "dof"),
        ([1.0], 1.5, "dof"),
    ],
)
def test_nis_rejects_bad_input(ax, values, dof, match):
    with pytest.raises(ValueError, match=match):
        pl.plot_nis(ax, values, dof=dof)


@pytest.mark.parametrize(
    ("confidence", "label"), [(0.95, "95% bounds"), (0.999, "99.9% bounds"), (0.9, "90% bounds")]
)
def test_nis_band_label_shows_the_confidence_unrounded(ax, confidence, label):
    out = pl.plot_nis(ax, np.ones(10), dof=2, confidence=confidence)
    assert out["low"].get_label() == label


# --- colour-blind-safe palette and line styles --------------------------------------------------------


ROLE_COLORS = ("CURVE_COLOR", "TANGENT_COLOR", "ESTIMATE_COLOR", "ERROR_COLOR", "BAD_LINE_COLOR")


@pytest.mark.parametrize("deficiency", [None, *CVD])
def test_role_colours_stay_apart_for_colour_blind_eyes(deficiency):
    """Every pair of role colours differs by ΔE*ab ≥ 15 (plainly visible side by side) as seen with
    each of the three dichromacies; the tab10 colours they replaced come down to 4.6 (orange and
    green, protanopia) and 7.3 (green and red, deuteranopia)."""
    colours = {name: seen_lab(getattr(pl, name), deficiency) for name in ROLE_COLORS}
    close = [
        (a, b, round(float(np.linalg.norm(colours[a] - colours[b])), 1))
        for i, a in enumerate(ROLE_COLORS)
        for b in ROLE_COLORS[i + 1 :]
        if np.linalg.norm(colours[a] - colours[b]) < 15
    ]
    assert not close, f"{deficiency or 'normal vision'}: colours too close: {close}"


def test_the_old_tab10_colours_fail_the_colour_test():
    """The test above can fail: the tab10 estimate/tangent and estimate/error pairs are too close."""
    assert np.linalg.norm(seen_lab("tab:orange", "protanopia") - seen_lab("tab:green", "protanopia")) < 15
    assert np.linalg.norm(seen_lab("tab:green", "deuteranopia") - seen_lab("tab:red", "deuteranopia")) < 15


def test_every_role_has_its_own_line_style_and_colour():
    pairs = list(pl.LINE_STYLES.values())
    assert len(set(pairs)) == len(pairs)
    # Roles that share a style differ in lightness, not only in hue: solid lines are the curve
    # (dark blue), the estimate and the truth, which is also drawn wider.
    solid = [role for role, (_, style) in pl.LINE_STYLES.items() if style == "-"]
    assert sorted(solid) == ["curve", "estimate", "truth"]
    assert pl.TRUTH_WIDTH > pl.ESTIMATE_WIDTH
    assert pl.line_style("error") == {"color": pl.ERROR_COLOR, "linestyle": "-."}
    with pytest.raises(ValueError, match="role"):
        pl.line_style("nope")


def test_nis_plot_lines_differ_by_style_not_only_colour(ax):
    out = pl.plot_nis(ax, np.ones(5), dof=2)
    styles = {k: (line.get_linestyle(), line.get_marker()) for k, line in out.items() if k != "high"}
    assert len(set(styles.values())) == len(styles), styles


def test_trajectory_lines_differ_by_width_and_colour(ax):
    truth = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    out = pl.plot_trajectory(ax, truth, truth + 0.1)
    assert out["truth"].get_linewidth() > out["est"].get_linewidth()
    assert out["truth"].get_color() != out["est"].get_color()
