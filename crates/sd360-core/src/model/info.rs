//! What an sd360 model file says about itself (its ONNX `metadata_props`, keys `sd360.*`, written by
//! `python-export`): the sizes it runs at, the pre-processing it expects, its rig and provenance.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::Path;

/// The only layout of `sd360.*` keys this build reads.
pub const FORMAT_VERSION: &str = "1";

/// Colour convention of the network input (SPEC section 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preprocess {
    /// RGB in [0, 1], then ImageNet mean/std.
    Ours,
    /// The reference code's quirk: ImageNet mean/std applied to 0..255 values.
    Reference,
    /// The reference's real-world weights: grey 0..255 in all three channels, not normalised.
    ReferenceGray,
}

impl Preprocess {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "ours" => Some(Self::Ours),
            "reference" => Some(Self::Reference),
            "reference_gray" => Some(Self::ReferenceGray),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::Reference => "reference",
            Self::ReferenceGray => "reference_gray",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Rows the model was trained at; its shift filter ties it to them, so inputs are resized.
    pub trained_height: usize,
    pub trained_width: usize,
    /// The graph's fixed input size: trained size plus `wrap_pad` columns on each side.
    pub input_height: usize,
    pub input_width: usize,
    pub wrap_pad: usize,
    pub preprocess: Preprocess,
    pub max_disparity_deg: f64,
    pub num_levels: usize,
    pub num_bins: usize,
    pub baseline_m: f64,
    /// Architecture (channel widths, block counts) as exported, JSON.
    pub config: serde_json::Value,
    /// Where the weights come from: dataset, epochs, metrics. JSON.
    pub provenance: serde_json::Value,
}

impl ModelInfo {
    /// Reads the metadata of a model file; `path` only names the file in errors.
    pub fn from_properties(path: &Path, props: &HashMap<String, String>) -> Result<Self> {
        let bad = |message: String| Error::data(path, message);
        let get = |key: &str| {
            props
                .get(key)
                .map(String::as_str)
                .ok_or_else(|| bad(format!("not an sd360 model: metadata {key} is missing")))
        };
        let version = get("sd360.format_version")?;
        if version != FORMAT_VERSION {
            return Err(bad(format!(
                "sd360 model format {version} is not supported by this build (it reads {FORMAT_VERSION})"
            )));
        }
        fn number<T: std::str::FromStr>(
            key: &str,
            raw: &str,
            bad: &dyn Fn(String) -> Error,
        ) -> Result<T> {
            raw.trim()
                .parse()
                .map_err(|_| bad(format!("metadata {key} = {raw:?} is not a number")))
        }
        let usize_of = |key: &str| get(key).and_then(|v| number::<usize>(key, v, &bad));
        let f64_of = |key: &str| get(key).and_then(|v| number::<f64>(key, v, &bad));
        let json_of = |key: &str| {
            get(key).and_then(|v| {
                serde_json::from_str(v).map_err(|e| bad(format!("metadata {key} is not JSON: {e}")))
            })
        };
        let mode = get("sd360.preprocess")?;
        let info = ModelInfo {
            trained_height: usize_of("sd360.trained_height")?,
            trained_width: usize_of("sd360.trained_width")?,
            input_height: usize_of("sd360.input_height")?,
            input_width: usize_of("sd360.input_width")?,
            wrap_pad: usize_of("sd360.wrap_pad")?,
            preprocess: Preprocess::parse(mode)
                .ok_or_else(|| bad(format!("unknown pre-processing mode {mode:?}")))?,
            max_disparity_deg: f64_of("sd360.max_disparity_deg")?,
            num_levels: usize_of("sd360.num_levels")?,
            num_bins: usize_of("sd360.num_bins")?,
            baseline_m: f64_of("sd360.baseline_m")?,
            config: json_of("sd360.config")?,
            provenance: json_of("sd360.provenance")?,
        };
        info.check(path)?;
        Ok(info)
    }

    fn check(&self, path: &Path) -> Result<()> {
        let problem = if self.trained_height == 0 || self.trained_height % 16 != 0 {
            Some(format!("trained height {} is not a positive multiple of 16", self.trained_height))
        } else if self.trained_width != 2 * self.trained_height {
            Some(format!("trained size {}x{} is not 2:1", self.trained_width, self.trained_height))
        } else if self.input_height != self.trained_height
            || self.input_width != self.trained_width + 2 * self.wrap_pad
        {
            Some(format!(
                "graph input {}x{} is not the trained {}x{} plus {} wrap columns per side",
                self.input_width, self.input_height, self.trained_width, self.trained_height, self.wrap_pad
            ))
        } else if self.wrap_pad % 4 != 0 {
            Some(format!("wrap padding {} is not a multiple of 4", self.wrap_pad))
        } else if !(self.baseline_m.is_finite() && self.baseline_m > 0.0) {
            Some(format!("baseline {} m is not positive", self.baseline_m))
        } else {
            None
        };
        match problem {
            Some(p) => Err(Error::data(path, format!("inconsistent sd360 metadata: {p}"))),
            None => Ok(()),
        }
    }

    /// One line for a person: what the model is and how it was trained.
    pub fn summary(&self) -> String {
        let source = self
            .provenance
            .get("dataset")
            .and_then(|v| v.as_str())
            .unwrap_or("unknown data");
        format!(
            "{}x{} model, {} pre-processing, trained on {source}",
            self.trained_width,
            self.trained_height,
            self.preprocess.name()
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub fn props(h: usize, pad: usize) -> HashMap<String, String> {
        [
            ("sd360.format_version", "1".to_string()),
            ("sd360.config", "{\"height\": 64}".into()),
            ("sd360.trained_height", h.to_string()),
            ("sd360.trained_width", (2 * h).to_string()),
            ("sd360.input_height", h.to_string()),
            ("sd360.input_width", (2 * h + 2 * pad).to_string()),
            ("sd360.wrap_pad", pad.to_string()),
            ("sd360.preprocess", "ours".into()),
            ("sd360.max_disparity_deg", "68".into()),
            ("sd360.num_levels", "51".into()),
            ("sd360.num_bins", "204".into()),
            ("sd360.baseline_m", "0.2".into()),
            ("sd360.provenance", "{\"dataset\": \"synth\"}".into()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    #[test]
    fn reads_complete_metadata() {
        let info = ModelInfo::from_properties(Path::new("m.onnx"), &props(64, 8)).unwrap();
        assert_eq!(info.input_width, 144);
        assert_eq!(info.preprocess, Preprocess::Ours);
        assert!(info.summary().contains("trained on synth"));
    }

    #[test]
    fn refuses_foreign_or_broken_files() {
        let p = Path::new("other.onnx");
        let e = ModelInfo::from_properties(p, &HashMap::new()).unwrap_err().to_string();
        assert!(e.contains("other.onnx") && e.contains("not an sd360 model"), "{e}");
        let mut m = props(64, 8);
        m.insert("sd360.preprocess".into(), "magic".into());
        let e = ModelInfo::from_properties(p, &m).unwrap_err().to_string();
        assert!(e.contains("magic"), "{e}");
        let mut m = props(64, 8);
        m.insert("sd360.input_width".into(), "128".into());
        let e = ModelInfo::from_properties(p, &m).unwrap_err().to_string();
        assert!(e.contains("inconsistent"), "{e}");
        let mut m = props(64, 8);
        m.insert("sd360.format_version".into(), "9".into());
        assert!(ModelInfo::from_properties(p, &m).is_err());
    }
}
