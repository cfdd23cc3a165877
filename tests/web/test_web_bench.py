"""The page benchmark runs and its figures are sane (short run; `tactar bench web` for real)."""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(90)]


def test_web_benchmark_reports_the_figures(browser, capsys):
    from tactar.bench import print_result
    from tactar.bench.web import run

    result = run(duration_s=0.6, heap_round_frames=4000, browser=browser)
    r = result.data
    work, up = r["work"], r["uplink"]
    assert work["arrows_drawn"] == 126 and work["loop_errors"] == 0
    assert work["xr_frames"] > 5
    assert 0 < work["apply_in_loop_ms"]["median"] < 5
    assert up["sent_per_frame"] == 1.0
    # the echo lags by a few frames at each end of a 1 s window; 5 s runs give 1.000
    assert 0.6 < up["server_received_per_frame"] <= 1.1
    print_result(result, as_json=True)
    out = capsys.readouterr().out
    assert "per-frame apply" in out and "uplink msgs" in out
