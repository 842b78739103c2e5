"""Loggers: the csv logger appends (never rewrites per row) and drops an interrupted run's rows
past its checkpoint; TensorBoard event files and an offline W&B run are read back; a training
with several loggers feeds each of them."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import pytest
from sare_loggers.csv_logger import CsvLogger
from test_train import recipe

from sare import stages
from sare.errors import UnknownComponentError
from sare.plugins import load_plugins


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_csv_appends_rows_without_rewriting_the_file(tmp_path):
    logger = CsvLogger(plot=False)
    logger.open(tmp_path, 0, {})
    logger.log(1, {"loss": 0.5, "lr": 1e-3})
    path = tmp_path / "metrics.csv"
    inode, before = path.stat().st_ino, path.read_text()
    logger.log(2, {"loss": 0.25, "lr": 1e-3})
    assert path.stat().st_ino == inode, "an atomic rewrite would replace the file"
    assert path.read_text() == before + "2,0.25,0.001\n"
    assert before == "step,loss,lr\n1,0.5,0.001\n"
    logger.log(2, {"PA": 0.75}, split="val")
    logger.close()
    assert (tmp_path / "val_metrics.csv").read_text() == "step,PA\n2,0.75\n"


def test_csv_resume_drops_rows_past_the_restart_step(tmp_path):
    logger = CsvLogger(plot=False)
    logger.open(tmp_path, 0, {})
    for step in (1, 2, 3, 4):
        logger.log(step, {"loss": 1.0 / step})
    logger.log(4, {"PA": 0.5}, split="val")
    logger.close()
    again = CsvLogger(plot=False)
    again.open(tmp_path, 2, {})  # the checkpoint was at step 2
    again.log(3, {"loss": 0.3})
    again.close()
    assert [(r["step"], r["loss"]) for r in rows(tmp_path / "metrics.csv")] == [("1", "1"), ("2", "0.5"), ("3", "0.3")]
    assert rows(tmp_path / "val_metrics.csv") == []


def test_csv_new_column_extends_the_header(tmp_path):
    logger = CsvLogger(plot=False)
    logger.open(tmp_path, 0, {})
    logger.log(1, {"loss": 0.5})
    logger.log(2, {"loss": 0.25, "contact": 0.1})
    logger.close()
    assert rows(tmp_path / "metrics.csv") == [{"step": "1", "loss": "0.5", "contact": ""}, {"step": "2", "loss": "0.25", "contact": "0.1"}]


def build(node):
    return load_plugins().registry.build("logger", node, key="train.loggers.0")


def test_tensorboard_event_file_is_written_and_readable(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = build("tensorboard")
    logger.open(tmp_path, 0, {})
    for step in (1, 2, 3):
        logger.log(step, {"loss": 1.0 / step})
    logger.log(2, {"PA": 0.5}, split="val")
    logger.log(3, {"PA": 0.6}, split="val")
    logger.close()
    resumed = build("tensorboard")
    resumed.open(tmp_path, 2, {})  # resume from a step-2 checkpoint: step 3 is logged again
    resumed.log(3, {"loss": 0.3})
    resumed.close()
    events = list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    assert len(events) == 2
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert [(e.step, round(e.value, 6)) for e in acc.Scalars("train/loss")] == [(1, 1.0), (2, 0.5), (3, 0.3)]
    assert [(e.step, round(e.value, 6)) for e in acc.Scalars("val/PA")] == [(2, 0.5)]  # step 3's is replayed by the resumed run


def wandb_records(path: Path) -> list:
    """The protobuf records of a ``.wandb`` file (LevelDB log framing: 32 KiB blocks, 7-byte
    record headers crc32c/length/type, records split as FIRST/MIDDLE/LAST; a 7-byte file header)."""
    from wandb.proto import wandb_internal_pb2

    data, block = path.read_bytes(), 32768
    assert data[:4] == b":W&B"
    pos, out, pending = 7, [], b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # block trailer padding
            pos += block - pos % block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        pending += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # FULL, LAST
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            out.append(record)
            pending = b""
    return out


def test_wandb_offline_run_records_every_row(tmp_path):
    pytest.importorskip("wandb")
    logger = build({"name": "wandb", "mode": "offline", "project": "sare-test"})
    logger.open(tmp_path, 0, {"train": {"lr": 1e-3}})
    for step in (1, 2):
        logger.log(step, {"loss": 1.0 / step})
    logger.log(2, {"PA": 0.5}, split="val")
    logger.close()
    (run_file,) = tmp_path.glob("wandb/offline-run-*/run-*.wandb")
    history = [{i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item} for r in wandb_records(run_file) if r.WhichOneof("record_type") == "history"]
    assert [(h["_step"], h.get("train/loss"), h.get("val/PA")) for h in history] == [(1, 1.0, None), (2, 0.5, 0.5)]
    assert run_file.name == f"run-{(tmp_path / 'wandb_run_id').read_text().strip()}.wandb"  # a resume continues this id


def test_training_feeds_several_loggers(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    data = tmp_path / "data"
    rec = recipe(data, "train.loggers=[{name: csv, plot: false}, tensorboard]")
    stages.data_stage(rec, load_plugins().registry)
    stages.train_stage(rec, tmp_path / "train", load_plugins(), progress=False)
    csv_loss = [float(r["loss"]) for r in rows(tmp_path / "train" / "metrics.csv")]
    acc = EventAccumulator(str(tmp_path / "train" / "tensorboard"))
    acc.Reload()
    assert [e.value for e in acc.Scalars("train/loss")] == pytest.approx(csv_loss, rel=1e-5) and len(csv_loss) == 6
    assert not (tmp_path / "train" / "learning_curve.png").exists()


def test_unknown_logger_fails_before_any_work_with_a_close_match(tmp_path):
    from sare.sweep import validate
    from sare.sweep_points import expand

    rec = recipe(tmp_path / "data", "train.loggers=[csv, tensorbord]")
    with pytest.raises(UnknownComponentError, match="unknown logger 'tensorbord' at 'train.loggers.1.name'. Did you mean 'tensorboard'"):
        validate(expand(rec, []), load_plugins().registry)
