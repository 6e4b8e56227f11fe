"""The converter, on state dicts written in the reference implementation's naming by this test.

`reference_shapes` spells out the reference model's parameter names and shapes from its module
structure (Sequential indices included), independently of our model code.
"""

import json

import pytest
import torch

from sd360_torch.__main__ import main as cli
from sd360_torch.convert_reference import ConversionError, convert_checkpoint, convert_state_dict
from sd360_torch.export import export_weights, read_metadata
from sd360_torch.checkpoint import load_weights

BN = ("weight", "bias", "running_mean", "running_var")


def reference_shapes() -> dict[str, tuple]:
    s = {}

    def convbn(prefix, cin, cout, k):  # nn.Sequential(Conv(bias=False), BatchNorm)
        s[f"{prefix}.0.weight"] = (cout, cin, *k)
        for leaf in BN:
            s[f"{prefix}.1.{leaf}"] = (cout,)

    fe = "module.feature_extraction"
    for i, cin in zip((0, 2, 4), (3, 32, 32)):
        convbn(f"{fe}.firstconv.{i}", cin, 32, (3, 3))
    inplanes = 32
    for layer, planes, blocks in ((1, 32, 3), (2, 64, 16), (3, 128, 3), (4, 128, 3)):
        for b in range(blocks):
            cin = inplanes if b == 0 else planes
            convbn(f"{fe}.layer{layer}.{b}.conv1.0", cin, planes, (3, 3))
            convbn(f"{fe}.layer{layer}.{b}.conv2", planes, planes, (3, 3))
        if layer == 2 or inplanes != planes:
            convbn(f"{fe}.layer{layer}.0.downsample", inplanes, planes, (1, 1))
        inplanes = planes
    for j in range(1, 6):
        convbn(f"{fe}.aspp{j}.0", 160, 32, (1, 1) if j == 1 else (3, 3))
    convbn(f"{fe}.newlastconv.0", 224, 128, (3, 3))
    s[f"{fe}.newlastconv.2.weight"] = (32, 128, 1, 1)
    for i, cin in zip((0, 2, 4), (1, 32, 32)):
        convbn(f"{fe}.firstcoord.{i}", cin, 32, (3, 3))

    k3 = (3, 3, 3)
    convbn("module.dres0.0", 64, 32, k3)
    convbn("module.dres0.2", 32, 32, k3)
    convbn("module.dres1.0", 32, 32, k3)
    convbn("module.dres1.2", 32, 32, k3)
    for h in (2, 3, 4):
        convbn(f"module.dres{h}.conv1.0", 32, 64, k3)
        convbn(f"module.dres{h}.conv2", 64, 64, k3)
        convbn(f"module.dres{h}.conv3.0", 64, 64, k3)
        convbn(f"module.dres{h}.conv4.0", 64, 64, k3)
        # ConvTranspose3d(in, out) weights are [in, out, k, k, k].
        convbn(f"module.dres{h}.conv5", 64, 64, k3)
        convbn(f"module.dres{h}.conv6", 64, 32, k3)
        s[f"module.dres{h}.conv6.0.weight"] = (64, 32, 3, 3, 3)
    for c in (1, 2, 3):
        convbn(f"module.classif{c}.0", 32, 32, k3)
        s[f"module.classif{c}.2.weight"] = (1, 32, 3, 3, 3)
    s["module.forF.forfilter1.weight"] = (1, 1, 7, 1)
    return s


def reference_state_dict(seed=0) -> dict[str, torch.Tensor]:
    """Distinct random values at a trained network's scales (so that a forward pass stays finite)."""
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, shape in reference_shapes().items():
        t = torch.randn(shape, generator=g)
        if len(shape) > 1:  # conv kernels: He-normal scale on the fan-out
            t = t * (2.0 / (torch.Size(shape).numel() / shape[1])) ** 0.5
        elif k.endswith("running_var"):
            t = 1.0 + 0.1 * t.abs()
        elif k.endswith(".weight"):
            t = 1.0 + 0.1 * t
        else:
            t = 0.1 * t
        out[k] = t
    s = out["module.forF.forfilter1.weight"]
    out["module.forF.forfilter1.weight"] = torch.softmax(s.flatten(), 0).view_as(s)
    return out


def test_reference_parameter_count_is_the_papers():
    n = sum(torch.Size(s).numel() for k, s in reference_shapes().items()
            if not k.endswith(("running_mean", "running_var")))
    assert n == 5_306_215


def test_every_reference_tensor_lands_in_its_place():
    ref = reference_state_dict()
    model = convert_state_dict(ref)
    ours = model.state_dict()
    pairs = {
        "module.forF.forfilter1.weight": "lcv.weight",
        "module.feature_extraction.firstconv.4.1.running_var": "feature.colour.stem.2.bn.running_var",
        "module.feature_extraction.layer2.0.downsample.0.weight": "feature.colour.layer2.0.shortcut.conv.weight",
        "module.feature_extraction.layer2.15.conv2.1.bias": "feature.colour.layer2.15.conv2.bn.bias",
        "module.feature_extraction.layer4.2.conv1.0.0.weight": "feature.colour.layer4.2.conv1.conv.weight",
        "module.feature_extraction.aspp5.0.0.weight": "feature.aspp.branches.4.conv.weight",
        "module.feature_extraction.firstcoord.2.0.weight": "feature.polar.1.conv.weight",
        "module.feature_extraction.newlastconv.2.weight": "feature.project.weight",
        "module.dres0.2.1.running_mean": "aggregation.dres0.1.bn.running_mean",
        "module.dres3.conv3.0.0.weight": "aggregation.hourglass2.down2.conv.weight",
        "module.dres4.conv6.0.weight": "aggregation.hourglass3.up2.deconv.weight",
        "module.dres2.conv5.1.weight": "aggregation.hourglass1.up1.bn.weight",
        "module.classif3.2.weight": "aggregation.head3.out.weight",
        "module.classif1.0.1.running_var": "aggregation.head1.conv.bn.running_var",
    }
    for r, o in pairs.items():
        assert torch.equal(ours[o], ref[r]), (r, o)
    # Nothing dropped, nothing duplicated: the tensors' totals agree.
    ours_float = [v for k, v in ours.items() if not k.endswith("num_batches_tracked")]
    assert len(ours_float) == len(ref)
    assert sum(float(v.double().square().sum()) for v in ours_float) == pytest.approx(
        sum(float(v.double().square().sum()) for v in ref.values()), rel=1e-12)


def test_keys_without_the_dataparallel_prefix_are_accepted():
    ref = {k.removeprefix("module."): v for k, v in reference_state_dict().items()}
    assert torch.equal(convert_state_dict(ref).lcv.weight, ref["forF.forfilter1.weight"])


def test_refuses_with_a_list_of_what_does_not_fit():
    ref = reference_state_dict()
    del ref["module.classif2.2.weight"]
    ref["module.feature_extraction.aspp6.0.0.weight"] = torch.zeros(32, 160, 3, 3)
    ref["module.forF.forfilter1.weight"] = torch.zeros(1, 1, 5, 1)
    with pytest.raises(ConversionError) as e:
        convert_state_dict(ref)
    msg = str(e.value)
    assert "aspp6" in msg and "keys with no place" in msg
    assert "forfilter1.weight: (1, 1, 5, 1), ours lcv.weight: (1, 1, 7, 1)" in msg
    assert "aggregation.head2.out.weight" in msg and "does not provide" in msg


def test_checkpoint_file_to_onnx_with_reference_preprocessing(tmp_path):
    ck = tmp_path / "checkpoint.tar"
    torch.save({"epoch": 500, "state_dict": reference_state_dict(), "train_loss": 0.12}, ck)
    convert_checkpoint(ck, tmp_path / "ref.pt", "reference", dataset="MP3D")
    model, record = load_weights(tmp_path / "ref.pt")
    assert record["preprocess"] == "reference" and record["trained_hw"] == [512, 1024]
    assert record["provenance"]["epochs_completed"] == 500
    # A small export of the full-size network: the structure, not the numbers, is under test.
    with pytest.warns(UserWarning, match="tied to 512 rows"):
        result = export_weights(tmp_path / "ref.pt", tmp_path / "ref.onnx", height=64, width=128)
    md = read_metadata(tmp_path / "ref.onnx")
    assert md["sd360.preprocess"] == "reference" and md["sd360.trained_height"] == "512"
    assert json.loads(md["sd360.provenance"])["dataset"] == "MP3D"
    assert result["parity"]["cost_max_rel"] < 1e-4


def test_cli_refusal_exits_with_the_message(tmp_path):
    ref = reference_state_dict()
    del ref["module.dres1.0.0.weight"]
    ck = tmp_path / "bad.tar"
    torch.save({"state_dict": ref}, ck)
    with pytest.raises(SystemExit) as e:
        cli(["convert", str(ck), "--weights-out", str(tmp_path / "w.pt")])
    assert "aggregation.dres1.0.conv.weight" in str(e.value.code)
    assert not (tmp_path / "w.pt").exists()
