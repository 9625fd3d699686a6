//! Finding and loading the ONNX Runtime shared library (the `ort` crate's `load-dynamic` mode).
//!
//! Order: the `ORT_DYLIB_PATH` environment variable; else the project's own copy that
//! `scripts/setup.sh` puts in `.cache/` (searched from the current directory, the executable's
//! directory and this crate's source directory upwards); else an error saying how to get it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The ONNX Runtime version `scripts/setup.sh` installs (and `ort` 2.0.0-rc.15 was built against).
pub const ORT_VERSION: &str = "1.31.1";

/// Path of the library below the repository root, as `scripts/setup.sh` lays it out.
pub fn project_relative_path() -> PathBuf {
    PathBuf::from(format!(
        ".cache/onnxruntime-{ORT_VERSION}/onnxruntime/capi/libonnxruntime.so.{ORT_VERSION}"
    ))
}

/// Why ONNX Runtime is not available.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    /// `ORT_DYLIB_PATH` is set to a file that does not exist.
    #[error(
        "ORT_DYLIB_PATH={0} does not exist; unset it or run `. scripts/setup.sh` in the repository root \
         (downloads onnxruntime {ORT_VERSION} from PyPI to .cache/ and exports ORT_DYLIB_PATH)"
    )]
    EnvPathMissing(PathBuf),
    /// Nothing found.
    #[error(
        "ONNX Runtime library not found: ORT_DYLIB_PATH is not set and no {rel} was found above {searched}. \
         Run `. scripts/setup.sh` in the repository root (it downloads onnxruntime {ORT_VERSION} from PyPI \
         into .cache/ and exports ORT_DYLIB_PATH), or set ORT_DYLIB_PATH to a libonnxruntime.so of version \
         1.20 or newer",
        rel = project_relative_path().display()
    )]
    NotFound {
        /// The directories whose ancestors were searched, joined for the message.
        searched: String,
    },
    /// The library exists but could not be loaded or initialised.
    #[error("cannot initialise ONNX Runtime from {path}: {reason}")]
    Init {
        /// The library file.
        path: PathBuf,
        /// ONNX Runtime's or the loader's message.
        reason: String,
    },
}

/// Finds the ONNX Runtime library (see the module documentation for the order).
pub fn find_library() -> Result<PathBuf, RuntimeError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(RuntimeError::EnvPathMissing(p))
        };
    }
    let mut starts: Vec<PathBuf> = Vec::new();
    if let Ok(d) = std::env::current_dir() {
        starts.push(d);
    }
    if let Some(d) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        starts.push(d);
    }
    starts.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    find_in_ancestors(&starts).ok_or_else(|| RuntimeError::NotFound {
        searched: starts
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    })
}

fn find_in_ancestors(starts: &[PathBuf]) -> Option<PathBuf> {
    let rel = project_relative_path();
    starts
        .iter()
        .flat_map(|s| s.ancestors())
        .map(|a| a.join(&rel))
        .find(|p| p.is_file())
}

static ENV: OnceLock<Result<ort::environment::Environment, RuntimeError>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loaded on first use.
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    ENV.get_or_init(|| {
        let path = find_library()?;
        let init = |reason: String| RuntimeError::Init {
            path: path.clone(),
            reason,
        };
        ort::init_from(&path)
            .map_err(|e| init(e.to_string()))?
            .with_name("detector")
            .build()
            .map_err(|e| init(e.to_string()))
    })
    .as_ref()
    .map_err(Clone::clone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ancestors_search_finds_the_project_copy() {
        let dir = std::env::temp_dir().join(format!("detector-rt-{}", std::process::id()));
        let lib = dir.join(project_relative_path());
        std::fs::create_dir_all(lib.parent().unwrap()).unwrap();
        std::fs::write(&lib, b"not really a library").unwrap();
        let deep = dir.join("a/b/c");
        std::fs::create_dir_all(&deep).unwrap();
        assert_eq!(find_in_ancestors(&[deep]), Some(lib));
        assert_eq!(find_in_ancestors(&[PathBuf::from("/nonexistent/x")]), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn not_found_message_says_how_to_get_it() {
        let e = RuntimeError::NotFound {
            searched: "/x".into(),
        };
        let s = e.to_string();
        assert!(
            s.contains("scripts/setup.sh") && s.contains("ORT_DYLIB_PATH"),
            "{s}"
        );
    }
}
