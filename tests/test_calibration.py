"""Reliability of a per-fragment confidence (sare/eval/calibration.py) against hand-computed
values, and benchmarks/confidence_calibration.py on a small hand-made results file."""

from __future__ import annotations

import datetime
import importlib.util
import json
import math
from pathlib import Path

import pytest

from sare.eval.calibration import (
    expected_calibration_error,
    free_fragments,
    reliability_bins,
    wilson_interval,
)

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "confidence_calibration.py"


@pytest.mark.parametrize("k, n, expected", [
    (0, 10, (0.0, 0.277533)),       # upper end z² / (n + z²)
    (5, 10, (0.236593, 0.763407)),
    (10, 10, (0.722467, 1.0)),
    (1, 2, (0.094531, 0.905469)),
])
def test_wilson_interval_matches_hand_values(k, n, expected):
    assert wilson_interval(k, n) == pytest.approx(expected, abs=1e-6)


def test_wilson_interval_of_nothing_is_nan_and_of_too_many_successes_an_error():
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="3 successes out of 2"):
        wilson_interval(3, 2)


def test_reliability_bins_put_edges_in_the_upper_bin_and_one_in_the_last():
    bins = reliability_bins([0.0, 0.05, 0.1, 0.15, 0.95, 1.0], [False, False, True, False, True, True])
    assert [b.n for b in bins] == [2, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    first, second, last = bins[0], bins[1], bins[9]
    assert (first.correct, first.mean_confidence, first.share) == (0, pytest.approx(0.025), 0.0)
    assert (second.correct, second.mean_confidence, second.share) == (1, pytest.approx(0.125), 0.5)
    assert (second.share_lo, second.share_hi) == pytest.approx((0.094531, 0.905469), abs=1e-6)
    assert (last.lo, last.hi, last.correct, last.mean_confidence) == (0.9, 1.0, 2, pytest.approx(0.975))
    assert math.isnan(bins[5].share) and math.isnan(bins[5].mean_confidence)
    # ECE = (2 |0 - 0.025| + 2 |0.5 - 0.125| + 2 |1 - 0.975|) / 6
    assert expected_calibration_error(bins) == pytest.approx(0.85 / 6)


@pytest.mark.parametrize("confidence", [[1.2], [-0.1], [math.nan]])
def test_reliability_bins_refuse_a_confidence_outside_zero_one(confidence):
    with pytest.raises(ValueError, match=r"confidences must lie in \[0, 1\]"):
        reliability_bins(confidence, [True])


def test_free_fragments_leave_out_the_anchor_and_score_unplaced_ones_zero():
    rows = [{"anchor": 1, "part_correct": [True, True, False], "registration": {"placed": [1, 2], "confidence": [0.9, 1.0, 0.3]}},
            {"anchor": 0, "part_correct": [True, False], "registration": None}]
    free = free_fragments(rows)
    assert free.confidence.tolist() == [0.0, 0.3, 0.0]
    assert free.correct.tolist() == [True, False, False] and free.placed.tolist() == [False, True, False]


# three fractures; free fragments (confidence, right): (0.8, T) (0.2, F) | (0.35, T) (0.0, F: unplaced) | (0.5, F) (0.2, T)
ROWS = [
    {"name": "a", "anchor": 0, "part_correct": [True, True, False], "registration": {"placed": [0, 1, 2], "confidence": [1.0, 0.8, 0.2]}},
    {"name": "b", "anchor": 1, "part_correct": [True, True, False], "registration": {"placed": [1, 0], "confidence": [0.35, 1.0, 0.0]}},
    {"name": "c", "anchor": 0, "part_correct": [True, False, True], "registration": {"placed": [0, 1, 2], "confidence": [1.0, 0.5, 0.2]}},
]


def load_script():
    spec = importlib.util.spec_from_file_location("confidence_calibration", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_calibration_table_of_a_hand_made_results_file(tmp_path, capsys):
    results = tmp_path / "results.jsonl"
    results.write_text("".join(json.dumps(r) + "\n" for r in ROWS))
    assert load_script().main(["--results", str(results), "--out", str(tmp_path / "out")]) == 0
    table = (tmp_path / "out" / "table.md").read_text()
    assert table == capsys.readouterr().out.split("wrote ")[0]
    assert f"Measured {datetime.date.today().isoformat()} with the code at commit `" in table
    assert "3 fractures, 6 free fragments (the anchor left out), 3 placed right; the registrar placed 5 (3 right)" in table
    assert "AUROC, all free fragments: **0.722**" in table   # (3 + 2 + 1.5) / 9 pairs, the tie at 0.2 counted half
    assert "AUROC, placed fragments only: 0.583" in table    # (2 + 1 + 0.5) / 6
    assert "expected calibration error (10 bins): 0.325" in table  # (0 + 2 * 0.3 + 0.65 + 0.5 + 0.2) / 6
    assert "| [0.2, 0.3) | 2 | 0.200 | 1 | 0.50 | [0.09, 0.91] |" in table
    assert "| [0.9, 1.0] | 0 | – | 0 | – | – |" in table
    assert "| 0.3 | 3 | 2 | 0.67 | [0.21, 0.94] |" in table
    record = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert record["auroc"] == pytest.approx(6.5 / 9) and record["bins"][9]["share"] is None and record["commit"]["hash"]
    assert (tmp_path / "out" / "reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content, expected", [
    (None, "--results {tmp}/results.jsonl: no such file"),
    ('{"name": "a"\n', "{tmp}/results.jsonl:1: not JSON"),
    ('\n{"name": "a", "anchor": 0, "part_correct": [true, false]}\n', "{tmp}/results.jsonl:2: no 'registration' in the row"),
    ("", "no result rows"),
])
def test_bad_results_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, content, expected):
    results = tmp_path / "results.jsonl"
    if content is not None:
        results.write_text(content)
    assert load_script().main(["--results", str(results), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and expected.format(tmp=tmp_path) in err, err
    assert not (tmp_path / "out").exists()


def test_the_evaluators_registration_summary_counts_the_same_fragments():
    from sare.eval.evaluator import registration_summary

    assert registration_summary(ROWS) == {"fragments": 6, "placed_share": pytest.approx(5 / 6), "PA_placed": pytest.approx(3 / 5),
                                          "PA_unplaced": 0.0, "confidence_auroc": pytest.approx(6.5 / 9)}
