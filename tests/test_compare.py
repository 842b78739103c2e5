"""SARe-Gen vs SARe-Refine comparison (paper Table 4) on hand-written per-object results."""

from __future__ import annotations

import json

import pytest

from sare.eval.compare import markdown, refine_comparison


def write(path, rows):
    path.write_text("".join(json.dumps({"name": n, "PA": pa, "CD": cd, "RMSE_R": r, "RMSE_T": t}) + "\n" for n, pa, cd, r, t in rows))


def test_hard_cases_are_selected_by_first_pass_pa(tmp_path):
    write(tmp_path / "gen.jsonl", [("a", 1.0, 0.001, 2.0, 0.01), ("b", 0.5, 0.010, 40.0, 0.10), ("c", 0.25, 0.020, 60.0, 0.20)])
    write(tmp_path / "ref.jsonl", [("a", 1.0, 0.001, 2.0, 0.01), ("b", 0.75, 0.006, 30.0, 0.06), ("c", 0.25, 0.030, 70.0, 0.20)])
    out = refine_comparison(tmp_path / "gen.jsonl", tmp_path / "ref.jsonl", threshold=0.95)
    hard = out["first-pass PA < 95%"]
    assert hard["n"] == 2 and hard["improved"] == 1
    assert hard["SARe-Gen"]["PA"] == pytest.approx(0.375) and hard["SARe-Refine"]["PA"] == pytest.approx(0.5)
    assert hard["delta"]["CD"] == pytest.approx(0.003) and hard["delta"]["RMSE_R"] == pytest.approx(0.0)
    assert out["all"]["n"] == 3 and out["all"]["delta"]["PA"] == pytest.approx(0.25 / 3)
    assert "| Δ | +12.50 |" in markdown(out)


def test_mismatched_objects_are_refused(tmp_path):
    write(tmp_path / "gen.jsonl", [("a", 1.0, 0, 0, 0)])
    write(tmp_path / "ref.jsonl", [("b", 1.0, 0, 0, 0)])
    with pytest.raises(ValueError, match="different objects"):
        refine_comparison(tmp_path / "gen.jsonl", tmp_path / "ref.jsonl")
