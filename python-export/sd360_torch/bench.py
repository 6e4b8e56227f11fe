"""Inference benchmark of the network: PyTorch fp32, PyTorch bf16 autocast and onnxruntime.

`python -m sd360_torch bench --sizes 256,512` builds the paper model (SPEC section 2) at each
height from a seed, with BatchNorm statistics tamed as for the golden fixtures (the softmax is not
saturated and no denormals appear; timings do not depend on the weight values otherwise), exports
it to ONNX with the standard 32-column wrap padding (graph input H x (2H + 64)) into a cache folder
and times every engine on the same inputs. Each engine runs in its own child process (warm-up
runs, then timed runs) and reports its own peak resident memory (VmHWM), so engines do not
inflate each other's peaks. `sd360 bench` calls this to export the models and to time the Python
engines next to its own backends.

Cache layout (reused while seed, config and torch version match; `meta.json` is written last):
    <cache>/<tag>-h<H>-seed<S>/{model.onnx, weights.pt, inputs.npz, meta.json}
with tag `paper` for the full model (`div<k>-b<m>` for scaled variants).

This module imports only the standard library at the top: the onnxruntime worker runs it as a
script and must not pay for importing torch in its peak memory.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH_FORMAT = "sd360-bench-python-v1"
ENGINES = ("torch_fp32", "torch_bf16", "onnxruntime")
# Timed only where PyTorch sees a CUDA device: the reference for the wgpu backend on the same card.
CUDA_ENGINE = "torch_cuda"
BASELINE_ENGINE = "torch_fp32"


def vm_hwm_mib() -> float | None:
    """Peak resident memory of this process so far (Linux VmHWM), MiB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except Exception:
        return None


def config_tag(width_div: int = 1, max_blocks: int | None = None) -> str:
    return "paper" if width_div == 1 and max_blocks is None else f"div{width_div}-b{max_blocks or 0}"


def model_dir(cache: str | Path, height: int, seed: int, tag: str = "paper") -> Path:
    return Path(cache) / f"{tag}-h{height}-seed{seed}"


def summary(times: list[float]) -> dict:
    return {"times_s": times, "median_s": statistics.median(times), "min_s": min(times),
            "max_s": max(times)}


# ---------------------------------------------------------------------------------------------
# Models (torch needed)


def prepare(height: int, seed: int, cache: str | Path, *, width_div: int = 1,
            max_blocks: int | None = None, wrap_pad: int = 32, tame_passes: int = 2,
            log=print) -> dict:
    """Build (or reuse from the cache) the seeded model at `height`: weights, ONNX, inputs."""
    import numpy as np
    import torch

    from .checkpoint import atomic_save, weights_record
    from .config import ModelConfig
    from .export import build_metadata, export_onnx, verification_inputs
    from .fixtures import tame_batchnorm
    from .model import SD360Net, count_parameters

    cfg = (ModelConfig.paper(height) if config_tag(width_div, max_blocks) == "paper"
           else ModelConfig.scaled(width_div, max_blocks, height=height))
    trained_hw = (height, 2 * height)
    input_hw = (height, 2 * height + 2 * wrap_pad)
    d = model_dir(cache, height, seed, config_tag(width_div, max_blocks))
    want = {"format": BENCH_FORMAT, "config": cfg.to_dict(), "seed": seed,
            "trained_hw": list(trained_hw), "input_hw": list(input_hw), "wrap_pad": wrap_pad,
            "tame_passes": tame_passes, "torch": torch.__version__}
    meta_path = d / "meta.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if {k: meta.get(k) for k in want} == want and all(
                (d / f).exists() for f in ("model.onnx", "weights.pt", "inputs.npz")):
            return {**meta, "dir": str(d), "cached": True}
    d.mkdir(parents=True, exist_ok=True)
    meta_path.unlink(missing_ok=True)
    t0 = time.perf_counter()
    log(f"bench: building the {height}-row model (seed {seed}) in {d}")
    torch.manual_seed(seed)
    model = SD360Net(cfg)
    as_tensors = lambda x: tuple(torch.tensor(x[k]) for k in ("top", "bottom", "polar"))
    calib = [as_tensors(verification_inputs(height, input_hw, seed=seed + 1 + k))
             for k in range(tame_passes)]
    tame_batchnorm(model, calib)
    provenance = {"dataset": f"none: benchmark model, untrained weights (seed {seed}), BatchNorm "
                             f"statistics tamed on {tame_passes} random inputs",
                  "epochs_completed": 0, "samples_seen": 0}
    atomic_save(weights_record(model, "ours", trained_hw, provenance=provenance), d / "weights.pt")
    log(f"bench: exporting {d / 'model.onnx'} (input {input_hw[0]}x{input_hw[1]})")
    metadata = build_metadata(cfg, preprocess="ours", trained_hw=trained_hw, input_hw=input_hw,
                              wrap_pad=wrap_pad, baseline=0.2, provenance=provenance)
    tmp_onnx = d / "model.onnx.tmp"
    export_onnx(model, tmp_onnx, input_hw=input_hw, metadata=metadata)
    os.replace(tmp_onnx, d / "model.onnx")
    inputs = verification_inputs(height, input_hw, seed=seed)
    with open(d / "inputs.npz.tmp", "wb") as f:
        np.savez(f, **inputs)
    os.replace(d / "inputs.npz.tmp", d / "inputs.npz")
    meta = {**want, "parameters": count_parameters(model), "onnx": str(d / "model.onnx"),
            "weights": str(d / "weights.pt"), "build_s": time.perf_counter() - t0}
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    return {**meta, "dir": str(d), "cached": False}


# ---------------------------------------------------------------------------------------------
# One engine in this process (run by the orchestrator as a child: `python bench.py --worker ...`)


def worker(engine: str, directory: str | Path, runs: int, warmup: int, threads: int,
           out_npy: str | None = None) -> dict:
    import numpy as np

    d = Path(directory)
    arrays = dict(np.load(d / "inputs.npz"))
    h, w = arrays["top"].shape[-2:]
    tag = f"{engine} {h}x{w}"
    if engine == CUDA_ENGINE:
        import torch

        from sd360_torch.checkpoint import load_weights

        model, _ = load_weights(d / "weights.pt")
        model = model.cuda().eval()
        args = tuple(torch.from_numpy(arrays[k]).cuda() for k in ("top", "bottom", "polar"))

        def run():
            with torch.inference_mode():
                disp, _cost = model(*args, return_cost=True)
                out = disp.float().cpu().numpy()  # the copy back waits for the GPU
            return out

        label = f"PyTorch {torch.__version__} CUDA fp32 on {torch.cuda.get_device_name()}"
        used_threads = None
    elif engine in ("torch_fp32", "torch_bf16"):
        import contextlib

        import torch

        from sd360_torch.checkpoint import load_weights

        if threads:
            torch.set_num_threads(threads)
        model, _ = load_weights(d / "weights.pt")
        args = tuple(torch.from_numpy(arrays[k]) for k in ("top", "bottom", "polar"))
        autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if engine == "torch_bf16" \
            else contextlib.nullcontext

        def run():
            with torch.inference_mode(), autocast():
                disp, cost = model(*args, return_cost=True)
            return disp.float().numpy()

        label = f"PyTorch {torch.__version__} {'bf16 autocast' if engine == 'torch_bf16' else 'fp32'}, " \
                f"{torch.get_num_threads()} threads"
        used_threads = torch.get_num_threads()
    elif engine == "onnxruntime":
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads  # 0: onnxruntime's default
        sess = ort.InferenceSession(str(d / "model.onnx"), opts, providers=["CPUExecutionProvider"])

        def run():
            disp, _cost = sess.run(["disparity", "cost"], arrays)
            return disp

        label = f"onnxruntime {ort.__version__} CPU EP, " + (f"{threads} threads" if threads else "default threads")
        used_threads = threads or None
    else:
        raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES + (CUDA_ENGINE,)}")

    rss_setup = vm_hwm_mib()
    disp = None
    for i in range(warmup):
        t0 = time.perf_counter()
        disp = run()
        print(f"{tag}: warm-up {i + 1}/{warmup} {time.perf_counter() - t0:.2f} s", file=sys.stderr, flush=True)
    times = []
    for i in range(runs):
        t0 = time.perf_counter()
        disp = run()
        times.append(time.perf_counter() - t0)
        print(f"{tag}: run {i + 1}/{runs} {times[-1]:.2f} s", file=sys.stderr, flush=True)
    peak = vm_hwm_mib()
    if out_npy:
        np.save(out_npy, np.ascontiguousarray(disp, dtype=np.float32))
    return {"engine": engine, "label": label, "threads": used_threads, "input_hw": [int(h), int(w)],
            **summary(times), "warmup": warmup, "rss_setup_mib": rss_setup, "peak_mib": peak}


def _worker_main(argv: list[str]) -> None:
    import argparse

    p = argparse.ArgumentParser(prog="bench.py --worker")
    p.add_argument("--worker", action="store_true", required=True)
    p.add_argument("--engine", choices=ENGINES + (CUDA_ENGINE,), required=True)
    p.add_argument("--dir", required=True)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--out-npy")
    a = p.parse_args(argv)
    result = worker(a.engine, a.dir, a.runs, a.warmup, a.threads, a.out_npy)
    print(json.dumps(result), flush=True)


# ---------------------------------------------------------------------------------------------
# The orchestrator: `python -m sd360_torch bench`


def _run_child(engine: str, directory: str, runs: int, warmup: int, threads: int, out_npy: str) -> dict:
    package_parent = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([package_parent] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--engine", engine, "--dir", directory,
           "--runs", str(runs), "--warmup", str(warmup), "--threads", str(threads), "--out-npy", out_npy]
    proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)
    lines = [l for l in proc.stdout.splitlines() if l.strip()]
    if proc.returncode != 0 or not lines:
        return {"engine": engine, "error": f"worker exited with status {proc.returncode}"}
    return json.loads(lines[-1])


def _parity(got, ref) -> dict:
    import numpy as np

    diff = np.abs(got.astype(np.float64) - ref.astype(np.float64)).ravel()
    return {"median_abs_deg": float(np.median(diff)), "q999_abs_deg": float(np.quantile(diff, 0.999)),
            "max_abs_deg": float(diff.max())}


def run_bench(sizes: list[int], *, runs: int = 3, warmup: int = 1, seed: int = 0,
              cache: str | Path = "target/bench", engines: tuple[str, ...] = ENGINES, threads: int = 0,
              width_div: int = 1, max_blocks: int | None = None, tame_passes: int = 2,
              prepare_only: bool = False) -> dict:
    import tempfile

    import numpy as np
    import onnxruntime
    import torch

    log = lambda s: print(s, file=sys.stderr, flush=True)
    if runs < 1 or warmup < 0:
        raise ValueError("need runs >= 1 and warmup >= 0")
    skipped = []
    if engines == ENGINES:
        from sd360_torch.evaluate import native_bf16

        if not native_bf16(torch.device("cpu")):
            # Asked for by name it still runs; by default it would take most of the run's time.
            engines = tuple(e for e in engines if e != "torch_bf16")
            skipped.append({"engine": "torch_bf16",
                            "reason": "this CPU has no bfloat16 units (PyTorch's CPU capability: "
                                      f"{torch.backends.cpu.get_cpu_capability()}); emulated, it is "
                                      "tens of times slower than fp32 (--engines torch_bf16 runs it)"})
        if torch.cuda.is_available():
            engines = engines + (CUDA_ENGINE,)
    models, results = [], []
    for h in sizes:
        models.append(prepare(h, seed, cache, width_div=width_div, max_blocks=max_blocks,
                              tame_passes=tame_passes, log=log))
    if not prepare_only:
        with tempfile.TemporaryDirectory(prefix="sd360-bench-") as tmp:
            for m in models:
                outs = {}
                for engine in engines:
                    npy = str(Path(tmp) / f"{engine}-{m['trained_hw'][0]}.npy")
                    r = _run_child(engine, m["dir"], runs, warmup, threads, npy)
                    r["height"] = m["trained_hw"][0]
                    if "error" not in r:
                        outs[engine] = np.load(npy)
                    results.append(r)
                if BASELINE_ENGINE in outs:
                    ref = outs[BASELINE_ENGINE]
                    for r in results:
                        if r["height"] == m["trained_hw"][0] and r["engine"] in outs:
                            r["disparity"] = {"mean_deg": float(outs[r["engine"]].mean()),
                                              "std_deg": float(outs[r["engine"]].std())}
                            if r["engine"] != BASELINE_ENGINE:
                                r["disparity_vs_" + BASELINE_ENGINE] = _parity(outs[r["engine"]], ref)
        for m in models:
            base = next((r for r in results if r["height"] == m["trained_hw"][0]
                         and r["engine"] == BASELINE_ENGINE and "error" not in r), None)
            for r in results:
                if base and r["height"] == m["trained_hw"][0] and "error" not in r:
                    r["time_ratio"] = r["median_s"] / base["median_s"]
                    r["peak_ratio"] = (r["peak_mib"] / base["peak_mib"]) if r["peak_mib"] and base["peak_mib"] else None
    return {"format": BENCH_FORMAT, "torch": torch.__version__, "onnxruntime": onnxruntime.__version__,
            "numpy": np.__version__, "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "runs": runs, "warmup": warmup, "seed": seed, "threads": threads or None,
            "baseline": BASELINE_ENGINE, "models": models, "results": results, "skipped": skipped}


def print_table(report: dict, file=None) -> None:
    file = file or sys.stdout
    print(f"{'size':>10} {'engine':<44} {'median s':>9} {'min-max s':>15} {'peak MiB':>9} {'time/fp32':>9}",
          file=file)
    for r in report["results"]:
        h = r["height"]
        if "error" in r:
            print(f"{h:>10} {r['engine']:<44} error: {r['error']}", file=file)
            continue
        ratio = f"{r['time_ratio']:.2f}" if r.get("time_ratio") is not None else "-"
        print(f"{h:>4}x{r['input_hw'][1]:<5} {r['label'][:44]:<44} {r['median_s']:>9.3f} "
              f"{r['min_s']:>7.3f}-{r['max_s']:<7.3f} {r['peak_mib'] or 0:>9.0f} {ratio:>9}", file=file)
    for sk in report.get("skipped", []):
        print(f"skipped {sk['engine']}: {sk['reason']}", file=file)


def main(args) -> None:
    """The `bench` subcommand of `python -m sd360_torch` (argparse namespace from __main__)."""
    sizes = [int(s) for s in str(args.sizes).split(",") if s.strip()]
    engines = tuple(e.strip() for e in args.engines.split(",") if e.strip())
    unknown = set(engines) - set(ENGINES)
    if unknown:
        sys.exit(f"error: unknown engines {sorted(unknown)}; expected some of {ENGINES}")
    report = run_bench(sizes, runs=args.runs, warmup=args.warmup, seed=args.seed, cache=args.cache,
                       engines=engines, threads=args.threads or 0, width_div=args.width_div,
                       max_blocks=args.max_blocks, tame_passes=args.tame_passes,
                       prepare_only=args.prepare_only)
    text = json.dumps(report, indent=2)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    if args.prepare_only:
        for m in report["models"]:
            print(f"{m['onnx']} ({'cached' if m['cached'] else 'built'}, input {m['input_hw'][0]}x{m['input_hw'][1]})")
    else:
        print_table(report)


if __name__ == "__main__":
    # A worker child: drop this file's folder from the path (its module names, such as `config`
    # or `data`, must not shadow anything) before importing numpy or an engine.
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    _worker_main(sys.argv[1:])
