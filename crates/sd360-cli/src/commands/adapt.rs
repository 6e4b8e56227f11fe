//! `sd360 adapt`: the self-supervised adaptation lives in the Python trainer (python-export,
//! PyTorch); this command finds a Python that has it, runs it and its export, and reports.

use super::has_extension;
use crate::args::AdaptArgs;
use crate::model_source::DEFAULT_MODEL;
use anyhow::{bail, Context, Result};
use sd360_core::serde_json;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const SETUP_HINT: &str = "sd360 adapt runs the Python trainer: Python 3 with the packages of \
python-export/requirements.txt (PyTorch, onnx, onnxruntime, ...) and the sd360_torch package. In a \
checkout `bash scripts/setup.sh` makes .venv with all of it, which is then found by itself; \
elsewhere: python3 -m venv venv && venv/bin/pip install -r python-export/requirements.txt \
./python-export, then --python venv/bin/python (or SD360_PYTHON)";

pub fn adapt(a: &AdaptArgs) -> Result<()> {
    if !has_extension(&a.output, "onnx") {
        bail!("{}: the adapted model is written as .onnx", a.output.display());
    }
    sd360_core::io::check_writable(&a.output)?;
    for d in [&a.top_dir, &a.bottom_dir] {
        if !d.is_dir() {
            bail!("{}: not a folder", d.display());
        }
    }
    if let Some(m) = &a.model {
        sd360_core::model::Model::from_path(m)?;
    }
    if let Some(d) = a.labelled.as_ref().filter(|d| d.as_os_str() != "auto") {
        if !d.join("train").join("disp_up").is_dir() {
            bail!("--labelled {}: no train/disp_up in it (a folder written by sd360 synth --split train)", d.display());
        }
    }
    let python = Python::find(a.python.as_deref())?;
    python.check()?;
    let run_dir = a.run_dir.clone().unwrap_or_else(|| a.output.with_extension("adapt"));
    std::fs::create_dir_all(&run_dir).with_context(|| format!("{}: cannot create", run_dir.display()))?;
    let init = match &a.model {
        Some(m) => m.clone(),
        None => {
            let p = run_dir.join("start.onnx");
            if std::fs::read(&p).ok().as_deref() != Some(DEFAULT_MODEL) {
                sd360_core::io::write_atomic(&p, |w| w.write_all(DEFAULT_MODEL))?;
            }
            p
        }
    };
    let matcher_dir = if a.matcher { Some(matcher_maps(a, &run_dir)?) } else { None };
    let labelled = match &a.labelled {
        Some(d) if d.as_os_str() == "auto" => Some(render_labelled(&init, &run_dir)?),
        other => other.clone(),
    };
    let exported = run_dir.join("adapted.onnx");
    let mut cmd = python.command();
    cmd.args(["-m", "sd360_torch"]);
    if let Some(t) = a.threads {
        cmd.args(["--threads", &t.to_string()]);
    }
    cmd.arg("adapt")
        .arg("--top-dir")
        .arg(&a.top_dir)
        .arg("--bottom-dir")
        .arg(&a.bottom_dir)
        .arg("--init")
        .arg(&init)
        .arg("--out")
        .arg(&run_dir)
        .args(["--steps", &a.steps.to_string()])
        .args(["--lr", &a.lr.to_string(), "--batch-size", &a.batch_size.to_string()])
        .args(["--crop-width", &a.crop_width.to_string()])
        .arg("--export")
        .arg(&exported);
    if let Some(b) = a.baseline {
        cmd.args(["--baseline", &b.to_string()]);
    }
    if let Some(d) = &matcher_dir {
        cmd.arg("--matcher-dir").arg(d);
    }
    if let Some(d) = &labelled {
        cmd.arg("--labelled-data").arg(d);
    }
    if a.bf16 {
        cmd.arg("--bf16");
    }
    // Ctrl-C reaches the Python run too, which checkpoints and stops; wait for it.
    let _ = ctrlc::set_handler(|| {});
    let out = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("{}: cannot run", python.exe.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: Option<serde_json::Value> = stdout.lines().rev().find_map(|l| serde_json::from_str(l).ok());
    if out.status.code() == Some(crate::stop::EXIT_NOW) || summary.as_ref().is_some_and(|s| s["stopped_early"] == true) {
        bail!("stopped after {} steps; the same command resumes from {}", summary.map_or("some".into(), |s| s["steps"].to_string()), run_dir.display());
    }
    if !out.status.success() {
        bail!("the Python adaptation failed ({}; its messages are above)", out.status);
    }
    let summary = summary.context("the Python adaptation printed no summary")?;
    sd360_core::model::Model::from_path(&exported).context("the exported model")?;
    if std::fs::rename(&exported, &a.output).is_err() {
        let bytes = std::fs::read(&exported).with_context(|| exported.display().to_string())?;
        sd360_core::io::write_atomic(&a.output, |w| w.write_all(&bytes))?;
    }
    let ratio = |k: &str| summary[k].as_f64().map_or("-".into(), |v| format!("{v:.3}"));
    let held = summary["held_back"].as_array().map_or(0, Vec::len);
    println!(
        "adapted in {} steps; photometric ratio on {held} held-back pairs {} -> {} (lower explains more; \
         SPEC section 5); wrote {}",
        summary["steps"],
        ratio("photometric_ratio_before"),
        ratio("photometric_ratio_after"),
        a.output.display()
    );
    Ok(())
}

/// The matcher's disparity and confidence for every pair, in `RUN/matcher` (this binary's own
/// directory mode, so a resumed run keeps the maps already there).
fn matcher_maps(a: &AdaptArgs, run_dir: &Path) -> Result<PathBuf> {
    let dir = run_dir.join("matcher");
    eprintln!("sd360 adapt: the matcher's maps of the pairs, in {}", dir.display());
    run_this_program("the matcher on the pairs", |cmd| {
        cmd.args(["infer", "--method", "sgm", "--rig", "auto", "--outputs", "disparity,confidence"])
            .args(["--format", "npy", "--skip-existing", "--top-dir"])
            .arg(&a.top_dir)
            .arg("--bottom-dir")
            .arg(&a.bottom_dir)
            .arg("--out-dir")
            .arg(&dir);
        if let Some(t) = a.threads {
            cmd.args(["--threads", &t.to_string()]);
        }
    })?;
    Ok(dir)
}

/// Rooms of this binary's own renderer (the default model's domain) with their ground truth, at
/// the starting model's size, in `RUN/labelled` (a resumed run keeps those already rendered).
fn render_labelled(init: &Path, run_dir: &Path) -> Result<PathBuf> {
    const ROOMS: u32 = 200;
    let height = sd360_core::model::Model::from_path(init)?.info.trained_height;
    let dir = run_dir.join("labelled");
    eprintln!("sd360 adapt: {ROOMS} labelled rooms at {height} rows, in {}", dir.display());
    run_this_program("the renderer of the labelled pairs", |cmd| {
        cmd.arg("synth")
            .arg("--out")
            .arg(&dir)
            .args(["--split", "train", "--count", &ROOMS.to_string(), "--height", &height.to_string()])
            .args(["--seed", "17"]);
    })?;
    Ok(dir)
}

/// Runs another command of this binary (`args` adds its arguments) to the end; its messages go
/// straight to the terminal.
fn run_this_program(what: &str, args: impl FnOnce(&mut Command)) -> Result<()> {
    let exe = std::env::current_exe().with_context(|| format!("cannot find this program to run {what}"))?;
    let mut cmd = Command::new(exe);
    args(&mut cmd);
    let status = cmd.status().with_context(|| format!("cannot run {what}"))?;
    if !status.success() {
        bail!("{what} failed ({status}; its messages are above)");
    }
    Ok(())
}

/// A Python interpreter and the PYTHONPATH that makes `sd360_torch` importable from a checkout.
struct Python {
    exe: PathBuf,
    package_dir: Option<PathBuf>,
}

impl Python {
    /// `--python`, else `$SD360_PYTHON`, else the checkout's `.venv` (the checkout found above the
    /// binary or the working folder), else `python3`.
    fn find(given: Option<&Path>) -> Result<Self> {
        let checkout = checkout();
        let package_dir = checkout.as_ref().map(|c| c.join("python-export"));
        let exe = match (given, std::env::var_os("SD360_PYTHON")) {
            (Some(p), _) => p.to_path_buf(),
            (None, Some(p)) => PathBuf::from(p),
            (None, None) => match checkout.map(|c| c.join(".venv/bin/python")) {
                Some(v) if v.is_file() => v,
                _ => PathBuf::from("python3"),
            },
        };
        Ok(Python { exe, package_dir })
    }

    fn command(&self) -> Command {
        let mut cmd = Command::new(&self.exe);
        if let Some(dir) = &self.package_dir {
            let mut path = OsString::from(dir);
            if let Some(old) = std::env::var_os("PYTHONPATH") {
                path.push(":");
                path.push(old);
            }
            cmd.env("PYTHONPATH", path);
        }
        cmd
    }

    /// Fails with what to install unless the interpreter imports what the adaptation needs.
    fn check(&self) -> Result<()> {
        let probe = self
            .command()
            .args(["-c", "import torch, onnx, onnxruntime, sd360_torch.adapt"])
            .stdin(Stdio::null())
            .output();
        match probe {
            Err(e) => bail!("{}: cannot run ({e}). {SETUP_HINT}", self.exe.display()),
            Ok(o) if !o.status.success() => {
                let err = String::from_utf8_lossy(&o.stderr);
                let last = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim();
                bail!("{}: {last}. {SETUP_HINT}", self.exe.display())
            }
            Ok(_) => Ok(()),
        }
    }
}

/// The sd360 checkout this binary was built in or is run from: a folder holding
/// `python-export/sd360_torch`.
fn checkout() -> Option<PathBuf> {
    let is_checkout = |d: &Path| d.join("python-export/sd360_torch/adapt.py").is_file();
    let exe = std::env::current_exe().ok().and_then(|p| p.canonicalize().ok());
    let cwd = std::env::current_dir().ok();
    exe.iter()
        .chain(cwd.iter())
        .flat_map(|p| p.ancestors())
        .find(|d| is_checkout(d))
        .map(Path::to_path_buf)
}
