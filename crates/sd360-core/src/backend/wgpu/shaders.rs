//! The WGSL sources, compiled into the library. Each `shaders/<op>.wgsl` is driven by the
//! dispatch module `ops/<op>.rs` of the same name.

macro_rules! shaders {
    ($($name:literal),* $(,)?) => {
        /// Every shader, by file stem.
        pub const ALL: &[(&str, &str)] = &[$(($name, include_str!(concat!("../../../shaders/", $name, ".wgsl")))),*];
    };
}

shaders!["conv2d", "conv3d", "deconv3d", "lcv", "regress"];

pub fn source(name: &str) -> Option<&'static str> {
    ALL.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

#[cfg(test)]
mod tests {
    use super::ALL;

    /// Parses and validates every shader with naga (the compiler inside wgpu, same version), so a
    /// WGSL mistake fails here in milliseconds rather than at pipeline creation on a device.
    #[test]
    fn every_shader_parses_and_validates() {
        let mut failures = Vec::new();
        for (name, source) in ALL {
            let module = match naga::front::wgsl::parse_str(source) {
                Ok(m) => m,
                Err(e) => {
                    failures.push(format!("shaders/{name}.wgsl: {}", e.emit_to_string(source)));
                    continue;
                }
            };
            let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty());
            if let Err(e) = validator.validate(&module) {
                failures.push(format!("shaders/{name}.wgsl: {}", e.emit_to_string(source)));
                continue;
            }
            if module.entry_points.is_empty() {
                failures.push(format!("shaders/{name}.wgsl has no entry point"));
            }
            for ep in &module.entry_points {
                if ep.stage != naga::ShaderStage::Compute {
                    failures.push(format!("shaders/{name}.wgsl: entry point {} is not a compute shader", ep.name));
                }
            }
            if !source.trim_start().starts_with("//") {
                failures.push(format!("shaders/{name}.wgsl does not start with its header comment"));
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    }

    /// Every file in shaders/ is compiled in, and every registered name has its file.
    #[test]
    fn registry_matches_the_shaders_folder() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .filter_map(|e| {
                let p = e.ok()?.path();
                (p.extension()? == "wgsl").then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
            })
            .collect();
        files.sort();
        let mut registered: Vec<String> = ALL.iter().map(|(n, _)| n.to_string()).collect();
        registered.sort();
        assert_eq!(files, registered);
    }
}
