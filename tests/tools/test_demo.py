"""``slope-daemon demo``: the real live service on python-can's virtual bus, fed by the simulator."""

from __future__ import annotations

import io

from slope_daemon.tools.demo import run_demo


def test_demo_runs_the_service_and_prints_lines_and_metrics() -> None:
    out = io.StringIO()
    assert run_demo(rate=4.0, out=out) == 0
    text = out.getvalue()
    lines = text.splitlines()
    live = [line for line in lines if line[:6].strip().replace(".", "").isdigit()]
    assert len(live) >= 5
    assert "CRC errors 0" in text and "lost 0" in text
    assert "RMSE" in text and "valid" in text
