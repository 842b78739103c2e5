"""The whole user path through the CLI: generate data, run a (short) recipe, scramble a held-out
fracture, assemble it with the trained checkpoint, score the result. Marked slow: it trains."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sare.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def test_generate_run_scramble_assemble_score(tmp_path, capsys):
    data, runs = tmp_path / "data", tmp_path / "runs"
    assert main(["data", "generate", "--out", str(data), "--objects", "10", "--pieces", "2-3", "--fractures", "1", "--seed", "0", "--quiet"]) == 0
    overrides = [f"data.root={data}", "data.generate=null", f"run.out={runs}", "train.max_steps=200", "train.checkpoint_every=100",
                 "data.queries=64", "data.allocator.min_per_part=8", "run.threads=1"]
    assert main(["run", str(ROOT / "recipes" / "quickstart.yaml"), *overrides]) == 0
    point = runs / "quickstart" / "default"
    summary = json.loads((point / "summary.json").read_text())
    rows = [json.loads(line) for line in (point / "results.jsonl").read_text().splitlines()]
    assert summary["protocol"] == "garf" and 0 <= summary["overall"]["PA"] <= 1 and len(rows) == summary["overall"]["n"] == 2
    assert all(r["PA"] >= 1 / r["K"] for r in rows), "the anchor is always counted as placed"
    # a rerun finds everything done and changes nothing
    before = (point / "summary.json").stat().st_mtime_ns
    assert main(["run", str(ROOT / "recipes" / "quickstart.yaml"), *overrides]) == 0
    assert (point / "summary.json").stat().st_mtime_ns == before

    val = (data / "data_split" / "everyday.val.txt").read_text().split()[0]
    inst, result = tmp_path / "inst", tmp_path / "result"
    assert main(["data", "scramble", str(data / val / "fractured_0"), "--out", str(inst), "--seed", "3", "--no-rotation"]) == 0
    assert main(["assemble", str(inst), "--checkpoint", str(point / "model.safetensors"), "--out", str(result), "--refine", "--samples", "2"]) == 0
    capsys.readouterr()
    assert main(["score", "--fragments", str(inst), "--pred", str(result / "poses.json"), "--gt", str(inst / "gt_poses.json"), "--json"]) == 0
    scored = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"protocol", "anchor", "K", "PA", "CD", "RMSE_R", "RMSE_T"} <= set(scored)
    assert scored["anchor"] == json.loads((result / "report.json").read_text())["anchor"]
    assert scored["PA"] >= 1 / scored["K"]
