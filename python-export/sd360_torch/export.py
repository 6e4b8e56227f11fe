"""ONNX export (opset 17) for tract and the WGSL backend, with self-describing metadata.

Graph contract: inputs `top`, `bottom` [N,3,H,W] and `polar` [N,1,H,W] (float32, already
pre-processed); outputs `disparity` [N,H,W] (degrees) and `cost` [N,1,51,H/4,W/4] (cost3 before
upsampling). H and W are fixed at export; by default W is the trained width plus the inference
wrap padding (`sd360.wrap_pad` columns each side), so a runtime pads the image circularly, runs the
graph and crops `wrap_pad` columns (`wrap_pad/4` in `cost`) off each side. N is 1 unless exported
with a dynamic batch.

PyTorch's dynamo exporter emits opset 18; none of the nodes this network needs changed meaning
between 17 and 18 (Pad only gained an optional `axes` input, Resize two optional attributes), so
the model is relabelled 17 after every node has been checked against its opset-17 schema.

The exporter's optimiser folds a BatchNormalization into the convolution before it wherever that
convolution's weight has no other user (the polar branch and the whole 3-D aggregation, which
run once; the colour branch runs twice on shared weights and keeps its BatchNorms). The folded
file computes the same function but no longer holds the BatchNorm's four tensors, so the weights
cannot be recovered from it exactly. `keep_batchnorm=True` skips that one rewrite: the file then
carries every tensor of the state dict and `import_onnx` restores it bit for bit.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

from .config import MAX_DISP, NUM_BINS, NUM_LEVELS, BIN_DEG, DEFAULT_WRAP_PAD, ModelConfig
from .model import SD360Net
from .preprocess import check_mode, polar_map

OPSET = 17
IR_VERSION = 8
FORMAT_VERSION = "1"
INPUT_NAMES = ("top", "bottom", "polar")
OUTPUT_NAMES = ("disparity", "cost")


class ExportWrapper(nn.Module):
    def __init__(self, model: SD360Net):
        super().__init__()
        self.model = model

    def forward(self, top, bottom, polar):
        return self.model(top, bottom, polar, return_cost=True)


def build_metadata(cfg: ModelConfig, *, preprocess: str, trained_hw: tuple[int, int],
                   input_hw: tuple[int, int], wrap_pad: int, baseline: float,
                   provenance: dict | None = None) -> dict[str, str]:
    return {
        "sd360.format_version": FORMAT_VERSION,
        "sd360.config": cfg.to_json(),
        "sd360.trained_height": str(trained_hw[0]),
        "sd360.trained_width": str(trained_hw[1]),
        "sd360.input_height": str(input_hw[0]),
        "sd360.input_width": str(input_hw[1]),
        "sd360.wrap_pad": str(wrap_pad),
        "sd360.preprocess": check_mode(preprocess),
        "sd360.max_disparity_deg": str(MAX_DISP),
        "sd360.num_levels": str(NUM_LEVELS),
        "sd360.num_bins": str(NUM_BINS),
        "sd360.bin_deg": repr(BIN_DEG),
        "sd360.baseline_m": repr(float(baseline)),
        "sd360.provenance": json.dumps(provenance or {}, sort_keys=True),
    }


def read_metadata(path: str | Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


_MISSING = object()

# Attributes that opset 18 added; at these values they mean what opset 17 does without them.
_NEUTRAL_NEW_ATTRIBUTES = {
    ("Resize", "antialias"): 0,
    ("Resize", "keep_aspect_ratio_policy"): "stretch",
}


def _attribute_value(a: onnx.AttributeProto):
    v = onnx.helper.get_attribute_value(a)
    return v.decode() if isinstance(v, bytes) else v


def relabel_opset(model: onnx.ModelProto, target: int = OPSET) -> onnx.ModelProto:
    """Declare `target` for the default domain after checking each node fits its schema there."""
    problems = []
    for node in model.graph.node:
        for a in list(node.attribute):
            neutral = _NEUTRAL_NEW_ATTRIBUTES.get((node.op_type, a.name), _MISSING)
            if neutral is not _MISSING and _attribute_value(a) == neutral:
                node.attribute.remove(a)
        if node.domain not in ("", "ai.onnx"):
            problems.append(f"{node.op_type}: custom domain {node.domain!r}")
            continue
        try:
            schema = onnx.defs.get_schema(node.op_type, target, "")
        except onnx.defs.SchemaError:
            problems.append(f"{node.op_type}: not in opset {target}")
            continue
        if len(node.input) > len(schema.inputs) and not any(
                i.option == onnx.defs.OpSchema.FormalParameterOption.Variadic for i in schema.inputs):
            problems.append(f"{node.op_type} ({node.name}): {len(node.input)} inputs, opset {target} takes {len(schema.inputs)}")
        extra = {a.name for a in node.attribute} - set(schema.attributes)
        if extra:
            problems.append(f"{node.op_type} ({node.name}): attributes {sorted(extra)} not in opset {target}")
    if problems:
        raise ValueError(f"graph cannot be declared opset {target}:\n  " + "\n  ".join(problems))
    for imp in model.opset_import:
        if imp.domain in ("", "ai.onnx"):
            imp.version = target
    return model


def _strip_exporter_annotations(proto: onnx.ModelProto) -> None:
    """Drop the exporter's per-node stack traces and per-value notes (IR 10 fields).

    They double the file size, tell a runtime nothing, and would not be valid at IR version 8.
    """
    g = proto.graph
    for item in (*g.node, *g.value_info, *g.input, *g.output, *g.initializer):
        del item.metadata_props[:]
    for node in g.node:
        node.doc_string = ""
    del proto.metadata_props[:]


def graph_problems(model: onnx.ModelProto) -> list[str]:
    """What the Rust backends cannot take: control flow and loops."""
    bad = {"If", "Loop", "Scan", "SequenceConstruct", "SequenceAt"}
    return sorted({n.op_type for n in model.graph.node if n.op_type in bad})


_BATCHNORM_FUSIONS = ("FuseBatchNormIntoConv", "FuseBatchNormIntoConvTranspose", "FuseBatchNormIntoGemm")


def _optimize_keeping_batchnorm(program) -> None:
    """The exporter's own optimisation pass without its BatchNorm-into-convolution rewrites."""
    from unittest import mock

    import onnxscript.rewriter as rewriter

    rules = rewriter._DEFAULT_REWRITE_RULES
    kept = tuple(r for r in rules if r.name not in _BATCHNORM_FUSIONS)
    if len(kept) == len(rules):
        raise RuntimeError("onnxscript's BatchNorm fusion rules were not found (renamed?); "
                           "cannot export with every BatchNorm kept")
    with mock.patch.object(rewriter, "_DEFAULT_REWRITE_RULES", kept):
        program.optimize()


def folded_convolutions(model: onnx.ModelProto) -> list[str]:
    """Weights of convolutions that carry a bias: none of ours has one unless a BN was folded."""
    return [n.input[1] for n in model.graph.node
            if n.op_type in ("Conv", "ConvTranspose") and len(n.input) > 2 and n.input[2]]


def export_onnx(model: SD360Net, path: str | Path, *, input_hw: tuple[int, int],
                metadata: dict[str, str], batch: int = 1, dynamic_batch: bool = False,
                keep_batchnorm: bool = False) -> onnx.ModelProto:
    h, w = input_hw
    if h % 16 or w % 16:
        raise ValueError(f"export size {h}x{w}: H and W must be multiples of 16")
    if h != model.cfg.height:
        warnings.warn(f"exporting at {h} rows a model whose LCV is tied to {model.cfg.height} rows")
    model = model.eval()
    g = torch.Generator().manual_seed(0)
    args = (torch.randn(batch, 3, h, w, generator=g), torch.randn(batch, 3, h, w, generator=g),
            torch.from_numpy(polar_map(h, w))[None].expand(batch, 1, h, w).contiguous())
    kwargs = {}
    if dynamic_batch:
        n = torch.export.Dim("batch", min=1)
        kwargs["dynamic_shapes"] = {name: {0: n} for name in INPUT_NAMES}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(ExportWrapper(model), args, dynamo=True, opset_version=18,
                                    input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                                    verbose=False, optimize=not keep_batchnorm, **kwargs)
        if keep_batchnorm:
            _optimize_keeping_batchnorm(program)
    proto = relabel_opset(program.model_proto, OPSET)
    if keep_batchnorm and folded_convolutions(proto):
        raise RuntimeError(f"BatchNorm folded despite keep_batchnorm: {folded_convolutions(proto)[:3]}")
    bad = graph_problems(proto)
    if bad:
        raise ValueError(f"exported graph contains {bad}; the Rust backends cannot run it")
    _strip_exporter_annotations(proto)
    # Opset 17 belongs with IR version 8 (onnx 1.12); the exporter writes 10.
    proto.ir_version = IR_VERSION
    for k, v in metadata.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(proto, full_check=True)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, str(path))
    return proto


def verify_onnx(path: str | Path, model: SD360Net, inputs: dict[str, np.ndarray]) -> dict[str, float]:
    """Run onnxruntime and PyTorch on the same inputs; max and 99.9 % quantile of |difference|.

    Judge parity on quantiles and on `cost`: with untrained weights a saturated softmax can turn
    a 1e-6 cost difference into degrees of disparity at a handful of pixels (SPEC section 6).
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = torch.get_num_threads()
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    got = dict(zip(OUTPUT_NAMES, sess.run(list(OUTPUT_NAMES), inputs)))
    with torch.no_grad():
        disp, cost = model.eval()(*(torch.tensor(inputs[k]) for k in INPUT_NAMES), return_cost=True)
    stats = {}
    for name, ref in (("disparity", disp.numpy()), ("cost", cost.numpy())):
        if got[name].shape != ref.shape:
            raise ValueError(f"{name}: onnxruntime shape {got[name].shape} != PyTorch {ref.shape}")
        diff = np.abs(got[name].astype(np.float64) - ref)
        stats[f"{name}_max_abs"] = float(diff.max())
        stats[f"{name}_q999_abs"] = float(np.quantile(diff, 0.999))
        stats[f"{name}_max_rel"] = float(diff.max() / max(np.abs(ref).max(), 1e-30))
    return stats


def verification_inputs(cfg_height: int, input_hw: tuple[int, int], batch: int = 1,
                        seed: int = 0) -> dict[str, np.ndarray]:
    """Smooth random colour inputs (normalised scale) and the true polar map."""
    h, w = input_hw
    g = torch.Generator().manual_seed(seed)
    coarse = torch.randn(2, batch, 3, h // 8, w // 8, generator=g)
    colour = torch.nn.functional.interpolate(coarse.flatten(0, 1), size=(h, w), mode="bilinear",
                                             align_corners=False).view(2, batch, 3, h, w)
    polar = np.broadcast_to(polar_map(h, w)[None], (batch, 1, h, w))
    return {"top": colour[0].numpy().copy(), "bottom": colour[1].numpy().copy(),
            "polar": np.ascontiguousarray(polar)}


def export_weights(weights: str | Path, out: str | Path, *, height: int | None = None,
                   width: int | None = None, wrap_pad: int = DEFAULT_WRAP_PAD,
                   preprocess: str | None = None, dynamic_batch: bool = False,
                   verify: bool = True, keep_batchnorm: bool = False) -> dict:
    """Export a weights file; the size defaults to the trained H and trained W + 2·wrap_pad."""
    from .checkpoint import load_weights

    model, record = load_weights(weights)
    th, tw = record["trained_hw"]
    h = height or th
    w = width or (round(tw * h / th) + 2 * wrap_pad)
    meta = build_metadata(model.cfg, preprocess=preprocess or record["preprocess"], trained_hw=(th, tw),
                          input_hw=(h, w), wrap_pad=wrap_pad, baseline=record["baseline"],
                          provenance=record.get("provenance"))
    export_onnx(model, out, input_hw=(h, w), metadata=meta, dynamic_batch=dynamic_batch,
                keep_batchnorm=keep_batchnorm)
    result = {"path": str(out), "input_hw": [h, w], "metadata": meta}
    if verify:
        result["parity"] = verify_onnx(out, model, verification_inputs(model.cfg.height, (h, w)))
    return result
