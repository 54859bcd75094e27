//! A stage's handover state on disk, for a process restarted after a
//! crash: `DIR/state/<stage>.state`, this file's header and the bytes the
//! stage exported (`Stage::export_state`). It is rewritten atomically
//! (write, then rename) and only when the stage says the state changed, so
//! a crash leaves the previous whole file, never half of one.

use crate::messages::LAYOUT_VERSION;
use std::path::{Path, PathBuf};

/// This magic, the pipeline's `LAYOUT_VERSION` and the payload's length
/// (u32 little-endian each), then the payload. A file of another layout
/// is refused by its header, not misread.
const MAGIC: &[u8; 8] = b"TNDMSTA\0";
const HEADER_LEN: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not a stored state of layout v{LAYOUT_VERSION} ({len} bytes)")]
    Layout { path: String, len: usize },
}

pub struct StateStore {
    path: PathBuf,
    tmp: PathBuf,
    file: Vec<u8>,
}

impl StateStore {
    /// The store of `stage` in the run folder `out`.
    pub fn new(out: &Path, stage: &str) -> Self {
        let dir = out.join("state");
        Self {
            path: dir.join(format!("{stage}.state")),
            tmp: dir.join(format!("{stage}.state.tmp")),
            file: Vec::new(),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Replaces the stored state by `payload`.
    pub fn write(&mut self, payload: &[u8]) -> Result<(), StateError> {
        self.file.clear();
        self.file.extend_from_slice(MAGIC);
        self.file.extend_from_slice(&LAYOUT_VERSION.to_le_bytes());
        self.file
            .extend_from_slice(&(payload.len() as u32).to_le_bytes());
        self.file.extend_from_slice(payload);
        self.path
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|()| std::fs::write(&self.tmp, &self.file))
            .and_then(|()| std::fs::rename(&self.tmp, &self.path))
            .map_err(|source| StateError::Io {
                path: self.path.display().to_string(),
                source,
            })
    }

    /// The stored payload; `Ok(None)` when nothing was stored.
    pub fn read(&self) -> Result<Option<Vec<u8>>, StateError> {
        let file = match std::fs::read(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(StateError::Io {
                    path: self.path.display().to_string(),
                    source,
                })
            }
        };
        let header_ok = file.len() >= HEADER_LEN
            && file.starts_with(MAGIC)
            && file[8..12] == LAYOUT_VERSION.to_le_bytes()
            && file[12..16] == ((file.len() - HEADER_LEN) as u32).to_le_bytes();
        if !header_ok {
            return Err(StateError::Layout {
                path: self.path.display().to_string(),
                len: file.len(),
            });
        }
        Ok(Some(file[HEADER_LEN..].to_vec()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stored_state_reads_back_and_a_foreign_file_is_refused() {
        let dir = std::env::temp_dir().join(format!("tandem-state-{}", std::process::id()));
        let mut store = StateStore::new(&dir, "supervisor");
        assert!(store.read().unwrap().is_none());
        store.write(&[1, 2, 3]).unwrap();
        store.write(&[4, 5, 6, 7]).unwrap();
        assert_eq!(store.read().unwrap().as_deref(), Some(&[4, 5, 6, 7][..]));
        // Another layout version, then a truncated file.
        let mut bytes = std::fs::read(store.path()).unwrap();
        bytes[8] ^= 0xff;
        std::fs::write(store.path(), &bytes).unwrap();
        assert!(matches!(store.read(), Err(StateError::Layout { .. })));
        std::fs::write(store.path(), &bytes[..10]).unwrap();
        assert!(matches!(store.read(), Err(StateError::Layout { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
