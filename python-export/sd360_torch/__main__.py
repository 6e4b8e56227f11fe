"""Command line: python -m sd360_torch {train,adapt,interpolate,export,import-onnx,convert,fixtures,eval,bench} --help."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import typing

import torch

from .config import DEFAULT_BASELINE_M, DEFAULT_WRAP_PAD
from .preprocess import PREPROCESS_MODES

TRAIN_HELP = {
    "data": "dataset root holding <split>/image_up, image_down, disp_up",
    "out": "run directory (checkpoints, metrics.jsonl); an existing one is resumed",
    "val_split": "validation split ('' to skip validation)",
    "dataset_name": "label recorded in the provenance (default: the data folder's name)",
    "height": "model rows; images are resized to it (default: the data's height)",
    "width_div": "divide every channel width by this (1 = the paper's model)",
    "max_blocks": "at most this many residual blocks per layer (default: the paper's)",
    "polar_branch": "the polar-angle branch (off: the ablation's fixed-shift baseline)",
    "fixed_shift": "never learn the LCV filter: a fixed 4/3-degree shift per level",
    "preprocess": f"colour convention, one of {PREPROCESS_MODES}",
    "lr_decay_epoch": "first epoch (0-based) at --lr-decayed",
    "lcv_freeze_epochs": "epochs the LCV filter stays at its initial value",
    "lcv_freeze_steps": "optimiser steps the LCV filter stays fixed (overrides --lcv-freeze-epochs)",
    "crop_width": "columns of the random full-height training crops (0: full width)",
    "workers": "data loader processes",
    "bf16": "bfloat16 autocast (CUDA, or a CPU with AVX512-BF16 or AMX: elsewhere it is emulated, "
            "tens of times slower, and warned about); regression stays fp32",
    "device": "auto, cpu or cuda",
    "train_limit": "use only the first N training samples",
    "mix_data": "a second dataset root whose train split joins the training samples (e.g. the "
                "procedural rooms, so a photographic fine-tune keeps its old domain)",
    "mix_limit": "use only the first N training samples of --mix-data",
    "mix_augment": "augmentation of the --mix-data samples: full (as the main data), geometry "
                   "(flips and yaw rolls only) or none",
    "val_limit": "validate on the first N validation images only",
    "val_every_steps": "validate every K optimiser steps (0: after each epoch)",
    "val_wrap_pad": "circular padding columns per side for full-image validation",
    "best_metric": "validation metric that selects best.pt (lower is better)",
    "total_steps": "stop (with a checkpoint) once the run has made this many steps in all",
    "max_steps": "stop (with a checkpoint) after this many steps of this invocation",
    "time_budget": "stop (with a checkpoint) before this many seconds have passed",
    "init_weights": "start a new run from this weights file or exported .onnx model (e.g. SF3D "
                    "fine-tuning from MP3D); ignored once --out has a checkpoint",
    "init_calibration_samples": "training samples that re-estimate the statistics of BatchNorms "
                                "an ONNX export folded into convolutions (0: leave them folded)",
    "baseline": "camera baseline in metres (train: for the depth metrics; adapt: recorded in the adapted "
                "model, which turns disparity into depth with it)",
    "sync_bn": "SyncBatchNorm across DistributedDataParallel ranks",
    "freeze_bn": "keep every BatchNorm in eval mode while training: the starting model's statistics, "
                 "not those of small batches (fine-tunes; an imported ONNX's folded BNs stay exact)",
    "ema_decay": "keep a moving average of the weights with this decay per step (e.g. 0.998); "
                 "validation, best.pt and the checkpoint's weights are the average (0: off)",
    "augment": "all training augmentation (the --aug-* flags); validation is never augmented",
    "progress": "tqdm progress bars",
    # Augment (augment.py), as --aug-<field>
    "aug_brightness": "brightness factor range 1 +- this",
    "aug_contrast": "contrast factor range 1 +- this",
    "aug_saturation": "saturation factor range 1 +- this",
    "aug_hue": "hue rotation range +- this many turns (RAFT-Stereo: 0.5/pi)",
    "aug_gamma": "gamma range 1 +- this (CREStereo: 0.2)",
    "aug_asymmetric_prob": "probability that each camera draws its own colour jitter (else both share one)",
    "aug_camera_mismatch": "extra per-camera brightness and contrast factor, 1 +- this, always",
    "aug_grey_prob": "probability of turning both images grey",
    "aug_hflip_prob": "probability of a horizontal flip of images and disparity",
    "aug_roll": "circular yaw shift of images, disparity and mask by a random number of columns",
    "aug_eraser_prob": "probability of occlusion boxes on the bottom image (mean colour)",
    "aug_eraser_max_boxes": "at most this many boxes (at least one)",
    "aug_eraser_min_size": "smallest box side as a fraction of the image height",
    "aug_eraser_max_size": "largest box side as a fraction of the image height",
    "aug_noise_std": "Gaussian noise sigma drawn in [0, this] per image (0..1 intensities)",
    # adapt (adapt.py)
    "top_dir": "folder of top images (.png, .jpg)",
    "bottom_dir": "folder of bottom images, same names as the top ones",
    "init": "starting model: an exported .onnx (the shipped one: models/sd360-default.onnx) or weights .pt",
    "steps": "optimiser steps in all (a resumed run continues to this many)",
    "anchor_weight": "weight of the distillation toward the starting model",
    "anchor_inside": "relative distillation weight where the photometric term applies (1 outside)",
    "smooth_weight": "weight of the edge-aware disparity smoothness",
    "scales": "image scales of the photometric term (1 2 4: also on images pooled by 2 and 4, which see errors of several rows)",
    "crop_margin": "columns of context either side of a training crop that the model sees and the loss does not",
    "val_every": "photometric ratio of the held-back pairs every K steps",
    "checkpoint_every": "write adapt.pt every K steps",
    "limit": "use only the first N pairs",
    "matcher_dir": "folder of the matcher's <name>.disparity.npy and <name>.confidence.npy for the pairs "
                   "(sd360 infer --method sgm --outputs disparity,confidence --format npy): a second target",
    "matcher_weight": "weight of the pull toward the matcher's confident disparities",
    "matcher_min_confidence": "matcher pixels of at least this confidence are targets",
}


def _add_dataclass_arguments(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    """One flag per field; a field that is itself a dataclass gives `--<field>-<its field>` flags."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            _add_dataclass_arguments(parser, hint, prefix=name + "_")
            continue
        flag = "--" + name.replace("_", "-")
        help_ = TRAIN_HELP.get(name, "")
        required = f.default is dataclasses.MISSING
        if hint is bool:
            if f.default:
                parser.add_argument("--no-" + name.replace("_", "-"), dest=name,
                                    action="store_false", help=f"disable: {help_}")
            else:
                parser.add_argument(flag, dest=name, action="store_true", help=help_)
            continue
        if typing.get_origin(hint) is tuple:
            parser.add_argument(flag, dest=name, type=typing.get_args(hint)[0], nargs="+", default=f.default,
                                help=f"{help_} (default: {' '.join(map(str, f.default))})")
            continue
        base = next((t for t in typing.get_args(hint) if t is not type(None)), hint)
        default = f"{f.default:.4g}" if isinstance(f.default, float) else f.default
        parser.add_argument(flag, dest=name, type=base, required=required,
                            default=None if required else f.default,
                            help=f"{help_} (default: {default})" if not required else help_)


def _dataclass_from_arguments(cls, values: dict, prefix: str = ""):
    """The inverse of `_add_dataclass_arguments`: a `cls` from parsed arguments."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        if dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _dataclass_from_arguments(hints[f.name], values, name + "_")
        elif name in values:
            kwargs[f.name] = values[name]
    return cls(**kwargs)


def _cmd_train(args) -> None:
    from .train import TrainConfig, main

    cfg = _dataclass_from_arguments(TrainConfig, vars(args))
    if cfg.crop_width == 0:
        cfg.crop_width = None
    if cfg.val_split == "":
        cfg.val_split = None
    summary = main(cfg)
    if os.environ.get("RANK", "0") == "0":
        print(json.dumps(summary))


def _cmd_interpolate(args) -> None:
    from .interpolate import interpolate_files

    try:
        interpolate_files(args.base, args.tuned, args.alpha, args.out)
    except ValueError as e:  # InterpolateError, an unreadable weights file, OnnxImportError
        sys.exit(f"error: {args.base} / {args.tuned}: {e}")
    print(f"wrote {args.out}: {1 - args.alpha:g} x {args.base} + {args.alpha:g} x {args.tuned}")


def _cmd_export(args) -> None:
    from .export import export_weights

    result = export_weights(args.weights, args.out, height=args.height, width=args.width,
                            wrap_pad=args.wrap_pad, preprocess=args.preprocess,
                            dynamic_batch=args.dynamic_batch, verify=not args.no_verify,
                            keep_batchnorm=args.keep_batchnorm)
    _report_export(result)


def _cmd_import_onnx(args) -> None:
    from .export import read_metadata, verification_inputs, verify_onnx
    from .import_onnx import OnnxImportError, import_onnx_weights

    try:
        imported = import_onnx_weights(args.onnx, args.out)
    except OnnxImportError as e:
        sys.exit(f"error: {args.onnx}: {e}")
    n = len(imported.model.state_dict())
    print(f"wrote {args.out} ({n} tensors, {imported.model.cfg.height}-row model, "
          f"pre-processing {imported.preprocess}, sha256 {imported.sha256[:12]}...)")
    if imported.folded_batchnorm:
        print(f"  {len(imported.folded_batchnorm)} BatchNorm layers were folded into their convolutions "
              "in the ONNX: rebuilt as convolution + bias (the same function in eval mode); "
              "`train --init-weights` re-estimates their statistics before fine-tuning")
    if args.verify:
        md = read_metadata(args.onnx)
        hw = (int(md["sd360.input_height"]), int(md["sd360.input_width"]))
        for k, v in verify_onnx(args.onnx, imported.model, verification_inputs(hw[0], hw)).items():
            print(f"  onnxruntime (the ONNX) vs PyTorch (imported) {k}: {v:.3g}")


def _report_export(result: dict) -> None:
    print(f"wrote {result['path']} (input {result['input_hw'][0]}x{result['input_hw'][1]})")
    for k, v in result.get("parity", {}).items():
        print(f"  onnxruntime vs PyTorch {k}: {v:.3g}")


def _cmd_convert(args) -> None:
    from .convert_reference import ConversionError, convert_checkpoint
    from .export import export_weights

    weights_out = args.weights_out or str(args.out).removesuffix(".onnx") + ".pt"
    try:
        convert_checkpoint(args.checkpoint, weights_out, args.preprocess, args.dataset)
    except ConversionError as e:
        sys.exit(f"error: {e}")
    print(f"wrote {weights_out}")
    if args.out:
        _report_export(export_weights(weights_out, args.out, height=args.height, width=args.width,
                                      wrap_pad=args.wrap_pad, verify=not args.no_verify))


def _cmd_fixtures(args) -> None:
    from .fixtures import make_fixtures

    print(json.dumps(make_fixtures(args.out, args.seed), indent=2))


def _cmd_eval(args) -> None:
    from .checkpoint import load_weights
    from .evaluate import evaluate_split, warn_if_emulated_bf16

    model, record = load_weights(args.weights)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if args.device == "auto" else args.device))
    warn_if_emulated_bf16(device, args.bf16)
    model.to(device)
    metrics = evaluate_split(model, record, args.data, args.split, device, args.wrap_pad, args.bf16,
                             args.baseline, args.limit)
    text = json.dumps({"weights": args.weights, "split": args.split, **metrics}, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)


def _cmd_bench(args) -> None:
    from .bench import main as bench_main

    bench_main(args)


def _cmd_adapt(args) -> None:
    from .adapt import AdaptConfig, main
    from .export import export_weights

    values = {k: v for k, v in vars(args).items() if k != "export"}
    summary = main(_dataclass_from_arguments(AdaptConfig, values))
    if summary["stopped_early"]:
        # Not exported: a stopped run is unfinished; the same command resumes it.
        print(json.dumps(summary))
        sys.exit(130)
    if args.export:
        result = export_weights(summary["weights"], args.export)
        summary["onnx"] = result["path"]
        summary["onnx_parity"] = result.get("parity")
    print(json.dumps(summary))


def build_parser() -> argparse.ArgumentParser:
    from .train import TrainConfig

    p = argparse.ArgumentParser(prog="python -m sd360_torch", description=__doc__)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train (resumes an existing --out)")
    _add_dataclass_arguments(t, TrainConfig)
    t.set_defaults(func=_cmd_train)

    w = sub.add_parser("interpolate", help="weights between a fine-tune and its start (WiSE-FT)")
    w.add_argument("--base", required=True, help="the weights or .onnx the fine-tune started from")
    w.add_argument("--tuned", required=True, help="the fine-tuned weights (best.pt, last.pt, a weights file)")
    w.add_argument("--alpha", type=float, required=True, help="0: the base, 1: the fine-tune")
    w.add_argument("--out", required=True, help="weights file to write (.pt)")
    w.set_defaults(func=_cmd_interpolate)

    def size_args(q):
        q.add_argument("--height", type=int, help="export rows (default: the trained height)")
        q.add_argument("--width", type=int,
                       help="export columns (default: trained width + 2 * --wrap-pad)")
        q.add_argument("--wrap-pad", type=int, default=DEFAULT_WRAP_PAD,
                       help="circular padding columns per side the runtime adds (recorded in metadata)")
        q.add_argument("--no-verify", action="store_true", help="skip the onnxruntime comparison")

    e = sub.add_parser("export", help="weights file -> ONNX (opset 17) with metadata")
    e.add_argument("--weights", required=True, help="best.pt, last.pt or a converted weights file")
    e.add_argument("--out", required=True, help="output .onnx")
    e.add_argument("--preprocess", choices=PREPROCESS_MODES, help="override the recorded mode")
    e.add_argument("--dynamic-batch", action="store_true", help="symbolic batch dimension")
    e.add_argument("--keep-batchnorm", action="store_true",
                   help="keep every BatchNormalization (no folding into convolutions), so that "
                   "import-onnx recovers the weights exactly")
    size_args(e)
    e.set_defaults(func=_cmd_export)

    i = sub.add_parser("import-onnx", help="exported ONNX -> weights file (to fine-tune or re-export)")
    i.add_argument("onnx", help="a model written by `export` (its metadata rebuilds the architecture)")
    i.add_argument("-o", "--out", required=True, help="weights file to write (.pt)")
    i.add_argument("--verify", action="store_true",
                   help="run onnxruntime on the file and PyTorch on the imported weights, print the differences")
    i.set_defaults(func=_cmd_import_onnx)

    c = sub.add_parser("convert", help="reference checkpoint.tar -> weights file (+ ONNX)")
    c.add_argument("checkpoint", help="the reference implementation's checkpoint.tar")
    c.add_argument("--out", help="output .onnx (omit to write only the weights file)")
    c.add_argument("--weights-out", help="weights file (default: --out with .pt)")
    c.add_argument("--preprocess", choices=("reference", "reference_gray"), default="reference",
                   help="reference for its MP3D/SF3D weights, reference_gray for the real-world ones")
    c.add_argument("--dataset", help="provenance label, e.g. MP3D")
    size_args(c)
    c.set_defaults(func=_cmd_convert)

    f = sub.add_parser("fixtures", help="write the golden fixtures for the Rust backends")
    f.add_argument("--out", default="tests/fixtures")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=_cmd_fixtures)

    v = sub.add_parser("eval", help="paper metrics of a weights file on a dataset split")
    v.add_argument("--weights", required=True)
    v.add_argument("--data", required=True)
    v.add_argument("--split", default="test")
    v.add_argument("--wrap-pad", type=int, default=DEFAULT_WRAP_PAD)
    v.add_argument("--bf16", action="store_true")
    v.add_argument("--limit", type=int)
    v.add_argument("--baseline", type=float, help=f"metres (default: recorded, else {DEFAULT_BASELINE_M})")
    v.add_argument("--device", default="auto")
    v.add_argument("--json", help="also write the metrics here")
    v.set_defaults(func=_cmd_eval)

    from .bench import ENGINES

    b = sub.add_parser("bench", help="time the model in PyTorch (fp32, bf16) and onnxruntime",
                       description="Time the seeded full model at each height (graph input "
                       "H x (2H + 64)), each engine in its own child process; --threads (before "
                       "`bench`) applies to every engine. `sd360 bench` runs this.")
    b.add_argument("--sizes", default="256,512", help="model heights, comma-separated")
    b.add_argument("--runs", type=int, default=3, help="timed runs per engine (after the warm-up)")
    b.add_argument("--warmup", type=int, default=1, help="untimed runs first")
    b.add_argument("--seed", type=int, default=0, help="weights and inputs")
    b.add_argument("--cache", default="target/bench", help="folder of the exported models")
    b.add_argument("--engines", default=",".join(ENGINES), help=f"some of {','.join(ENGINES)}")
    b.add_argument("--width-div", type=int, default=1, help="scaled variant (tests): widths / this")
    b.add_argument("--max-blocks", type=int, help="scaled variant (tests): blocks per layer")
    b.add_argument("--tame-passes", type=int, default=2, help="train-mode passes that set the BN statistics")
    b.add_argument("--prepare-only", action="store_true", help="only build/export the models")
    b.add_argument("--json", help="write the report here")
    b.set_defaults(func=_cmd_bench)

    from .adapt import AdaptConfig

    a = sub.add_parser("adapt", help="fine-tune to a rig from its unlabeled pairs (self-supervised)")
    _add_dataclass_arguments(a, AdaptConfig)
    a.add_argument("--export", help="also export the adapted model to this .onnx")
    a.set_defaults(func=_cmd_adapt)
    return p


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    args.func(args)


if __name__ == "__main__":
    main()
