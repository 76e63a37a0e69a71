"""Issue 23 #6 on the page: the study card's curve draws the mean RMS and the p95 with its interval above a legend
that no longer covers the x title, the table gives the p95's interval, the note says a few runs' p95 is noisy."""

from __future__ import annotations

import pytest

from tests.test_browser import _wait, no_scene, page, server, small_study  # noqa: F401 (the browser module's fixtures)

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]


def test_study_card_draws_the_mean_and_the_p95_interval(page, server, no_scene):  # noqa: F811
    small_study(page, server)
    head = page.locator("#study-table tr").nth(0).locator("th").all_text_contents()
    cells = page.locator("#study-table tr").nth(1).locator("td").all_text_contents()
    assert head[-1] == "p95 90 % interval [mm]" and cells[-1].endswith(" – unbounded")  # 2 runs: no upper bound
    assert "a p95 from a few runs is noisy (its 90 % interval is drawn)" in page.text_content("#study-out")
    _wait(page, "!!window.Plotly && !!document.querySelector('#plot-study svg')")
    names = page.evaluate("document.getElementById('plot-study').data.map((t) => t.name)")
    assert names == ["random: median 3σ", "random: p95 3σ (90 % interval)", "random: mean RMS"]
    assert page.evaluate("document.getElementById('plot-study').layout.legend.y") > 1
    assert page.errors == []  # type: ignore[attr-defined]
