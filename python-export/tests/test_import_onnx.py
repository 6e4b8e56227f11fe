"""ONNX -> PyTorch weights: exact with BatchNorm kept, the same function when it was folded."""

import hashlib

import numpy as np
import onnx
import pytest
import torch

from conftest import TAMED_HW, taming_batches
from sd360_torch.__main__ import main
from sd360_torch.checkpoint import load_weights
from sd360_torch.export import build_metadata, export_onnx, folded_convolutions
from sd360_torch.fixtures import synthetic_pair
from sd360_torch.import_onnx import OnnxImportError, import_onnx, recalibrate_folded_batchnorm
from sd360_torch.preprocess import polar_map, preprocess_image
from sd360_torch.train import Trainer, TrainConfig

PROVENANCE = {"dataset": "test", "global_step": 7}


@pytest.fixture(scope="module")
def exported(tamed, tmp_path_factory):
    """The tamed model exported twice: every BatchNorm kept, and the exporter's default (folded)."""
    d = tmp_path_factory.mktemp("onnx")
    meta = build_metadata(tamed.cfg, preprocess="ours", trained_hw=TAMED_HW, input_hw=TAMED_HW,
                          wrap_pad=0, baseline=0.25, provenance=PROVENANCE)
    paths = {"kept": d / "kept.onnx", "folded": d / "folded.onnx"}
    export_onnx(tamed, paths["kept"], input_hw=TAMED_HW, metadata=meta, keep_batchnorm=True)
    export_onnx(tamed, paths["folded"], input_hw=TAMED_HW, metadata=meta)
    return paths


def inputs(seed=7):
    t, b, _ = synthetic_pair(TAMED_HW, seed)
    return (preprocess_image(t, "ours")[None], preprocess_image(b, "ours")[None],
            torch.from_numpy(polar_map(*TAMED_HW))[None])


def outputs(model):
    with torch.no_grad():
        return model.eval()(*inputs(), return_cost=True)


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_kept_batchnorm_round_trips_every_tensor_bit_for_bit(tamed, exported):
    assert folded_convolutions(onnx.load(str(exported["kept"]))) == []
    imp = import_onnx(exported["kept"])
    assert imp.folded_batchnorm == []
    assert imp.model.cfg == tamed.cfg
    assert (imp.preprocess, imp.trained_hw, imp.baseline) == ("ours", TAMED_HW, 0.25)
    assert imp.provenance == PROVENANCE and imp.sha256 == sha256(exported["kept"])
    ours, theirs = tamed.state_dict(), imp.model.state_dict()
    assert ours.keys() == theirs.keys()
    for k, v in ours.items():
        if k.endswith("num_batches_tracked"):
            assert int(theirs[k]) == 0  # not in any ONNX graph: the default
        else:
            assert theirs[k].dtype == v.dtype and torch.equal(theirs[k], v), k
    for a, b in zip(outputs(tamed), outputs(imp.model)):
        assert torch.equal(a, b)


def test_folded_batchnorm_is_rebuilt_as_the_same_function(tamed, exported):
    imp = import_onnx(exported["folded"])
    # The exporter folds wherever a weight has one user: the polar branch and the aggregation.
    assert imp.folded_batchnorm and all(n.startswith(("feature.polar.", "aggregation.")) for n in imp.folded_batchnorm)
    ours, theirs = tamed.state_dict(), imp.model.state_dict()
    folded_prefixes = tuple(n.rpartition(".")[0] + "." for n in imp.folded_batchnorm)
    for k, v in ours.items():
        if not k.startswith(folded_prefixes) and not k.endswith("num_batches_tracked"):
            assert torch.equal(theirs[k], v), k  # everything else, LCV kernel included, is exact
    (d0, c0), (d1, c1) = outputs(tamed), outputs(imp.model)
    assert float((c1 - c0).abs().max()) < 1e-4 * float(c0.abs().max())
    assert float((d1 - d0).abs().max()) < 1e-3


def test_recalibration_keeps_eval_and_restores_batchnorm_statistics(tamed, exported):
    imp = import_onnx(exported["folded"])
    before = outputs(imp.model)
    assert recalibrate_folded_batchnorm(imp.model, imp.folded_batchnorm, taming_batches()) == 2
    after = outputs(imp.model)
    assert float((after[1] - before[1]).abs().max()) < 1e-4 * float(before[1].abs().max())
    # On the inputs the original statistics came from, the statistics come back scaled by the
    # fold's s = γ/√(σ² + ε) (W' = s·W), and β exactly. The polar branch sees the same polar map
    # in every batch, train or eval mode, so there this holds up to the N/(N−1) of the unbiased
    # variance PyTorch stores (N = 512..2048 pixels per batch here); deeper layers' statistics
    # were taken from train-mode inputs, ours from eval mode.
    ours, theirs = dict(tamed.named_modules()), dict(imp.model.named_modules())
    polar = [n for n in imp.folded_batchnorm if n.startswith("feature.polar.")]
    assert len(polar) == 3
    for name in polar:
        o, t = ours[name], theirs[name]
        s = o.weight / torch.sqrt(o.running_var + o.eps)
        torch.testing.assert_close(t.running_mean, s * o.running_mean, rtol=1e-3, atol=1e-3)
        torch.testing.assert_close(t.running_var, s * s * o.running_var, rtol=5e-3, atol=1e-7)
        torch.testing.assert_close(t.bias, o.bias, rtol=0, atol=1e-3)


def corrupt(src, dst, edit):
    proto = onnx.load(str(src))
    edit(proto)
    onnx.save(proto, str(dst))
    return dst


def rename(proto, old, new):
    for t in proto.graph.initializer:
        if t.name == old:
            t.name = new
    for node in proto.graph.node:
        node.input[:] = [new if i == old else i for i in node.input]


def reshape(proto, name):
    t = next(t for t in proto.graph.initializer if t.name == name)
    t.dims[:] = [1, *t.dims]


def first_init(path, suffix):
    return next(t.name for t in onnx.load(str(path)).graph.initializer if t.name.endswith(suffix))


def test_a_mislabelled_or_misshaped_tensor_is_refused_by_name(exported, tmp_path):
    src = exported["kept"]
    bad = corrupt(src, tmp_path / "renamed.onnx",
                  lambda p: rename(p, "model.feature.fusion.conv.weight", "model.feature.fusion.conv.weigth"))
    with pytest.raises(OnnxImportError, match=r"feature\.fusion\.conv\.weight: missing") as e:
        import_onnx(bad)
    assert "feature.fusion.conv.weigth" in str(e.value)

    var = first_init(src, ".bn.running_var")
    bad = corrupt(src, tmp_path / "reshaped.onnx", lambda p: reshape(p, var))
    with pytest.raises(OnnxImportError, match=rf"{var[len('model.'):]}: shape \(1, \d+\) in the ONNX"):
        import_onnx(bad)

    # A BN tensor under a name our model lacks, even where the graph makes its role clear.
    bad = corrupt(src, tmp_path / "bn_renamed.onnx", lambda p: rename(p, var, var + "_x"))
    with pytest.raises(OnnxImportError, match=rf"{var}_x: used as .*no tensor"):
        import_onnx(bad)

    def drop_metadata(p):
        del p.metadata_props[:]
    with pytest.raises(OnnxImportError, match="sd360.config"):
        import_onnx(corrupt(src, tmp_path / "bare.onnx", drop_metadata))


def test_import_onnx_command_writes_the_weights_file_export_reads(tamed, exported, tmp_path, capsys):
    out = tmp_path / "w.pt"
    main(["import-onnx", str(exported["folded"]), "-o", str(out)])
    assert "BatchNorm layers were folded" in capsys.readouterr().out
    model, record = load_weights(out)
    assert record["preprocess"] == "ours" and record["trained_hw"] == list(TAMED_HW)
    assert record["baseline"] == 0.25 and record["provenance"]["dataset"] == "test"
    src = record["provenance"]["imported_from"]
    assert src["sha256"] == sha256(exported["folded"]) and src["folded_batchnorm"]
    assert float((outputs(model)[1] - outputs(tamed)[1]).abs().max()) < 1e-3


@pytest.fixture
def data(dataset_factory):
    return dataset_factory({"train": 3, "val": 1})


def config(data, out, **kw):
    base = dict(data=str(data), out=str(out), width_div=8, max_blocks=1, batch_size=1,
                crop_width=32, workers=0, val_split=None, progress=False, log_every_steps=1)
    return TrainConfig(**{**base, **kw})


def test_init_weights_from_onnx_starts_training_from_the_imported_weights(tamed, exported, data, tmp_path):
    run = tmp_path / "run"
    t = Trainer(config(data, run, init_weights=str(exported["kept"])))
    assert t.resumed_from == str(exported["kept"]) and t.global_step == 0
    for k, v in tamed.state_dict().items():
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(t.model.state_dict()[k], v), k
    src = t.weights()["provenance"]["init_weights"]
    assert src["sha256"] == sha256(exported["kept"]) and src["format"] == "onnx"
    assert src["folded_batchnorm"] == 0 and src["provenance"]["dataset"] == "test"
    assert Trainer(config(data, run, init_weights=str(exported["kept"]), max_steps=1)).fit()["steps_this_run"] == 1
    # Resumed from last.pt: the source stays recorded; init_weights is not applied again.
    resumed = Trainer(config(data, run, init_weights=str(exported["kept"])))
    assert resumed.resumed_from == str(run / "last.pt")
    assert resumed.weights()["provenance"]["init_weights"]["sha256"] == src["sha256"]


def test_init_weights_from_a_folded_onnx_recalibrates_its_batchnorms(tamed, exported, data, tmp_path):
    t = Trainer(config(data, tmp_path / "run", init_weights=str(exported["folded"]), init_calibration_samples=2))
    src = t.init_source
    assert src["folded_batchnorm"] > 0 and src["calibration_samples"] == 2
    (d0, c0), (d1, c1) = outputs(tamed), outputs(t.model)
    assert float((c1 - c0).abs().max()) < 1e-4 * float(c0.abs().max())
    var = dict(t.model.named_modules())["feature.polar.0.bn"].running_var
    assert not torch.allclose(var, torch.ones_like(var))  # statistics again, not the identity
