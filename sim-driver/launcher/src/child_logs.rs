//! The children's warnings and errors on the launcher's terminal. Every
//! child writes its log to `DIR/logs/<process>.log` (its stderr, set by
//! `Supervised::spawn`); the launcher follows those files and repeats each
//! new `WARN` or `ERROR` line, and each line that is not a log line at all
//! (a panic message), as its own event, so they appear above the progress
//! display and in the launcher's own log. The files stay complete; this
//! only reads them.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use tandem_pipeline::logging;
use tracing::Level;

pub struct ChildLogs {
    dir: PathBuf,
    /// Per file: how far it has been read, and a line not finished yet.
    read: BTreeMap<PathBuf, (u64, String)>,
}

impl ChildLogs {
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            read: BTreeMap::new(),
        }
    }

    /// Repeats what the children logged at warn or error since the last
    /// call.
    pub fn forward(&mut self) {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return;
        };
        let mut files: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "log"))
            .collect();
        files.sort();
        for path in files {
            let process = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let (offset, partial) = self.read.entry(path.clone()).or_default();
            let Some(text) = read_from(&path, offset) else {
                continue;
            };
            partial.push_str(&text);
            while let Some(end) = partial.find('\n') {
                let line: String = partial.drain(..=end).collect();
                repeat(&process, line.trim_end());
            }
        }
    }
}

/// The bytes of `path` after `offset` (which moves past them).
fn read_from(path: &Path, offset: &mut u64) -> Option<String> {
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    if len <= *offset {
        return None;
    }
    f.seek(SeekFrom::Start(*offset)).ok()?;
    let mut buf = Vec::with_capacity((len - *offset) as usize);
    f.take(len - *offset).read_to_end(&mut buf).ok()?;
    *offset += buf.len() as u64;
    Some(String::from_utf8_lossy(&buf).into_owned())
}

fn repeat(process: &str, line: &str) {
    if line.trim().is_empty() {
        return;
    }
    match logging::level_of_line(line) {
        Some(Level::ERROR) => {
            tracing::error!(target: "child", "{process}: {}", message_of(line))
        }
        Some(Level::WARN) => tracing::warn!(target: "child", "{process}: {}", message_of(line)),
        Some(_) => {}
        None => tracing::warn!(target: "child", "{process}: {line}"),
    }
}

/// A log line without its time and level.
fn message_of(line: &str) -> &str {
    let rest = logging::without_time(line);
    rest.split_once(' ')
        .map(|(_, m)| m.trim_start())
        .unwrap_or(rest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_new_complete_lines_are_read() {
        let dir = std::env::temp_dir().join(format!("tandem-child-logs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("planner.log");
        std::fs::write(
            &f,
            "2026-01-01T00:00:00Z  WARN x: one\n2026-01-01T00:00:00Z  INFO x: par",
        )
        .unwrap();
        let mut logs = ChildLogs::new(&dir);
        logs.forward();
        let (offset, partial) = &logs.read[&f];
        assert_eq!(*offset, std::fs::metadata(&f).unwrap().len());
        assert_eq!(partial, "2026-01-01T00:00:00Z  INFO x: par");
        assert_eq!(message_of("2026-01-01T00:00:00Z  WARN x: one"), "x: one");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
