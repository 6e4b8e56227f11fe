"""scripts/compare_models.py on earlier runs' numbers (no model evaluated): the table's changes
against the reference, and the refusals that keep rows comparable."""
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "compare_models.py"
SPLITS = ["photographic val", "procedural val"]


def metrics(scale, images):
    return {"disp_mae": 1.0 * scale, "disp_rmse": 2.0 * scale, "depth_mae": 0.5 * scale,
            "depth_rmse": 0.8 * scale, "images": images}


def write(path, label, scale, images=100):
    path.write_text(json.dumps({label: {s: metrics(scale, images) for s in SPLITS}}))
    return path


def run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), "--splits", "choice", *map(str, args)],
                          capture_output=True, text=True)


def test_the_table_gives_each_model_against_the_first(tmp_path):
    a, b = write(tmp_path / "a.json", "shipped", 1.0), write(tmp_path / "b.json", "new", 0.85)
    out = run("--earlier", a, "--earlier", b)
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line.startswith("| photographic val")]
    assert rows == ["| photographic val (100) | shipped | 1.000 | 2.000 | 0.500 | 0.800 |",
                    "| photographic val (100) | new | 0.850 (-15 %) | 1.700 (-15 %) | 0.425 (-15 %) "
                    "| 0.680 (-15 %) |"]


def test_different_pair_counts_and_repeated_labels_are_refused(tmp_path):
    a = write(tmp_path / "a.json", "shipped", 1.0)
    fewer = write(tmp_path / "b.json", "new", 0.9, images=10)
    out = run("--earlier", a, "--earlier", fewer)
    assert out.returncode != 0 and "different numbers of pairs" in out.stderr, out.stderr
    out = run("--earlier", a, "--earlier", a)
    assert out.returncode != 0 and "'shipped' is there twice" in out.stderr, out.stderr
    out = run("--earlier", tmp_path / "missing.json")
    assert out.returncode != 0 and "missing.json: no such file" in out.stderr, out.stderr
    out = run("x=" + str(tmp_path / "none.pt"))
    assert out.returncode != 0 and "none.pt: no such weights file" in out.stderr, out.stderr
