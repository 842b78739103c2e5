"""benchmarks/rotation_table.py: pooled held-out sets and the hard-case subset, against hand counts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "rotation_table.py"


def _eval_dir(path: Path, pas: list[float], seconds: float) -> Path:
    path.mkdir(parents=True)
    rows = [{"name": f"everyday/Vase/vase_{i:03d}/fractured_0", "K": 2 + i % 2, "PA": pa, "baseline_PA": 0.5} for i, pa in enumerate(pas)]
    (path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (path / "summary.json").write_text(json.dumps({"time_per_object": seconds}))
    return path


def _table(*args: str) -> tuple[dict[str, str], str]:
    out = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=True).stdout
    return {cells[1].strip(): line for line in out.splitlines() if line.startswith("| ") and (cells := line.split("|"))}, out


def test_pooled_directories_make_one_row_over_all_objects(tmp_path):
    a1 = _eval_dir(tmp_path / "a1", [1.0, 0.5], 2.0)
    a2 = _eval_dir(tmp_path / "a2", [0.0, 0.5, 1.0], 4.0)
    b1 = _eval_dir(tmp_path / "b1", [1.0, 1.0], 1.0)
    b2 = _eval_dir(tmp_path / "b2", [0.5, 0.5, 1.0], 1.0)
    rows, out = _table("A", f"{a1}+{a2}", "B", f"{b1}+{b2}")
    assert "n = 5 fractures of 5 objects" in out  # vase_000 of one set is not vase_000 of the other
    a, b = rows["A"].split("|"), rows["B"].split("|")
    assert a[2].strip().startswith("60.00 ")          # (1 + .5 + 0 + .5 + 1) / 5
    assert b[2].strip().startswith("80.00 ")          # (1 + 1 + .5 + .5 + 1) / 5
    assert a[-3].strip() == "3.2"                      # (2 * 2 + 3 * 4) / 5 seconds per object
    assert b[-2].strip().startswith("+20.00 ")         # paired mean difference


def test_hard_keeps_the_objects_the_first_row_misses(tmp_path):
    a = _eval_dir(tmp_path / "a", [1.0, 0.5, 0.25, 0.9], 1.0)
    b = _eval_dir(tmp_path / "b", [0.0, 1.0, 0.25, 0.9], 1.0)
    rows, out = _table("--hard", "0.95", "Gen", str(a), "Refine", str(b))
    assert "n = 3 fractures of 3 objects scored below 0.95 by the first row" in out
    assert rows["Gen"].split("|")[2].strip().startswith("55.00 ")      # (.5 + .25 + .9) / 3
    assert rows["Refine"].split("|")[2].strip().startswith("71.67 ")   # (1 + .25 + .9) / 3


def test_bottom_keeps_the_share_the_first_row_scores_lowest(tmp_path):
    a = _eval_dir(tmp_path / "a", [1.0, 0.5, 0.25, 0.9, 1.0, 0.75], 1.0)
    b = _eval_dir(tmp_path / "b", [0.0, 1.0, 0.5, 0.9, 1.0, 1.0], 1.0)
    rows, out = _table("--bottom", "0.333", "Gen", str(a), "Refine", str(b))
    assert "n = 2 fractures of 2 objects, the 0.333 the first row scores lowest" in out  # 0.25 and 0.5
    assert rows["Gen"].split("|")[2].strip().startswith("37.50 ")      # (.5 + .25) / 2
    assert rows["Refine"].split("|")[2].strip().startswith("75.00 ")   # (1 + .5) / 2
    assert rows["Refine"].split("|")[-2].strip().startswith("+37.50 ")
