"""`python -m sd360_torch bench` at a tiny config: the report's fields, the cache, the ONNX."""

import json

import numpy as np
import onnxruntime as ort

from sd360_torch.__main__ import main
from sd360_torch.bench import ENGINES, model_dir


def tiny_args(cache, report_path):
    return ["--threads", "1", "bench", "--sizes", "64", "--width-div", "8", "--max-blocks", "1",
            "--runs", "1", "--warmup", "0", "--tame-passes", "1", "--cache", str(cache),
            "--json", str(report_path)]


def test_bench_tiny(tmp_path, capsys, monkeypatch):
    import sd360_torch.evaluate

    monkeypatch.setattr(sd360_torch.evaluate, "native_bf16", lambda device: True)  # any CPU: all engines
    cache, report_path = tmp_path / "cache", tmp_path / "bench.json"
    args = tiny_args(cache, report_path)
    main(args)
    report = json.loads(report_path.read_text())
    assert "onnxruntime" in capsys.readouterr().out  # the table

    (m,) = report["models"]
    assert m["input_hw"] == [64, 192] and m["wrap_pad"] == 32 and not m["cached"]
    assert m["config"]["height"] == 64 and m["parameters"] > 0
    assert [r["engine"] for r in report["results"]] == list(ENGINES)
    for r in report["results"]:
        assert "error" not in r, r
        assert len(r["times_s"]) == 1 and r["median_s"] > 0
        assert r["min_s"] <= r["median_s"] <= r["max_s"]
        assert r["peak_mib"] > 0 and r["rss_setup_mib"] <= r["peak_mib"]
        assert r["input_hw"] == [64, 192] and r["time_ratio"] > 0
        assert r["disparity"]["std_deg"] > 0.5  # tamed: not one saturated bin everywhere
    fp32, bf16, onnx_rt = report["results"]
    assert fp32["time_ratio"] == 1.0 and "torch" not in onnx_rt["label"].lower()
    assert onnx_rt["disparity_vs_torch_fp32"]["q999_abs_deg"] < 0.05
    assert bf16["disparity_vs_torch_fp32"]["median_abs_deg"] < 5.0

    # The exported model runs in onnxruntime on the cached inputs, with the graph contract.
    d = model_dir(cache, 64, 0, "div8-b1")
    inputs = dict(np.load(d / "inputs.npz"))
    sess = ort.InferenceSession(str(d / "model.onnx"), providers=["CPUExecutionProvider"])
    disp, cost = sess.run(["disparity", "cost"], inputs)
    assert disp.shape == (1, 64, 192) and cost.shape == (1, 1, 51, 16, 48)
    assert np.isfinite(disp).all()

    # A second call reuses the cache.
    stamp = (d / "model.onnx").stat().st_mtime_ns
    main(args[:-2] + ["--prepare-only", "--json", str(report_path)])
    again = json.loads(report_path.read_text())
    assert again["models"][0]["cached"] and again["results"] == []
    assert (d / "model.onnx").stat().st_mtime_ns == stamp


def test_bench_skips_emulated_bf16_unless_asked_for(tmp_path, capsys, monkeypatch):
    import sd360_torch.evaluate

    monkeypatch.setattr(sd360_torch.evaluate, "native_bf16", lambda device: False)
    cache, report_path = tmp_path / "cache", tmp_path / "bench.json"
    main(tiny_args(cache, report_path))
    report = json.loads(report_path.read_text())
    assert [r["engine"] for r in report["results"]] == ["torch_fp32", "onnxruntime"]
    (skipped,) = report["skipped"]
    assert skipped["engine"] == "torch_bf16" and "no bfloat16 units" in skipped["reason"]
    assert "skipped torch_bf16" in capsys.readouterr().out
    main(tiny_args(cache, report_path) + ["--engines", "torch_bf16"])  # by name it runs
    report = json.loads(report_path.read_text())
    assert [r["engine"] for r in report["results"]] == ["torch_bf16"] and report["skipped"] == []
