"""Validation during training: it reports what the evaluator measures on the same fixed subset,
leaves the training itself unchanged, and picks the best checkpoint by a configurable metric."""

from __future__ import annotations

import math

import pytest
import torch
from safetensors.torch import load_file
from test_train import data_root, read_csv, recipe  # noqa: F401 (data_root is a fixture)

from sare import stages
from sare.errors import ConfigError
from sare.plugins import load_plugins
from sare.train.validation import best_mode, improves

FAST_EVAL = ("eval.sampler={name: euler, steps: 2}", "eval.registrar=null")


def test_validation_reports_what_the_evaluator_measures_on_the_fixed_subset(data_root, tmp_path):  # noqa: F811
    rec = recipe(data_root, *FAST_EVAL, "train.val_every=6", "train.val_objects=1")
    weights = stages.train_stage(rec, tmp_path / "train", load_plugins(), progress=False)
    (row,) = read_csv(tmp_path / "train" / "val_metrics.csv")  # step 6, the final weights
    summary = stages.eval_stage(recipe(data_root, *FAST_EVAL, "data.max_eval_objects=1"), tmp_path / "eval", weights, load_plugins(), progress=False)
    assert row["step"] == "6" and summary["overall"]["n"] == 1  # the tiny set holds out one object
    expected = {**summary["overall"], **summary["structure"]["all"]}
    for key in ("PA", "CD", "RMSE_R", "RMSE_T", "fracture_AUROC", "contact_AP"):
        value = expected[key]
        assert (math.isnan(value) and row[key] == "nan") or float(row[key]) == pytest.approx(value, rel=1e-5, abs=1e-9), key
    heads = stages.build_model(rec.model, load_plugins().registry).heads
    assert float(row["loss"]) == pytest.approx(float(row["flow"]) + sum(h.weight * float(row[name]) for name, h in heads.items()), rel=1e-5)


def test_validation_leaves_training_unchanged(data_root, tmp_path):  # noqa: F811
    plain = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "plain", load_plugins(), progress=False)))
    validated = load_file(str(stages.train_stage(recipe(data_root, *FAST_EVAL, "train.val_every=1", "train.val_objects=2"), tmp_path / "val", load_plugins(), progress=False)))
    assert all(torch.equal(plain[k], validated[k]) for k in plain)
    assert [r["step"] for r in read_csv(tmp_path / "val" / "val_metrics.csv")] == [str(i) for i in range(1, 7)]


def test_bad_best_metric_and_mode_are_one_line(data_root, tmp_path):  # noqa: F811
    with pytest.raises(ConfigError, match=r"^train.best_metric: 'RMSE_RR' is not a validation metric \(PA, CD, RMSE_R, .*\). Did you mean 'RMSE_R'\?$"):
        stages.train_stage(recipe(data_root, *FAST_EVAL, "train.val_every=2", "train.best_metric=RMSE_RR"), tmp_path / "a", load_plugins(), progress=False)
    with pytest.raises(ConfigError, match="train.best_mode: 'maximum' is not one of max, min"):
        stages.train_stage(recipe(data_root, *FAST_EVAL, "train.val_every=2", "train.best_mode=maximum"), tmp_path / "b", load_plugins(), progress=False)


def test_best_direction():
    assert best_mode("PA", None) == "max" and best_mode("CD", None) == "min" and best_mode("flow", None) == "min"
    assert best_mode("contact_AP", "max") == "max"
    assert improves(0.8, 0.7, "max") and not improves(0.8, 0.7, "min") and improves(0.1, None, "min")
    assert not improves(math.nan, None, "max") and not improves(0.7, 0.7, "max")
