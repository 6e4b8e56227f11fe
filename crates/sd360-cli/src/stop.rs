//! Stopping directory mode on a signal. The first Ctrl-C (SIGTERM, SIGHUP) asks the loop to stop
//! after the pair in flight (each output is written whole or not at all); a second one stops at
//! once, after removing that pair's temporary files and, unless all are there, its outputs, so no
//! pair is left with only some of its outputs.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Exit status after a second signal (128 + SIGINT, as shells report an interrupted command).
pub const EXIT_NOW: i32 = 130;

#[derive(Clone)]
pub struct Stop {
    requested: Arc<AtomicBool>,
    in_flight: Arc<Mutex<Vec<PathBuf>>>,
}

impl Stop {
    /// Installs the handler; a process has one (tests run one command per process).
    pub fn install() -> Self {
        let stop = Stop { requested: Arc::default(), in_flight: Arc::default() };
        let handler = stop.clone();
        let _ = ctrlc::set_handler(move || {
            if handler.requested.swap(true, Ordering::SeqCst) {
                let removed = handler.remove_in_flight();
                eprintln!("\nsd360: stopped at once by a second signal{removed}; --skip-existing resumes");
                std::process::exit(EXIT_NOW);
            }
            eprintln!("\nsd360: stopping after the pair in flight (a second signal stops at once)");
        });
        stop
    }

    pub fn requested(&self) -> bool {
        self.requested.load(Ordering::SeqCst)
    }

    /// The outputs of the pair being computed, removed by a second signal.
    pub fn set_in_flight(&self, outputs: Vec<PathBuf>) {
        *self.in_flight.lock().unwrap_or_else(|p| p.into_inner()) = outputs;
    }

    fn remove_in_flight(&self) -> String {
        let outputs = self.in_flight.lock().unwrap_or_else(|p| p.into_inner()).clone();
        for out in &outputs {
            sd360_core::io::remove_temporaries(out);
        }
        // A pair whose last output has just been written is whole: it stays.
        if all_written(&outputs) {
            return String::new();
        }
        let mut removed = 0;
        for out in &outputs {
            removed += usize::from(std::fs::remove_file(out).is_ok());
        }
        match removed {
            0 => String::new(),
            n => format!(" ({n} finished outputs of the pair in flight removed)"),
        }
    }
}

/// Whether every output is there as a non-empty file.
pub fn all_written(outputs: &[impl AsRef<Path>]) -> bool {
    outputs.iter().all(|p| p.as_ref().metadata().is_ok_and(|m| m.is_file() && m.len() > 0))
}
