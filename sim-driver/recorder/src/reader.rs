//! Reads `recording.mcap` back: the tandem metadata, the attachments (the
//! run's config, map and scenario), and every raw channel's messages in
//! file order. A file that is not a whole MCAP, not a tandem recording, or
//! of another layout version is refused with a [`RecordingError`] that says
//! which, before anything is replayed.

use crate::channels::{self, RAW_ENCODING};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tandem_pipeline::LAYOUT_VERSION;

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "{path}: not a complete MCAP file ({what}); a recorder that was killed leaves its \
         recording without the closing summary"
    )]
    Truncated { path: PathBuf, what: String },
    #[error("{path}: damaged MCAP data: {what}")]
    Damaged { path: PathBuf, what: String },
    #[error(
        "{path}: not a tandem recording (no '{}' metadata record)",
        channels::METADATA_NAME
    )]
    Foreign { path: PathBuf },
    #[error(
        "{path}: recorded with message layout version {found}, this build reads version \
         {LAYOUT_VERSION}; replay it with the tandem build that recorded it"
    )]
    Layout { path: PathBuf, found: String },
}

/// The recording's layout version, and every raw channel's type and size,
/// must be this build's.
fn check_layout(
    path: &Path,
    rec: &Recording,
    channels: &BTreeMap<u16, mcap::records::Channel>,
) -> Result<(), RecordingError> {
    let version = rec
        .metadata
        .get("layout_version")
        .cloned()
        .unwrap_or_default();
    if version != LAYOUT_VERSION.to_string() {
        return Err(RecordingError::Layout {
            path: path.to_path_buf(),
            found: version,
        });
    }
    for c in channels.values() {
        if c.message_encoding != RAW_ENCODING {
            continue;
        }
        let want = channels::services()
            .into_iter()
            .find(|s| channels::raw_topic(s.service) == c.topic);
        let ok = want.is_some_and(|s| {
            c.metadata.get("type_name").map(String::as_str) == Some(s.type_name)
                && c.metadata.get("size_bytes") == Some(&s.size.to_string())
        });
        if !ok {
            return Err(RecordingError::Layout {
                path: path.to_path_buf(),
                found: format!(
                    "{} (channel {}: {:?})",
                    c.metadata
                        .get("layout_version")
                        .cloned()
                        .unwrap_or_default(),
                    c.topic,
                    c.metadata.get("type_name")
                ),
            });
        }
    }
    Ok(())
}

/// One recorded message.
#[derive(Clone, Debug)]
pub struct RecordedMessage {
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// A tandem recording in memory.
#[derive(Debug, Default)]
pub struct Recording {
    /// The `tandem` metadata record (run id, clock, rate, seed, ...).
    pub metadata: BTreeMap<String, String>,
    /// Attachments by name (`config.toml`, `map.toml`, `scenario.toml`).
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// Messages of each channel by topic, in file order.
    pub topics: BTreeMap<String, Vec<RecordedMessage>>,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let buf = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &buf)
    }

    pub fn parse(path: &Path, buf: &[u8]) -> Result<Self, RecordingError> {
        let p = || path.to_path_buf();
        mcap::read::footer(buf).map_err(|e| RecordingError::Truncated {
            path: p(),
            what: e.to_string(),
        })?;
        let records =
            mcap::read::ChunkFlattener::new(buf).map_err(|e| RecordingError::Truncated {
                path: p(),
                what: e.to_string(),
            })?;
        let mut rec = Recording::default();
        let mut found_meta = false;
        let mut channels: BTreeMap<u16, mcap::records::Channel> = BTreeMap::new();
        for r in records {
            let r = r.map_err(|e| RecordingError::Damaged {
                path: p(),
                what: e.to_string(),
            })?;
            match r {
                mcap::records::Record::Metadata(m) if m.name == channels::METADATA_NAME => {
                    found_meta = true;
                    rec.metadata = m.metadata;
                }
                mcap::records::Record::Attachment { header, data, .. } => {
                    rec.attachments.insert(header.name, data.into_owned());
                }
                mcap::records::Record::Channel(c) => {
                    channels.insert(c.id, c);
                }
                mcap::records::Record::Message { header, data } => {
                    let Some(c) = channels.get(&header.channel_id) else {
                        return Err(RecordingError::Damaged {
                            path: p(),
                            what: format!("a message of unknown channel {}", header.channel_id),
                        });
                    };
                    rec.topics
                        .entry(c.topic.clone())
                        .or_default()
                        .push(RecordedMessage {
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: data.into_owned(),
                        });
                }
                _ => {}
            }
        }
        if !found_meta {
            return Err(RecordingError::Foreign { path: p() });
        }
        check_layout(path, &rec, &channels)?;
        Ok(rec)
    }

    /// The raw messages of `service` (empty when none were recorded).
    pub fn raw(&self, service: &str) -> &[RecordedMessage] {
        self.topics
            .get(&channels::raw_topic(service))
            .map(Vec::as_slice)
            .unwrap_or(&[])
    }

    /// Decoded samples of `T`, in file order.
    pub fn samples<T: crate::Recorded>(&self) -> Result<Vec<Box<T>>, channels::BadSample> {
        self.raw(T::SERVICE)
            .iter()
            .map(|m| channels::decode::<T>(&m.data))
            .collect()
    }

    /// An attachment as text.
    pub fn attachment_text(&self, name: &str) -> Option<String> {
        self.attachments
            .get(name)
            .map(|b| String::from_utf8_lossy(b).into_owned())
    }
}
