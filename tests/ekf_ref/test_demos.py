"""Demos: frame functions against closed forms and the lesson's numbers; live and static forms."""

import base64
import logging
import re
import warnings

import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from ekf_display import demos as D

# --- frames: chapters 0 and 3 ------------------------------------------------------------------------


def test_tangent_at_3_is_the_lessons_line():
    # r(x) = √(x² + 9): r(3) = √18 ≈ 4.243, r'(3) = 3/√18 ≈ 0.707.
    fr = D.range_curve_frame(3.0)
    assert fr.tangent == pytest.approx(np.sqrt(18) + 3 / np.sqrt(18) * (fr.x - 3.0))
    assert (fr.r_you, D.range_slope(3.0)) == pytest.approx((4.243, 0.707), abs=5e-4)
    assert fr.r == pytest.approx(np.sqrt(fr.x**2 + 9))


def test_tangent_error_five_metres_out_is_the_lessons_0_76():
    # At x = 8 the line says 4.243 + 0.707·5 = 7.78 while √73 = 8.54.
    fr = D.tangent_frame(3.0)
    assert fr.error_far == pytest.approx(np.sqrt(73) - (np.sqrt(18) + 5 * 3 / np.sqrt(18)))
    # The lesson's 0.76 subtracts the rounded 8.54 − 7.78; unrounded it is 0.766 (the title says 0.77).
    assert fr.error_far == pytest.approx(0.766, abs=5e-4)
    assert fr.error_near == pytest.approx(5.0 - (np.sqrt(18) + 3 / np.sqrt(18)), abs=1e-12)  # r(4) = 5
    assert fr.bar_tangent - fr.bar_curve == pytest.approx(
        np.sqrt(18) + 3 / np.sqrt(18) * (fr.bar_x - 3) - np.sqrt(fr.bar_x**2 + 9)
    )


def test_fixed_line_misreads_more_as_you_walk_away_while_the_tangent_stays_close():
    # The line fixed at x = 0 is the flat r = 3.
    for x in (2.0, 5.0, 9.0):
        fr = D.range_curve_frame(x)
        assert fr.far_error == pytest.approx(np.sqrt(x * x + 9) - 3.0)
        # Within ±1 m the tangent's error is at most the second-order bound max|r''|·1²/2 = 9/(2·27).
        assert fr.tangent_error <= 9 / (2 * 27) + 1e-12
    assert D.range_curve_frame(0.0).far_error == pytest.approx(0.0)


def test_titles_show_computed_numbers():
    fig = Figure()
    ax = fig.add_subplot()
    D.draw_tangent(ax, anchor=3.0)
    err = np.sqrt(73) - (np.sqrt(18) + 5 * 3 / np.sqrt(18))
    assert f"{err:.2f} m at x0 + 5 m" in ax.get_title()
    ax.cla()
    D.draw_range_curve(ax, x_you=4.0)
    assert f"off by {np.sqrt(25) - 3:.2f} m" in ax.get_title()
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_legend() is not None


def test_frames_reject_non_finite_parameters():
    for fn in (D.range_curve_frame, D.tangent_frame, D.unicycle_frame, D.linearization_frame):
        with pytest.raises(ValueError, match="finite"):
            fn(float("nan"))
    with pytest.raises(ValueError, match="prior_std"):
        D.linearization_frame(0.0)


# --- chapter 2 ---------------------------------------------------------------------------------------


def test_unicycle_true_path_is_the_sum_of_turning_steps():
    w, v, n = 0.1, D.UNICYCLE_SPEED, D.UNICYCLE_STEPS
    fr = D.unicycle_frame(w)
    k = np.arange(n)
    expected = np.vstack([[0, 0], np.cumsum(v * np.column_stack([np.cos(k * w), np.sin(k * w)]), axis=0)])
    assert fr.true[:, :2] == pytest.approx(expected)
    assert fr.linear[:, :2] == pytest.approx(np.column_stack([v * np.arange(n + 1), np.zeros(n + 1)]))
    assert fr.gap == pytest.approx(np.linalg.norm(expected - fr.linear[:, :2], axis=1))


def test_unicycle_frozen_line_is_exact_without_turning_and_peels_off_with_it():
    assert D.unicycle_frame(0.0).gap == pytest.approx(np.zeros(D.UNICYCLE_STEPS + 1), abs=1e-12)
    gaps = [D.unicycle_frame(w).gap[-1] for w in (0.02, 0.05, 0.1, 0.2)]
    assert np.all(np.diff(gaps) > 0)
    assert np.all(np.diff(D.unicycle_frame(0.1).gap) >= 0)


# --- chapter 4 ---------------------------------------------------------------------------------------


def test_predict_one_step_is_f_of_the_mean_and_F_P_Ft_plus_Q():
    fr = D.predict_frame(1)
    P0 = fr.P[0]
    v, w = D.PREDICT_CONTROL
    th = np.deg2rad(30.0)
    # The lesson's numbers: from (2, 1) facing 30°, 1 m forward lands at (2.866, 1.5).
    assert fr.x[1][:2] == pytest.approx((2 + np.cos(th), 1 + 0.5))
    assert fr.x[1][:2] == pytest.approx((2.866, 1.5), abs=5e-4)
    assert fr.x[1][2] == pytest.approx(th + w)
    F = np.array([[1, 0, -v * np.sin(th)], [0, 1, v * np.cos(th)], [0, 0, 1]])
    assert F[0, 2] == pytest.approx(-0.5) and F[1, 2] == pytest.approx(0.866, abs=5e-4)
    # Process noise: along-track and cross-track stds turned by the heading.
    a, c, h = D.PREDICT_NOISE_STD
    along, across = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    Q = np.zeros((3, 3))
    Q[:2, :2] = a * a * np.outer(along, along) + c * c * np.outer(across, across)
    Q[2, 2] = h * h
    assert fr.F[0] == pytest.approx(F)
    assert fr.Q[0] == pytest.approx(Q)
    assert fr.P[1] == pytest.approx(F @ P0 @ F.T + Q)


def test_predict_ellipse_grows_every_step():
    fr = D.predict_frame(D.PREDICT_MAX_STEPS)
    dets = np.linalg.det(fr.P[:, :2, :2])
    assert np.all(np.diff(dets) > 0)
    with pytest.raises(ValueError, match="n_steps"):
        D.predict_frame(-1)


# --- chapter 5 ---------------------------------------------------------------------------------------


def test_first_update_matches_the_lesson_and_the_kalman_formulas():
    lm = (5.0, 5.0)
    start, up = D.update_history([(D.UPDATE, lm)])
    assert start.action == D.START and up.action == D.UPDATE
    # Lesson: from (2, 1, 0.3) the landmark at (5, 5) is 5 m away at bearing atan2(4, 3) − 0.3 ≈ 0.627.
    assert up.z_pred == pytest.approx((5.0, np.arctan2(4, 3) - 0.3))
    assert up.z_pred[1] == pytest.approx(0.627, abs=5e-4)
    H = np.array([[-0.6, -0.8, 0.0], [0.16, -0.12, -1.0]])
    P = np.diag(np.square(D.UPDATE_P0_STD))
    R = np.diag(np.square(D.UPDATE_R_STD))
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    assert up.y == pytest.approx(up.z - up.z_pred)
    assert up.S == pytest.approx(S)
    assert up.K == pytest.approx(K)
    assert up.x == pytest.approx(np.array(D.UPDATE_PRIOR) + K @ up.y)
    assert up.P == pytest.approx((np.eye(3) - K @ H) @ P)


def test_update_shrinks_the_ellipse_most_toward_the_landmark():
    for lm in ((5.0, 5.0), (-2.0, 4.0), (6.0, 1.0)):
        _, up = D.update_history([(D.UPDATE, lm)])
        u = np.subtract(lm, up.x_prior[:2])
        u /= np.linalg.norm(u)
        n = np.array([-u[1], u[0]])
        ratio_along = (u @ up.P[:2, :2] @ u) / (u @ up.P_prior[:2, :2] @ u)
        ratio_across = (n @ up.P[:2, :2] @ n) / (n @ up.P_prior[:2, :2] @ n)
        assert ratio_along < 0.5 * ratio_across
        assert D.directional_std(up.P, up.x_prior, lm) == pytest.approx(
            (np.sqrt(u @ up.P[:2, :2] @ u), np.sqrt(n @ up.P[:2, :2] @ n))
        )


def test_predict_while_holding_still_adds_Q_and_keeps_the_mean():
    h = D.update_history([(D.UPDATE, (5.0, 5.0)), (D.PREDICT, None)])
    assert h[2].x == pytest.approx(h[1].x)
    assert h[2].P == pytest.approx(h[1].P + np.diag(np.square(D.UPDATE_Q_STD)))


def test_update_history_replays_identically_and_skips_a_landmark_on_the_robot():
    events = [(D.UPDATE, (5.0, 5.0)), (D.PREDICT, None), (D.UPDATE, (-2.0, 4.0))]
    a, b = D.update_history(events), D.update_history(events)
    assert all(np.array_equal(p.x, q.x) and np.array_equal(p.P, q.P) for p, q in zip(a, b, strict=True))
    skipped = D.update_history([(D.UPDATE, D.UPDATE_TRUTH[:2])])[-1]
    assert skipped.action == D.SKIPPED and np.array_equal(skipped.P, skipped.P_prior)
    with pytest.raises(ValueError, match=r"events\[0\]"):
        D.update_history([("jump", None)])
    with pytest.raises(ValueError, match="landmark"):
        D.update_history([(D.UPDATE, (1.0, np.nan))])


# --- chapters 6 and 10 -------------------------------------------------------------------------------


def test_bad_init_starts_far_off_while_claiming_centimetres():
    good, bad = D.localizer_frame(), D.localizer_frame(bad_init=True)
    err = lambda f, k: np.hypot(*(f.scenario.truth[k, :2] - f.run.x[0, k, :2]))  # noqa: E731
    assert err(good, 0) < 1.0 and err(bad, 0) > 2.0
    assert np.sqrt(bad.scenario.P0[0, 0]) == pytest.approx(0.05)
    # Early sightings of the bad start are wildly surprising: NIS far above its expected 2.
    assert np.nanmean(bad.run.nis[0, :5]) > 20 * np.nanmean(good.run.nis[0, :5])
    with pytest.raises(ValueError, match="q_scale"):
        D.localizer_frame(q_scale=0.0)


def test_linearized_gaussian_is_H_P_Ht_in_closed_form():
    # Mean at the origin, landmark at (3, 0): H = [[-1, 0, 0], [0, -1/3, -1]].
    s, sth = 0.7, D.LIN_HEADING_STD
    fr = D.linearization_frame(s)
    assert fr.lin_mean == pytest.approx((3.0, 0.0))
    assert fr.lin_cov == pytest.approx(np.diag([s * s, s * s / 9 + sth * sth]))


def test_small_prior_agrees_with_monte_carlo_and_large_one_does_not():
    small = D.linearization_frame(0.05)
    assert np.diag(small.mc_cov) == pytest.approx(np.diag(small.lin_cov), rel=0.03)
    assert abs(small.range_bias) < 1e-3
    # Second order: E[r] ≈ r + σ²/(2r) for the sideways spread (Monte Carlo s.e. ≈ 0.004 here).
    assert D.linearization_frame(0.5).range_bias == pytest.approx(0.25 / 6, abs=0.01)
    big = D.linearization_frame(1.5)
    assert big.range_bias > 0.3
    assert big.bearing_spread < 0.9
    biases = [D.linearization_frame(s).range_bias for s in (0.3, 0.6, 0.9, 1.2, 1.5)]
    assert np.all(np.diff(biases) > 0)


# --- the Demo objects --------------------------------------------------------------------------------


def _walk(w):
    yield w
    for c in getattr(w, "children", ()):
        yield from _walk(c)


def _find(w, kind, description=None):
    found = [
        c for c in _walk(w) if isinstance(c, kind) and (description is None or c.description == description)
    ]
    assert found, f"no {kind.__name__} {description or ''} in the live demo"
    return found[0]


def _image(w):
    (out,) = _find(w, widgets.Output).outputs
    return base64.b64decode(out["data"]["image/png"])


@pytest.fixture
def quiet(caplog, capsys):
    """Fail on any warning, log record or stderr output (nbgrader penalizes stderr in a cell)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with caplog.at_level(logging.WARNING):
            yield
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("make", list(D.DEMOS.values()), ids=lambda f: f.__name__)
def test_static_is_a_scrubbable_animation_leaving_no_figure_open(make, quiet):
    plt.close("all")
    demo = make()
    html = demo.static(max_frames=3).data
    forms = 2 if "phone" in demo.forms else 1  # one animation per form the book shows
    assert html.count("<img") == forms and html.count('class="anim-slider"') == forms
    assert html.count("new Array(3)") == forms and html.count("data:image/png;base64") == 3 * forms
    assert re.search(r'value="once"[^>]*\s+checked>', html)  # plays once, then rests on the last frame
    assert plt.get_fignums() == []


def test_static_keeps_every_slider_value_up_to_the_frame_cap(quiet):
    demo = D.tangent_demo()
    assert [f["anchor"] for f in demo.frames] == pytest.approx(np.arange(0.0, 10.01, 0.5))
    assert all(len(make().frames) <= D.MAX_FRAMES for make in D.DEMOS.values())
    html = demo.static().data
    # The book form's frames and the phone form's.
    assert html.count("data:image/png;base64") == len(demo.frames) * len(set(demo.forms) - {"live"})
    # 21 frames of the book form (about 380 kB before the phone form) and 21 smaller ones.
    assert len(html) < 650_000


def test_live_slider_redraws_the_figure(quiet):
    w = D.tangent_demo().live()
    assert isinstance(w, widgets.Widget)
    before = _image(w)
    assert before.startswith(b"\x89PNG")
    _find(w, widgets.FloatSlider).value = 6.0
    assert _image(w) != before


def test_live_predict_buttons_step_and_reset(quiet):
    w = D.predict_demo().live()
    start = _image(w)
    step = _find(w, widgets.Button, "Step (predict)")
    step.click()
    assert _image(w) != start
    assert _find(w, widgets.Label).value.startswith("1 /")
    _find(w, widgets.Button, "Reset").click()
    assert _image(w) == start  # the drawing is a pure function of the presses


def test_live_update_buttons_and_landmark_sliders(quiet):
    w = D.update_demo().live()
    images = [_image(w)]
    _find(w, widgets.Button, "Sense + Update").click()
    images.append(_image(w))
    _find(w, widgets.Button, "Predict").click()
    images.append(_image(w))
    _find(w, widgets.FloatSlider, "landmark x [m]").value = -1.0
    images.append(_image(w))
    assert len(set(images)) == 4


def test_live_localizer_toggle_and_run_slider(quiet):
    w = D.localizer_demo().live()
    full = _image(w)
    _find(w, widgets.IntSlider, "step").value = 10
    early = _image(w)
    _find(w, widgets.ToggleButton, "Bad init").value = True
    assert len({full, early, _image(w)}) == 3
    assert _find(w, widgets.Play).max == D.localizer_frame().scenario.controls.shape[0]


def test_demo_mode_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(D.DEMO_MODE_ENV, raising=False)
    assert D.demo_mode() == D.LIVE
    monkeypatch.setenv(D.DEMO_MODE_ENV, " Static ")
    assert D.demo_mode() == D.STATIC
    monkeypatch.setenv(D.DEMO_MODE_ENV, "live")
    assert D.demo_mode() == D.LIVE
    monkeypatch.setenv(D.DEMO_MODE_ENV, "slideshow")
    with pytest.raises(ValueError, match=D.DEMO_MODE_ENV):
        D.demo_mode()


def _tiny_demo():
    def render(fig, form, v=1.0):
        fig.clear()
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, v], label="line")
        ax.set_ylim(0, 3)

    def controls(show):
        s = widgets.FloatSlider(value=1.0, min=1.0, max=2.0)
        s.observe(lambda change: show(v=change["new"]), names="value")
        show(v=s.value)
        return [s]

    return D.Demo("tiny", render, [{"v": 1.0}, {"v": 2.0}], controls)


def test_display_picks_live_widgets_or_the_static_animation(monkeypatch):
    demo = _tiny_demo()
    monkeypatch.setenv(D.DEMO_MODE_ENV, "live")
    live = demo._repr_mimebundle_()
    assert "application/vnd.jupyter.widget-view+json" in live and "text/html" not in live
    monkeypatch.delenv(D.DEMO_MODE_ENV)
    assert "application/vnd.jupyter.widget-view+json" in demo._repr_mimebundle_()
    monkeypatch.setenv(D.DEMO_MODE_ENV, "static")
    static = demo._repr_mimebundle_()
    assert "application/vnd.jupyter.widget-view+json" not in static
    assert static["text/html"].count("data:image/png;base64") == 2
    assert plt.get_fignums() == []


# --- the book's forms: legible on a phone and a desktop (issue 12) ----------------------------------

#: Where the book shows a frame, measured in Chromium (tests/book/test_screens.py): the text column
#: is 328 px wide on a 360 px phone and 688 px on a 1280 px desktop; text under 11 px is not legible.
PHONE_COLUMN, DESKTOP_COLUMN, LEGIBLE = 328, 688, 11.0
TWO_PANEL_DEMOS = [D.update_demo, D.localizer_demo, D.linearization_error_demo]


def _drawn(demo, form, params):
    """(figure, natural width in px) of one frame drawn as the book draws it (its PNG is the
    figure's size: the frames are saved with ``bbox="standard"``)."""
    fig = demo.figure(dpi=D.STATIC_DPI, form=form, **params)
    return fig, fig.bbox.width


def _columns(demo, form):
    """The columns a form is shown in: a phone form on the phone; a book form on the desktop, and
    on the phone too unless the demo has a phone form."""
    if form == "phone":
        return [PHONE_COLUMN]
    return [DESKTOP_COLUMN] if "phone" in demo.forms else [PHONE_COLUMN, DESKTOP_COLUMN]


@pytest.mark.parametrize("make", list(D.DEMOS.values()), ids=lambda f: f.__name__)
def test_book_frames_are_legible_in_every_column_they_are_shown_in(make, quiet):
    from ekf_course import figures

    demo = make()
    for form in ("book", "phone"):
        if form not in demo.forms:
            continue
        for params in (demo.frames[0], demo.frames[-1]):
            fig, natural = _drawn(demo, form, params)
            text_px = figures.smallest_text_px(fig)  # every visible text, tick labels included
            for column in _columns(demo, form):
                shown = text_px * min(1.0, column / natural)
                assert shown >= LEGIBLE, f"{form} form: {shown:.2f} px text in a {column} px column"


def test_the_live_forms_would_not_be_legible_on_a_phone(quiet):
    """The measure above can fail: the live forms (7–8 pt at 90 dpi, the book's old frames) are
    under 9 px once a phone scales them to its column."""
    from ekf_course import figures

    for make in (D.update_demo, D.localizer_demo, D.tangent_demo):
        demo = make()
        fig, natural = _drawn(demo, "live", demo.frames[0])
        assert figures.smallest_text_px(fig) * PHONE_COLUMN / natural < LEGIBLE


def test_the_live_forms_keep_their_size_and_type():
    """Jupyter shows what it showed before the book forms existed: the same figure sizes (pixels at
    90 dpi of the previous release) and its smallest text still 7 pt (8.75 px) in the two-panel demos."""
    from ekf_course import figures

    sizes = {D.range_curve_demo: (540, 360), D.update_demo: (684, 378), D.localizer_demo: (540, 450)}
    sizes[D.linearization_error_demo] = (765, 360)
    for make, size in sizes.items():
        demo = make()
        png = demo.png(**demo.frames[0])
        assert (int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")) == size
    fig = D.update_demo().figure(**D.update_demo().frames[0])
    assert figures.smallest_text_px(fig) == pytest.approx(7 * 90 / 72)


def _panels(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


@pytest.mark.parametrize("make", TWO_PANEL_DEMOS, ids=lambda f: f.__name__)
def test_two_panel_demos_are_side_by_side_in_the_book_and_stacked_on_a_phone(make, quiet):
    demo = make()
    params = demo.frames[0]
    left, right = (ax.get_position() for ax in _panels(demo.figure(dpi=D.STATIC_DPI, form="book", **params)))
    assert left.x1 < right.x0 and left.y0 < right.y1 and right.y0 < left.y1  # one row
    top, bottom = (ax.get_position() for ax in _panels(demo.figure(dpi=D.STATIC_DPI, form="phone", **params)))
    assert bottom.y1 < top.y0 and top.x0 < bottom.x1 and bottom.x0 < top.x1  # one column
    # The phone form is a phone's width: no wider than the smallest phone's screen (it is scaled to
    # the column; its text is measured scaled, above).
    png = demo.png(dpi=D.STATIC_DPI, form="phone", **params)
    assert int.from_bytes(png[16:20], "big") <= D.forms.PHONE_SCREEN_PX[0]


@pytest.mark.parametrize("make", TWO_PANEL_DEMOS, ids=lambda f: f.__name__)
def test_two_panel_frames_show_the_same_panels_in_both_forms(make, quiet):
    """Stacking moves the panels, not what they say: the same titles in the same order."""
    demo = make()
    for params in (demo.frames[0], demo.frames[-1]):
        titles = {  # the same words (a phone form may wrap them over more lines)
            form: [
                " ".join(ax.get_title().split())
                for ax in _panels(demo.figure(dpi=D.STATIC_DPI, form=form, **params))
            ]
            for form in ("live", "book", "phone")
        }
        assert titles["book"] == titles["phone"] and titles["book"][0]
        if make is not D.localizer_demo:  # live, the localizer shows one start at a time
            assert titles["live"] == titles["book"]


def test_the_localizer_frames_draw_both_starts_with_one_legend(quiet):
    demo = D.localizer_demo()
    for form in ("book", "phone"):
        fig = demo.figure(dpi=D.STATIC_DPI, form=form, **demo.frames[0])
        titles = [ax.get_title() for ax in fig.axes]
        assert titles[0].startswith("Good init") and titles[1].startswith("Bad init")
        assert len(fig.legends) == 1 and not any(ax.get_legend() for ax in fig.axes)
        assert [t.get_text() for t in fig.legends[0].get_texts()][0] == "truth"


def _sticks_out(fig) -> list[str]:
    """What of ``fig`` lies outside it, more than a pixel: a cut-off title, legend or tick label."""
    fig.draw_without_rendering()
    renderer = fig._get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    boxes = [
        (f"panel {i} ({ax.get_title()[:30]!r})", ax.get_tightbbox(renderer)) for i, ax in enumerate(fig.axes)
    ]
    boxes += [("figure legend", legend.get_window_extent(renderer)) for legend in fig.legends]
    return [what for what, bb in boxes if min(bb.x0, bb.y0, W - bb.x1, H - bb.y1) < -1.0]


@pytest.mark.parametrize("make", list(D.DEMOS.values()), ids=lambda f: f.__name__)
def test_nothing_of_a_book_frame_is_cut_off(make, quiet):
    demo = make()
    frames = D.render._thin(demo.frames, D.MAX_FRAMES)
    # Evenly spaced frames and the first two: the localizer's longest titles (NIS in the thousands)
    # come at its first steps.
    picks = frames[:2] + D.render._thin(frames, 4)
    for form in ("book", "phone"):
        if form not in demo.forms:
            continue
        for params in picks:
            out = _sticks_out(demo.figure(dpi=D.STATIC_DPI, form=form, **params))
            assert not out, f"{form} form, frame {params}: cut off: {out}"


def test_a_cut_off_title_is_seen():
    fig = Figure(figsize=(2, 2))
    fig.add_subplot().set_title("a title much too long for a figure two inches wide")
    assert _sticks_out(fig) == ["panel 0 ('a title much too long for a fi')"]


@pytest.mark.parametrize("make", TWO_PANEL_DEMOS, ids=lambda f: f.__name__)
def test_a_two_panel_phone_frame_fits_a_360_by_740_screen_with_its_controls(make, quiet):
    """Issue 23: on a 360 x 740 phone the frame, its slider and its buttons are seen at once, under
    the page's top bar (before: chapters 6, 9 and 10 were 775 to 887 px tall)."""
    demo = make()
    width, height = D.forms.PHONE_SCREEN_PX
    for params in (demo.frames[0], demo.frames[-1]):
        fig, natural = _drawn(demo, "phone", params)
        shown = fig.bbox.height * min(1.0, PHONE_COLUMN / natural)
        total = D.forms.PHONE_TOP_BAR_PX + shown + D.forms.PLAYER_CONTROLS_PX
        assert total <= height, f"{total:.0f} px on a {width} x {height} screen"


@pytest.mark.parametrize("make", list(D.DEMOS.values()), ids=lambda f: f.__name__)
def test_every_graphic_colour_of_a_book_frame_has_3_to_1_contrast(make, quiet):
    """Lines, markers and edges at least 3:1 against the white axes (WCAG 2.1, 1.4.11): no faded
    line (a green at alpha 0.3 was 1.41:1), and no colour of the palette under it."""
    from ekf_display import plotting as pl

    demo = make()
    for form in set(demo.forms) - {"live"}:
        for params in (demo.frames[0], demo.frames[-1]):
            fig = demo.figure(dpi=D.STATIC_DPI, form=form, **params)
            low = [c for c in pl.drawn_colors(fig) if c["kind"] != "fill" and c["contrast"] < 3.0]
            assert not low, f"{form} form: {low}"


def test_a_two_panel_demo_brings_both_forms_and_picks_one_by_the_window_width(quiet):
    html = D.update_demo().static(max_frames=2).data
    wide, _, narrow = html.partition('<div class="ekf-narrow">')
    assert '<div class="ekf-wide">' in wide and wide.count("data:image/png;base64") == 2
    assert narrow.count("data:image/png;base64") == 2
    assert "@media (max-width: 720px)" in html
    assert ".ekf-demo > .ekf-wide { display: none; }" in html.split("@media")[1]
    # The prose says "on the left": the phone form says where the left panel went.
    assert "the left one on top" in narrow
    # A one-panel demo's phone form is the same panel, narrower: nothing is said to be stacked.
    one = D.tangent_demo().static(max_frames=2).data
    assert one.count("data:image/png;base64") == 4 and "the left one on top" not in one
    assert ".ekf-demo .animation img { max-width: 100%; height: auto; }" in one


def test_the_book_uses_the_columns_and_threshold_the_browser_tests_measure():
    from ekf_course import figures

    assert (D.forms.PHONE_COLUMN_PX, D.forms.DESKTOP_COLUMN_PX, D.forms.LEGIBLE_PX) == (
        PHONE_COLUMN,
        DESKTOP_COLUMN,
        LEGIBLE,
    )
    assert (figures.PHONE_COLUMN_PX, figures.LEGIBLE_PX) == (PHONE_COLUMN, LEGIBLE)


# --- the live controls from the keyboard ------------------------------------------------------------


@pytest.mark.parametrize("make", list(D.DEMOS.values()), ids=lambda f: f.__name__)
def test_every_visible_live_control_has_a_name(make, quiet):
    """A button is named by its text and a slider by its description (what a screen reader says,
    what a keyboard user reads before pressing); an icon-only control would be named by nothing."""
    w = make().live()
    controls = [
        c
        for c in _walk(w)
        if isinstance(
            c, (widgets.Button, widgets.ToggleButton, widgets.FloatSlider, widgets.IntSlider, widgets.Play)
        )
    ]
    assert controls
    for c in controls:
        if isinstance(c, widgets.Play):  # icon buttons: hidden, driven by a named Run toggle
            assert c.layout.display == "none"
            continue
        assert c.description.strip(), f"{type(c).__name__} without a description"


@pytest.mark.parametrize("make", [D.unicycle_demo, D.localizer_demo], ids=lambda f: f.__name__)
def test_run_is_a_named_toggle_that_plays_the_step_slider(make, quiet):
    from ipywidgets.widgets.widget import _instances
    from ipywidgets.widgets.widget_link import Link

    w = make().live()
    run = _find(w, widgets.ToggleButton, "Run")
    play, step = _find(w, widgets.Play), _find(w, widgets.IntSlider, "step")
    links = {
        (id(link.source[0]), link.source[1], id(link.target[0]), link.target[1])
        for link in list(_instances.values())
        if isinstance(link, Link)
    }
    # In the browser: the toggle starts and stops the player, the player moves the slider.
    assert (id(run), "value", id(play), "playing") in links
    assert (id(play), "value", id(step), "value") in links
    assert (play.min, play.max, play.value) == (step.min, step.max, step.value)
    before = _image(w)
    step.value = 3  # what the player does, one step at a time
    assert _image(w) != before


def test_the_live_figure_says_what_it_shows(quiet):
    """JupyterLab shows an image/png output without alt text: the live figure is also an HTML
    image whose alt is the demo's title and the frame's titles, with the frame's own numbers."""
    w = D.predict_demo().live()
    _find(w, widgets.Button, "Step (predict)").click()
    (out,) = _find(w, widgets.Output).outputs
    page = out["data"]["text/html"]
    alt = re.fullmatch(r'<img alt="([^"]*)" src="data:image/png;base64,([^"]+)">', page)
    assert alt, page[:200]
    assert alt.group(2) == out["data"]["image/png"]  # the same picture as the PNG beside it
    # The 2σ ellipse after one predict, from the covariance's eigenvalues (not the demo's title code).
    lam = np.linalg.eigvalsh(D.predict_frame(1).P[-1][:2, :2])
    h1, w1 = 2 * D.N_SIGMA * np.sqrt(lam)
    assert alt.group(1).startswith("Figure of the demo “EKF predict”: Predict only, step 1:")
    assert f"{w1:.2f} m × {h1:.2f} m" in alt.group(1)
