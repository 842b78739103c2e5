"""Bootstrap intervals and the sweep report (synthetic sweeps, no training)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from sare.eval.intervals import bootstrap_ci


def test_bootstrap_interval_matches_the_normal_approximation():
    # 36 objects, 80 % solved: the mean's standard error is sqrt(p(1-p)/n) = 0.0667.
    values = [1.0] * 29 + [0.0] * 7
    low, high = bootstrap_ci(values)
    mean, se = np.mean(values), math.sqrt(np.mean(values) * (1 - np.mean(values)) / len(values))
    assert low < mean < high
    assert abs((high - low) - 2 * 1.96 * se) < 0.04
    assert bootstrap_ci(values) == (low, high)  # seeded


def test_bootstrap_interval_degenerate_inputs():
    assert bootstrap_ci([0.5]) == (0.5, 0.5)
    assert bootstrap_ci([0.3, 0.3, float("nan")]) == (0.3, 0.3)
    assert all(math.isnan(v) for v in bootstrap_ci([]))


# -- sweep report --------------------------------------------------------------------------------
def synthetic_point(sweep_dir, label: str, queries: int, per_object: list[tuple[int, float]], buckets=((2, 20), (21, 50))):
    """A finished point: results.jsonl with (K, PA) per object and the summary the evaluator writes."""
    from sare.eval.metrics import aggregate

    d = sweep_dir / label
    d.mkdir(parents=True)
    (d / "resolved.yaml").write_text(f"recipe:\n  eval: {{queries: {queries}}}\n  run: {{name: t}}\n")
    rows = [{"name": f"obj{i}", "K": k, "protocol": "garf", "PA": pa, "CD": 0.001 * (i + 1), "RMSE_R": 2.0, "RMSE_T": 0.01}
            for i, (k, pa) in enumerate(per_object)]
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    groups = aggregate(rows, buckets)["groups"]
    summary = {"protocol": "garf", "overall": groups["all"], "buckets": {k: v for k, v in groups.items() if k != "all"},
               "time_per_object": 0.5, "parameters": 10}
    (d / "summary.json").write_text(json.dumps(summary))
    return rows


def test_sweep_report_shows_intervals_and_no_repeated_group(tmp_path):
    from sare.report import axis_series, build_report, load_points

    sweep = tmp_path / "sweep"
    rng = np.random.default_rng(0)
    pa = {q: [float(v) for v in rng.choice([0.0, 0.5, 1.0], size=12)] for q in (64, 128)}
    for q in (64, 128):  # every object has K <= 5: "K 2-20" holds exactly the objects of "all"
        synthetic_point(sweep, f"queries={q}", q, [(int(k), v) for k, v in zip(rng.integers(2, 6, 12), pa[q])])
    md, csv_path, plots = build_report(sweep)
    text = md.read_text()
    assert "K 2-20" not in text.split("\n\n")[2]  # no bucket columns: they would repeat "all"
    assert "Every object falls in K 2-20: shown once" in text
    for q in (64, 128):
        low, high = bootstrap_ci(pa[q])
        assert f"| {100 * np.mean(pa[q]):.2f} [{100 * low:.1f}, {100 * high:.1f}] |" in text
    header, *rows = list(csv.reader(csv_path.open()))
    assert "PA_pct_lo" in header and not any("@K2-20" in h for h in header)
    assert len(rows) == 2 and len({tuple(r) for r in rows}) == 2
    keys, points = load_points(sweep)
    xs, series = axis_series(keys, points, "eval.queries", [])
    assert list(series) == ["PA all"] and sorted(xs) == [64, 128]
    assert series["PA all"]["64"].interval == pytest.approx(tuple(100 * v for v in bootstrap_ci(pa[64])))
    assert [p.name for p in plots] == ["pa_vs_eval_queries.png", "pa_by_bucket.png"]


def test_distinct_buckets_keep_their_own_columns_and_intervals(tmp_path):
    from sare.report import bucket_names, load_points, table

    sweep = tmp_path / "sweep"
    objects = [(3, 1.0), (4, 0.5), (3, 1.0), (25, 0.0), (30, 0.5), (22, 0.0)]
    synthetic_point(sweep, "queries=64", 64, objects)
    synthetic_point(sweep, "queries=128", 128, objects[::-1])
    points = load_points(sweep)[1]
    assert bucket_names(points) == ["K 2-20", "K 21-50"]
    md_cols, csv_cols, rows = table(sweep)
    assert "PA (%) [95% CI] [K 21-50]" in md_cols and "PA_pct_hi@K21-50" in csv_cols
    big = rows[0][md_cols.index("PA (%) [95% CI] [K 21-50]")]
    assert big.mean == pytest.approx(100 / 6) and big.interval == pytest.approx(tuple(100 * v for v in bootstrap_ci([0.0, 0.5, 0.0])))


def test_a_summary_without_per_object_rows_shows_the_mean_alone(tmp_path):
    from sare.report import build_report

    synthetic_point(tmp_path / "s", "a", 64, [(3, 1.0), (3, 0.0)])
    (tmp_path / "s" / "a" / "results.jsonl").unlink()
    path = tmp_path / "s" / "a" / "summary.json"
    summary = json.loads(path.read_text())
    for group in [summary["overall"], *summary["buckets"].values()]:
        group.pop("PA_lo", None), group.pop("PA_hi", None)
    path.write_text(json.dumps(summary))
    md, _, _ = build_report(tmp_path / "s")
    assert "| a | 2 | 50.00 |" in md.read_text() and "bootstrap" not in md.read_text()
    summary["overall"].update(PA_lo=0.25, PA_hi=0.75)  # an evaluator that stores the interval itself
    path.write_text(json.dumps(summary))
    md, _, _ = build_report(tmp_path / "s")
    assert "| a | 2 | 50.00 [25.0, 75.0] |" in md.read_text()


def test_metrics_md_does_not_repeat_a_group_holding_the_same_objects():
    from sare.eval.metrics import aggregate
    from sare.eval.tables import markdown_table, repeated_groups

    row = lambda i, k, pa: {"name": f"o{i}", "K": k, "subset": "everyday", "protocol": "garf", "PA": pa,  # noqa: E731
                            "CD": 0.001, "RMSE_R": 1.0, "RMSE_T": 0.01}
    small = aggregate([row(i, 3 + i % 3, i % 2) for i in range(6)])
    assert repeated_groups(small["groups"]) == {"everyday K 2-20": "everyday all", "everyday all": "all", "K 2-20": "all"}
    table = markdown_table(small)
    rows = [line.split(" | ")[0].strip("| ") for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[1:] == ["all"] and "K 2-20 = all" in table  # the header, then one row
    mixed = aggregate([row(i, 3 if i < 4 else 25, i % 2) for i in range(6)])
    assert repeated_groups(mixed["groups"]) == {"everyday all": "all"}
    assert "| K 2-20 | 4 |" in markdown_table(mixed) and "| K 21-50 | 2 |" in markdown_table(mixed)


def test_paired_difference_against_a_baseline_point(tmp_path, capsys):
    """ΔPA pairs the same fractures: the mean of per-fracture differences, with the bootstrap
    interval of that mean (not of the two PAs' separate intervals)."""
    from sare.cli.main import main
    from sare.report import table

    base = [(3, 0.5), (3, 1.0), (4, 0.25), (2, 0.5), (5, 0.6)]
    better = [(3, 1.0), (3, 1.0), (4, 0.5), (2, 0.5), (5, 0.8)]
    synthetic_point(tmp_path, "queries=64", 64, base)
    synthetic_point(tmp_path, "queries=128", 128, better)
    md_cols, csv_cols, rows = table(tmp_path, baseline="queries=64")
    col = md_cols.index("ΔPA vs queries=64 (pp) [95% CI, paired]")
    diffs = [b - a for (_, a), (_, b) in zip(base, better)]  # 0.5, 0, 0.25, 0, 0.2
    by_label = {r[0]: r[col].estimate for r in rows}
    assert by_label["queries=128"].mean == pytest.approx(100 * np.mean(diffs)) == pytest.approx(19.0)
    low, high = bootstrap_ci(diffs)
    assert by_label["queries=128"].interval == pytest.approx((100 * low, 100 * high))
    assert 0 < by_label["queries=128"].interval[0] < 19.0 < by_label["queries=128"].interval[1]  # paired: excludes 0
    assert by_label["queries=64"].mean == 0.0 and by_label["queries=64"].interval == (0.0, 0.0)
    assert {"dPA_pp", "dPA_pp_lo", "dPA_pp_hi"} <= set(csv_cols)
    assert main(["report", str(tmp_path), "--baseline", "queries=64"]) == 0
    text = (tmp_path / "results.md").read_text()
    assert "+19.00 [" in text and "paired difference" in text
    assert "counts toward PA" in text and "below 0.01" in text  # the legend
    with open(tmp_path / "results.csv") as fh:
        row = {r["point"]: r for r in csv.DictReader(fh)}["queries=128"]
    assert float(row["dPA_pp"]) == pytest.approx(19.0)
    capsys.readouterr()
    assert main(["report", str(tmp_path), "--baseline", "queries=32"]) == 2
    assert "no finished point 'queries=32' (points: queries=128, queries=64)" in capsys.readouterr().err
