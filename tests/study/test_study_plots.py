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
