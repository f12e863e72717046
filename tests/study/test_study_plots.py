"""The paper's figures (railway/plots.py) from synthetic data: layout (axes, lines,
titles, labels), the reference and unstable-run markings, PNG + PDF files."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from railcosim.protocol.errors import InvalidArgument
from railcosim.railway import plots
from railcosim.railway.plots import Curve

T = np.linspace(0.0, 0.7, 141)
SOILS = ("soft", "medium", "hard")
DPI = 40  # small files: the tests check layout and that files are written, not looks
COUPLINGS = ("x-t", "x-x")


def _sine(a: float, f: float = 20.0) -> np.ndarray:
    return a * np.sin(2 * np.pi * f * T)


def _texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def test_fig7_layout_and_markings(tmp_path):
    panels = {}
    for i, soil in enumerate(SOILS):
        for c in COUPLINGS:
            panels[(soil, c)] = [
                Curve("GS 1e-3", T, _sine(1e-3 / (i + 1))),
                Curve("J 1e-3", T, _sine(2e-3 / (i + 1)), unstable=(soil == "soft" and c == "x-t")),
                Curve("GS-1e-4 X-T (ref.)", T, _sine(0.9e-3 / (i + 1)), reference=True),
            ]
    fig = plots.fig7_soil_velocity(panels)
    axes = fig.get_axes()
    assert len(axes) == 6  # rows soils x columns X-T/X-X
    assert [ax.get_title() for ax in axes] == [
        f"{plots.COUPLING_TITLES[c]}, {s} soil" for s in SOILS for c in COUPLINGS
    ]
    for ax in axes:
        assert len(ax.get_lines()) == 3
        ref = ax.get_lines()[2]
        assert ref.get_linestyle() == ":" and ref.get_marker() == "+"
    # y plotted in mm/s (x1e3), x in s unchanged.
    np.testing.assert_allclose(axes[0].get_lines()[0].get_ydata(), 1e3 * _sine(1e-3))
    np.testing.assert_array_equal(axes[0].get_lines()[0].get_xdata(), T)
    assert _texts(axes[0]) == ["GS 1e-3", "J 1e-3" + plots.UNSTABLE_MARK, "GS-1e-4 X-T (ref.)"]
    assert _texts(axes[1])[1] == "J 1e-3"  # stable in X-X: no cross
    assert axes[0].get_ylabel().endswith("(mm/s)") and axes[4].get_xlabel() == "time t (s)"
    for p in plots.save_figure(fig, tmp_path / "fig7", dpi=DPI):
        assert p.stat().st_size > 1000
    assert (tmp_path / "fig7.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "fig7.pdf").read_bytes()[:5] == b"%PDF-"


def test_fig8_xx_panels_carry_both_forces():
    panels = {}
    for soil in SOILS:
        panels[(soil, "x-t")] = [Curve("X-T GS 1e-3", T, _sine(2e4)),
                                 Curve("ref.", T, _sine(1.9e4), reference=True)]
        panels[(soil, "x-x")] = [Curve("vehicle's force", T, _sine(2e4)),
                                 Curve("soil's force", T, _sine(1.5e4)),
                                 Curve("ref.", T, _sine(1.9e4), reference=True)]
    fig = plots.fig8_ballast_force(panels)
    axes = fig.get_axes()
    assert [len(ax.get_lines()) for ax in axes] == [2, 3] * 3
    np.testing.assert_allclose(axes[1].get_lines()[1].get_ydata(), 1e-3 * _sine(1.5e4))  # kN
    assert axes[0].get_ylabel() == "ballast force on soil (kN)"


def test_fig9_two_columns(tmp_path):
    lines = [Curve(f"{s} {h}", T, -1e-3 + _sine(1e-4))
             for s in ("GS", "J") for h in ("1e-4", "1e-3")]
    fig = plots.fig9_vehicle_displacement({"x-t": lines, "x-x": lines[:2]})
    axes = fig.get_axes()
    assert [ax.get_title() for ax in axes] == ["X–T", "X–X"]
    assert [len(ax.get_lines()) for ax in axes] == [4, 2]
    assert axes[0].get_ylabel() == "vehicle displacement q_v (mm)"
    (png,) = plots.save_figure(fig, tmp_path / "sub" / "f9", ("png",), dpi=DPI)
    assert png.exists() and png.stat().st_size > 0  # parents created


def test_ppv_figures_mark_unstable_runs(tmp_path):
    d = np.arange(0.0, 20.0, 1.2)
    ppv = 5e-3 / (1.0 + d)
    fig10 = plots.fig_ppv([
        ("X–T, soft soil", [
            Curve("GS 1e-4", d, ppv), Curve("J 1e-4", d, 1.01 * ppv),
            Curve("GS 1e-3", d, 1.05 * ppv), Curve("J 1e-3", d, 1e3 * ppv, unstable=True),
        ]),
        ("X–T, soft soil (stable runs)", [
            Curve("GS 1e-4", d, ppv, reference=True), Curve("GS 1e-3", d, 1.05 * ppv),
        ]),
    ])
    a, b = fig10.get_axes()
    assert len(a.get_lines()) == 4 and len(b.get_lines()) == 2
    assert _texts(a)[3] == "J 1e-3" + plots.UNSTABLE_MARK
    assert a.get_lines()[3].get_marker() == "x"
    assert a.get_yscale() == "log" and a.get_xlabel() == "distance from the track (m)"
    assert a.get_ylabel() == "PPV (mm/s)"
    np.testing.assert_allclose(a.get_lines()[0].get_ydata(), 1e3 * ppv)
    paths = plots.save_figure(fig10, tmp_path / "fig10", dpi=DPI)
    assert [p.suffix for p in paths] == [".png", ".pdf"] and all(p.stat().st_size for p in paths)


def test_empty_panel_says_no_data():
    fig = plots.fig7_soil_velocity({}, rows=("soft",), cols=("x-t",))
    (ax,) = fig.get_axes()
    assert [t.get_text() for t in ax.texts] == ["no data"]


def test_bad_curve_is_refused():
    with pytest.raises(InvalidArgument, match="x and y must be 1-D of one length"):
        Curve("bad", np.zeros(3), np.zeros(4))


def test_missing_matplotlib_is_a_clear_error(monkeypatch):
    for mod in ("matplotlib.figure", "matplotlib.backends.backend_agg"):
        monkeypatch.setitem(sys.modules, mod, None)  # import raises ImportError
    with pytest.raises(plots.PlotsUnavailableError, match=r"pip install 'railcosim\[plots\]'"):
        plots.fig_ppv([("a", [])])


def _tick_labels(fig, ax):
    fig.canvas.draw()  # the labels are made at draw time
    return [t.get_text() for t in ax.get_yticklabels(which="both") if t.get_text()]


def test_ppv_ticks_are_plain_numbers_not_powers_of_ten():
    d = np.arange(0.0, 20.0, 1.2)
    narrow = plots.fig_ppv([("soft", [Curve("GS 1e-3", d, 0.47 / (1.0 + 0.2 * d))])])
    labels = _tick_labels(narrow, narrow.get_axes()[0])
    assert labels and not any("10^" in t or "times" in t or "$" in t for t in labels), labels
    assert {"100", "200"} <= set(labels)  # 2 and 5 times the decade on a narrow axis
    wide = plots.fig_ppv([("soft", [Curve("GS 1e-3", d, 1.0 * 10.0 ** (-d / 4.0))])])
    labels = _tick_labels(wide, wide.get_axes()[0])
    assert "1000" in labels and "0.1" in labels and not any("$" in t for t in labels), labels


def test_contact_force_figure_shows_every_run_in_kilonewtons():
    t = np.linspace(0.0, 0.24, 241)
    f = 1.05e5 + 5e4 * np.sin(60 * t)
    lost = np.where(np.sin(200 * t) > 0.9, 0.0, f)
    fig = plots.fig_contact_force([Curve("GS 1e-3", t, f), Curve("J 1e-3", t, lost)],
                                  "Wheel/rail contact force, soft soil")
    (ax,) = fig.get_axes()
    assert ax.get_ylabel() == "contact force (kN)" and ax.get_xlabel() == "time t (s)"
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), f * 1e-3)
    assert fig.get_suptitle() == "Wheel/rail contact force, soft soil"


def test_one_results_file_gives_no_repeated_panels_and_says_which_run():
    from types import SimpleNamespace

    from railcosim.railway.figures import FIGURES, build_figures

    t = np.linspace(0.0, 0.24, 241)
    d = np.array([0.0, 1.2, 2.4])

    def results(scheme="gauss-seidel", H=1e-3, coupling="x-t"):
        out = {"upper": {"wheel_displacement": np.zeros((t.size, 1)),
                         "contact_force": np.full((t.size, 1), 1.05e5),
                         "ballast_force": np.zeros((t.size, 3))},
               "lower": {"ground_motion": np.zeros((t.size, 3, 2))}}
        rec = SimpleNamespace(time=t, distance=d)
        return SimpleNamespace(
            kind="cosimulation", scheme=scheme, coupling=coupling, macro_step=H, order=0,
            soil="soft", label=f"GS {H:.0e}", is_reference=False, unstable=False, time=t,
            receivers=rec, mid_index=1, mid_soil_velocity=np.sin(50 * t) * 1e-3,
            vehicle_displacement=np.zeros(t.size), output=lambda role, v: out[role][v],
            has=lambda role, v: v in out[role])

    import railcosim.railway.figures as figures

    ppv = SimpleNamespace(distance=d, ppv_z=np.array([0.47, 0.3, 0.1]))
    orig = figures.ppv_of
    figures.ppv_of = lambda r: ppv
    try:
        one = build_figures([results()])
        two = build_figures([results(), results(scheme="jacobi", H=5e-4)])
        both = build_figures([results(), results(coupling="x-x")])
    finally:
        figures.ppv_of = orig
    assert set(one) == set(FIGURES) - {"fig11_ppv"}
    assert len(one["fig10_ppv"].get_axes()) == 1
    for name, fig in one.items():
        assert "Gauss-Seidel X-T, H = 0.001 s" in fig.get_suptitle(), name
    # Two macro steps of X-T: fig10 (a) all, (b) the finest; fig11 would repeat (a).
    assert len(two["fig10_ppv"].get_axes()) == 2 and "fig11_ppv" not in two
    assert "Gauss-Seidel" not in two["fig7_soil_velocity"].get_suptitle()
    # X-T and X-X: fig11 sets them side by side.
    assert len(both["fig11_ppv"].get_axes()) == 2 and len(both["fig10_ppv"].get_axes()) == 1


def _clipped(fig) -> list[str]:
    """The edges of ``fig`` that what it draws (titles, labels, tick labels, legends)
    reaches beyond: the tight box of every drawn artist against the canvas, in inches."""
    fig.canvas.draw()
    tight = fig.get_tightbbox(fig.canvas.get_renderer())
    w, h = fig.get_size_inches()
    eps = 1.0 / fig.dpi  # one pixel
    return [side for side, out in (("left", tight.x0 < -eps), ("bottom", tight.y0 < -eps),
                                   ("right", tight.x1 > w + eps), ("top", tight.y1 > h + eps))
            if out]


def test_no_label_or_title_is_cut_at_the_figures_edge():
    t = np.linspace(0.0, 0.24, 241)
    d = np.arange(0.0, 20.0, 1.2)
    which = " — Gauss-Seidel X-T, H = 0.001 s, order 2"
    one = {("soft", "x-t"): [Curve("GS 1e-3 X-T", t, 0.4 * np.sin(40 * t))]}
    figs = [
        plots.fig7_soil_velocity(one, rows=["soft"], cols=["x-t"],
                                 title="Soil surface velocity under the mid-track sleeper" + which),
        plots.fig8_ballast_force(one, rows=["soft"], cols=["x-t"],
                                 title="Force of the mid-track sleeper on the soil" + which),
        plots.fig9_vehicle_displacement({"x-t": one[("soft", "x-t")]}, cols=["x-t"],
                                        title="Vehicle vertical displacement, soft soil" + which),
        plots.fig_ppv([("soft soil, X–T", [Curve("GS 1e-3 X-T", d, 0.47 / (1 + d))])],
                      title="Peak particle velocity vs distance, soft soil" + which),
        plots.fig_contact_force([Curve("GS 1e-3", t, 1e5 + 0 * t)],
                                "Wheel/rail contact force, soft soil" + which),
    ]
    for fig in figs:
        assert _clipped(fig) == [], fig.get_suptitle()


def test_the_summary_says_when_contact_was_kept_or_lost():
    from types import SimpleNamespace

    from railcosim.railway.run_report import _contact_loss

    t = np.arange(6) * 1e-3
    flags = np.array([[0.0], [0.0], [1.0], [0.0], [1.0], [1.0]])

    def res(has_flag):
        out = {"loss_of_contact": flags}
        return SimpleNamespace(time=t, has=lambda role, v: has_flag and v in out,
                               output=lambda role, v: out[v])

    assert _contact_loss(res(True), np.ones(6)) == {"contact_lost_steps": 3,
                                                   "contact_lost_from": 2e-3}
    # Without the flag, a zero force at a step's end (row 0, the initial state, is no step).
    cf = np.array([0.0, 1.0, 1.0, 0.0, 1.0, 1.0])
    assert _contact_loss(res(False), cf) == {"contact_lost_steps": 1, "contact_lost_from": 3e-3}
    assert _contact_loss(res(False), np.ones(6)) == {"contact_lost_steps": 0,
                                                    "contact_lost_from": None}
