import json

import numpy as np
import onnx
import pytest
import torch

from sd360_torch.checkpoint import atomic_save, weights_record
from sd360_torch.config import NUM_LEVELS, ModelConfig
from sd360_torch.export import (build_metadata, export_onnx, export_weights, read_metadata,
                                relabel_opset, verification_inputs, verify_onnx)
from sd360_torch.fixtures import synthetic_pair
from sd360_torch.preprocess import polar_map, preprocess_image

HW = (64, 128)  # the `tamed` model's size (conftest.py)


def dims(value_info):
    return [d.dim_value or d.dim_param for d in value_info.type.tensor_type.shape.dim]


def test_export_is_opset17_without_control_flow_and_matches_pytorch(tamed, tmp_path):
    meta = build_metadata(tamed.cfg, preprocess="ours", trained_hw=HW, input_hw=HW, wrap_pad=0,
                          baseline=0.2, provenance={"dataset": "test", "epochs_completed": 0})
    path = tmp_path / "m.onnx"
    export_onnx(tamed, path, input_hw=HW, metadata=meta)
    proto = onnx.load(str(path))
    assert [o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")] == [17]
    assert proto.ir_version == 8
    ops = {n.op_type for n in proto.graph.node}
    assert not ops & {"If", "Loop", "Scan"}
    assert {"Pad", "Resize", "Softmax", "ConvTranspose"} <= ops
    pads = [n for n in proto.graph.node if n.op_type == "Pad"]
    assert len(pads) == NUM_LEVELS - 1  # one replicate pad per LCV step, no per-channel loops
    assert all(onnx.helper.get_attribute_value(a) == b"edge" for n in pads for a in n.attribute if a.name == "mode")
    assert [(i.name, dims(i)) for i in proto.graph.input] == [
        ("top", [1, 3, 64, 128]), ("bottom", [1, 3, 64, 128]), ("polar", [1, 1, 64, 128])]
    assert [(o.name, dims(o)) for o in proto.graph.output] == [
        ("disparity", [1, 64, 128]), ("cost", [1, 1, NUM_LEVELS, 16, 32])]

    md = read_metadata(path)
    assert md["sd360.format_version"] == "1"
    assert ModelConfig.from_json(md["sd360.config"]) == tamed.cfg
    assert (md["sd360.trained_height"], md["sd360.trained_width"]) == ("64", "128")
    assert md["sd360.preprocess"] == "ours" and md["sd360.max_disparity_deg"] == "68"
    assert float(md["sd360.baseline_m"]) == 0.2
    assert json.loads(md["sd360.provenance"])["dataset"] == "test"

    t, b, _ = synthetic_pair(HW, 7)
    inputs = {"top": preprocess_image(t, "ours")[None].numpy(),
              "bottom": preprocess_image(b, "ours")[None].numpy(), "polar": polar_map(*HW)[None]}
    stats = verify_onnx(path, tamed, inputs)
    print(stats)
    assert stats["cost_max_abs"] < 1e-3
    assert stats["disparity_q999_abs"] < 1e-2 and stats["disparity_max_abs"] < 0.1


def test_export_from_weights_with_wrap_padding_and_dynamic_batch(tamed, tmp_path):
    weights = tmp_path / "w.pt"
    atomic_save(weights_record(tamed, "reference", HW, 0.25, {"dataset": "x"}), weights)
    result = export_weights(weights, tmp_path / "p.onnx", wrap_pad=32, dynamic_batch=True, verify=False)
    assert result["input_hw"] == [64, 192]
    md = read_metadata(tmp_path / "p.onnx")
    assert (md["sd360.input_width"], md["sd360.wrap_pad"], md["sd360.trained_width"]) == ("192", "32", "128")
    assert md["sd360.preprocess"] == "reference" and float(md["sd360.baseline_m"]) == 0.25
    inputs = verification_inputs(64, (64, 192), batch=2)
    stats = verify_onnx(tmp_path / "p.onnx", tamed, inputs)
    assert stats["cost_max_abs"] < 1e-3


def test_relabel_refuses_nodes_that_opset17_cannot_express():
    def resize_model(antialias):
        node = onnx.helper.make_node("Resize", ["x", "", "scales"], ["y"], mode="linear",
                                     antialias=antialias)
        graph = onnx.helper.make_graph(
            [node], "g", [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1, 1, 2, 2])],
            [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, 4, 4])],
            [onnx.numpy_helper.from_array(np.array([1, 1, 2, 2], np.float32), "scales")])
        return onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 18)])

    ok = relabel_opset(resize_model(0))
    assert ok.opset_import[0].version == 17
    assert [a.name for a in ok.graph.node[0].attribute] == ["mode"]
    onnx.checker.check_model(ok, full_check=True)
    with pytest.raises(ValueError, match="antialias"):
        relabel_opset(resize_model(1))
