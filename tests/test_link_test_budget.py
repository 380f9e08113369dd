"""The link test's verdict and its documented budget agree: at most 1 late reply in 10,000;
a test too short to judge that says so and how long a test must run."""

from __future__ import annotations

from vsd.commissioning.link_test import rsi_verdict

FIGURES = {
    "telegrams": 750, "foreign_datagrams": 0, "refused_connections": 0,
    "configured_cycle_s": 0.004, "cycle_s": 0.004, "bad_telegrams": 0, "late": 1,
    "links_lost": 0, "missed_cycles": 0,
}  # fmt: skip


def test_a_short_test_says_it_cannot_judge_the_budget_and_how_long_one_takes():
    ready, summary, _ = rsi_verdict(FIGURES, "udp", "10.0.0.2", 49152)
    assert ready and summary.endswith("link ready")
    assert "too short to judge the budget of 1 late reply in 10,000" in summary
    assert "--duration 40" in summary  # 10,000 telegrams at 4 ms
    _, at_12ms, _ = rsi_verdict(
        {**FIGURES, "configured_cycle_s": 0.012, "cycle_s": 0.012}, "tcp", "10.0.0.2", 1
    )
    assert "--duration 120" in at_12ms


def test_a_test_long_enough_judges_the_budget():
    figures = {**FIGURES, "telegrams": 20_000, "late": 2}
    ready, summary, _ = rsi_verdict(figures, "udp", "10.0.0.2", 49152)
    assert ready and summary == "robot connected, 4 ms cycle, 2 late in 20000: link ready"
    ready, summary, _ = rsi_verdict({**figures, "late": 3}, "udp", "10.0.0.2", 1)
    assert not ready and "3 of 20000 replies late (the budget is 2)" in summary
