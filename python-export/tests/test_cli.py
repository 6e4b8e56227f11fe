"""`python -m sd360_torch` end to end on a tiny run: train, export, eval."""

import json

import pytest

from sd360_torch.__main__ import _dataclass_from_arguments, build_parser, main
from sd360_torch.augment import Augment
from sd360_torch.train import TrainConfig
from sd360_torch.export import read_metadata


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(c in out for c in ("train", "export", "convert", "fixtures", "eval"))
    args = build_parser().parse_args(["train", "--data", "d", "--out", "o", "--bf16", "--no-augment"])
    assert args.bf16 and not args.augment and args.lcv_freeze_epochs == 50 and args.epochs == 500
    args = build_parser().parse_args(["train", "--data", "d", "--out", "o", "--aug-eraser-prob", "0.3",
                                      "--no-aug-roll", "--aug-asymmetric-prob", "1"])
    cfg = _dataclass_from_arguments(TrainConfig, vars(args))
    assert cfg.aug == Augment(eraser_prob=0.3, roll=False, asymmetric_prob=1.0) and cfg.augment


def test_train_export_eval(fake_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", "--data", str(fake_dataset), "--out", str(run), "--width-div", "8",
          "--max-blocks", "1", "--batch-size", "1", "--crop-width", "32", "--workers", "0",
          "--max-steps", "1", "--val-split", "", "--no-progress"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["reason"] == "max_steps" and (run / "last.pt").exists()

    onnx_path = tmp_path / "m.onnx"
    main(["export", "--weights", str(run / "last.pt"), "--out", str(onnx_path), "--wrap-pad", "16"])
    out = capsys.readouterr().out
    assert "cost_max_abs" in out
    md = read_metadata(onnx_path)
    assert md["sd360.input_width"] == "160" and json.loads(md["sd360.provenance"])["global_step"] == 1

    main(["eval", "--weights", str(run / "last.pt"), "--data", str(fake_dataset), "--split", "val",
          "--limit", "1", "--wrap-pad", "16", "--json", str(tmp_path / "m.json")])
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["images"] == 1 and metrics["disp_mae"] > 0
