//! Saving and loading the whole curriculum (state, buffer and `W_saved`) as JSON, so that a
//! resumed run continues exactly where it stopped.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{CurriculumError, Result};
use crate::state::{CurriculumSnapshot, SwitchingCurriculum};

impl SwitchingCurriculum {
    /// Serialises to compact JSON.
    pub fn to_json(&self) -> Result<Vec<u8>> {
        serde_json::to_vec(self).map_err(CurriculumError::Serialise)
    }

    /// Parses and validates JSON written by [`Self::to_json`]. A structurally valid file
    /// with an inconsistent value yields [`CurriculumError::InvalidState`] naming the field.
    pub fn from_json(bytes: &[u8], origin: &Path) -> Result<Self> {
        let snap: CurriculumSnapshot =
            serde_json::from_slice(bytes).map_err(|source| CurriculumError::Parse {
                path: origin.to_path_buf(),
                source,
            })?;
        Self::try_from(snap)
    }

    /// Writes atomically: a temporary file in the same directory is written, synced and
    /// renamed over `path`, so a crash leaves either the old or the new file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_json()?;
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| CurriculumError::Io { path: p, source }
        };
        let tmp = temp_path(path);
        let write = || -> std::io::Result<()> {
            let mut f = fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()
        };
        if let Err(e) = write() {
            let _ = fs::remove_file(&tmp);
            return Err(io(&tmp)(e));
        }
        if let Err(e) = fs::rename(&tmp, path) {
            let _ = fs::remove_file(&tmp);
            return Err(io(path)(e));
        }
        // Best effort: make the rename durable (not supported on every platform).
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Ok(d) = fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }

    /// Reads and validates a file written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = fs::read(path).map_err(|source| CurriculumError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&bytes, path)
    }
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "curriculum".to_owned());
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}
