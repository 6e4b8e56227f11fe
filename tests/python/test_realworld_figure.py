"""scripts/realworld_figure.py: models side by side and the photometric ratio table, read from
what `sd360 infer --photometric` printed (the tiny fixture model twice, and the matcher)."""
import pathlib
import re
import subprocess
import sys

from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[2]

TINY = ROOT / "tests" / "fixtures" / "tiny.onnx"
SCRIPT = ROOT / "scripts" / "realworld_figure.py"


def test_two_networks_and_the_matcher_side_by_side(sd360, sd360_bin, tmp_path):
    sd360("synth", "--out", tmp_path / "d", "--count", 2, "--height", 64, "--split", "test", "--samples", 1)
    split = tmp_path / "d" / "test"
    out = tmp_path / "sheet.png"
    args = [sys.executable, SCRIPT, split / "image_up", split / "image_down", "-o", out,
            "--sd360", sd360_bin, "--threads", 1, "--width", 64, "--methods", "network,sgm",
            "--network", f"old={TINY}", "--network", f"new={TINY}"]
    proc = subprocess.run(list(map(str, args)), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    # top | old | new | sgm depth | sgm confidence, one row of 64 x 32 panels per pair
    assert Image.open(out).size == (5 * 64, 2 * 32)

    # The ratios sd360 printed, per column (the lines come after each column's "== label" header).
    printed, column = {}, None
    for line in proc.stdout.splitlines():
        if line.startswith("== "):
            column = line[3:].split(":")[0]
        m = re.match(r"^(\S+): photometric ratio ([0-9.]+) \(best constant disparity [0-9.]+°: ([0-9.]+)\)$", line)
        if m:
            printed.setdefault(column, {})[m[1].removesuffix(".png")] = (m[2], m[3])
    assert set(printed) == {"old", "new", "sgm"} and all(len(v) == 2 for v in printed.values())
    table = {row.split(" | ")[0].strip("| "): row.strip("| ").split(" | ")[1:]
             for row in proc.stdout.splitlines() if row.startswith("| ") and "---" not in row}
    assert table["pair"] == ["0", "1", "mean"]
    for column, by_pair in printed.items():
        cells = table[column]
        assert cells[:2] == [by_pair["0"][0], by_pair["1"][0]]
        assert abs(float(cells[2]) - (float(cells[0]) + float(cells[1])) / 2) < 1.5e-3
    assert table["best constant disparity"][:2] == [printed["sgm"]["0"][1], printed["sgm"]["1"][1]]
    assert table["old"] == table["new"]  # the same model twice
    assert table["sgm"] != table["old"]


def test_a_malformed_network_is_refused(sd360_bin, tmp_path):
    args = [sys.executable, SCRIPT, tmp_path, tmp_path, "--sd360", sd360_bin, "--network", "no-label"]
    proc = subprocess.run(list(map(str, args)), capture_output=True, text=True)
    assert proc.returncode != 0 and "LABEL=MODEL" in proc.stderr
