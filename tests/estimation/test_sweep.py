"""The reproduction's seed sweep of the held-joint logic (estimation.reproduce.sweep)."""

from __future__ import annotations

from estimation.reproduce.sweep import (
    seed_sweep,
    summarise,
    sweep_section,
)
from server.cli.main import main


def test_sweep_reports_median_and_worst_over_seeds():
    runs = seed_sweep([0, 1, 2], estimators=("kalman",), protocols=("mockup-test2",),
                      scales=(1.0,))
    assert len(runs) == 3 and {r["seed"] for r in runs} == {0, 1, 2}
    rows = summarise(runs)
    assert [r["phase"] for r in rows] == ["1", "2", "3"]
    for row in rows:
        ratios = [r["ratio"][row["phase"]] for r in runs]
        assert row["ratio_worst"] == max(ratios)
        assert min(ratios) <= row["ratio_median"] <= max(ratios)
        # the default never loses to the estimator alone; the proven band holds the truth
        assert row["ratio_worst"] <= 1.05
        assert row["proven_stuck_worst"] >= 0.99
    text = "\n".join(sweep_section({"seed_sweep": rows}))
    assert "| mockup-test2 | x1 | kalman | 1 |" in text
    assert "Worst ratio of any phase of any run" in text


def test_reproduce_refuses_an_empty_sweep(tmp_path, capsys):
    assert main(["reproduce", "-o", str(tmp_path), "--sweep-seeds", "0"]) == 2
    assert "--sweep-seeds must be >= 1" in capsys.readouterr().err
