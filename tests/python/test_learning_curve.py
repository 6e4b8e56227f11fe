"""scripts/learning_curve.py on a made-up trainer log: the SVG parses and holds what the log says."""
import importlib.util
import json
import pathlib
import xml.etree.ElementTree as ET

ROOT = pathlib.Path(__file__).resolve().parents[2]
SVG = "{http://www.w3.org/2000/svg}"


def load_script():
    spec = importlib.util.spec_from_file_location("learning_curve", ROOT / "scripts" / "learning_curve.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_log(path):
    rows = [{"event": "start", "global_step": 0}]
    for step in range(10, 1510, 10):
        rows.append({"event": "train", "global_step": step, "samples_seen": 2 * step,
                     "loss": 1.0 / step ** 0.5, "lr": 1e-3 if step <= 1000 else 1e-4})
        if step % 250 == 0:
            rows.append({"event": "val", "global_step": step, "samples_seen": 2 * step,
                         "disp_mae": 2.0 - step / 1000, "disp_rmse": 3.0, "depth_mae": 0.5,
                         "depth_rmse": 1.0 - step / 3000, "images": 16})
    # a resumed run repeats step 750 after its checkpoint: the later record must win
    rows.append({"event": "val", "global_step": 750, "samples_seen": 1500, "disp_mae": 1.0,
                 "disp_rmse": 3.0, "depth_mae": 0.5, "depth_rmse": 0.2, "images": 16})
    rows.append({"event": "stop", "best": {"metric": "depth_rmse", "value": 0.2, "step": 750}})
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")


def test_the_curve_shows_the_log(tmp_path):
    lc = load_script()
    log = tmp_path / "metrics.jsonl"
    write_log(log)
    val, train, changes, best = lc.read_log(log)
    assert [r["global_step"] for r in val] == [250, 500, 750, 1000, 1250, 1500]
    assert val[2]["depth_rmse"] == 0.2
    assert changes == [(2020, 1e-4)]
    assert best["step"] == 750
    loss = lc.windowed_loss(train)  # the window holding step 1500 alone has too few steps
    assert len(loss) == 3 and all(a[1] > b[1] for a, b in zip(loss, loss[1:]))

    root = ET.fromstring(lc.render(log, x_max=4000))
    lines = root.findall(f"{SVG}polyline")
    assert len(lines) == 4  # loss, disparity MAE, depth MAE and RMSE
    assert len(lines[1].get("points").split()) == 6
    assert len(root.findall(f"{SVG}circle")) == 3  # the best step on each validation series
    texts = [t.text for t in root.iter(f"{SVG}text")]
    assert "lr 0.0001" in texts and "4,000" in texts
