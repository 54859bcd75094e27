//! Latency histograms (hdrhistogram), written at shutdown as an HdrHistogram
//! interval log (one tagged histogram each) plus a JSON percentile table.
//!
//! Histograms are created with fixed bounds (1 ns to 60 s, 3 significant
//! digits), so recording never allocates.

use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2Serializer;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::{Duration, SystemTime};

/// Highest recordable value: 60 s in nanoseconds.
const MAX_NS: u64 = 60_000_000_000;

/// The percentiles every table in tandem reports, nanoseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PercentileTable {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
    pub mean: f64,
}

impl PercentileTable {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.50),
            p90: h.value_at_quantile(0.90),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
            mean: h.mean(),
        }
    }

    /// Markdown row in microseconds: `| name | count | p50 | ... | max |`.
    pub fn markdown_row(&self, name: &str) -> String {
        let us = |v: u64| format!("{:.1}", v as f64 / 1000.0);
        format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} |",
            self.count,
            us(self.p50),
            us(self.p90),
            us(self.p99),
            us(self.p999),
            us(self.p9999),
            us(self.max)
        )
    }

    pub const MARKDOWN_HEADER: &'static str =
        "| latency | count | p50 µs | p90 µs | p99 µs | p99.9 µs | p99.99 µs | max µs |\n|---|---|---|---|---|---|---|---|";
}

/// One named histogram.
pub struct Latency {
    pub name: String,
    pub hist: Histogram<u64>,
}

impl Latency {
    pub fn new(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            hist: Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid"),
        }
    }

    /// Records a duration in nanoseconds (clamped into the histogram's
    /// range; never allocates).
    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record(ns.clamp(1, MAX_NS));
    }

    pub fn table(&self) -> PercentileTable {
        PercentileTable::of(&self.hist)
    }
}

/// The histograms of one process.
pub struct LatencySet {
    pub started: SystemTime,
    pub items: Vec<Latency>,
}

#[derive(Debug, thiserror::Error)]
pub enum LatencyWriteError {
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("encoding histogram '{name}': {what}")]
    Encode { name: String, what: String },
}

impl LatencySet {
    pub fn new(names: &[&str]) -> Self {
        Self {
            started: SystemTime::now(),
            items: names.iter().map(|n| Latency::new(*n)).collect(),
        }
    }

    pub fn get_mut(&mut self, index: usize) -> &mut Latency {
        &mut self.items[index]
    }

    pub fn tables(&self) -> Vec<(String, PercentileTable)> {
        self.items
            .iter()
            .map(|l| (l.name.clone(), l.table()))
            .collect()
    }

    /// Writes `<stem>.hlog` (HdrHistogram interval log, one histogram per
    /// tag) and returns the tables for the caller's JSON.
    pub fn write_hlog(&self, path: &Path) -> Result<(), LatencyWriteError> {
        let io = |source| LatencyWriteError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut buf: Vec<u8> = Vec::new();
        let mut ser = V2Serializer::new();
        {
            let mut writer = IntervalLogWriterBuilder::new()
                .add_comment("tandem latency histograms, values in nanoseconds")
                .with_start_time(self.started)
                .with_base_time(self.started)
                .with_max_value_divisor(1000.0)
                .begin_log_with(&mut buf, &mut ser)
                .map_err(io)?;
            let elapsed = self.started.elapsed().unwrap_or(Duration::ZERO);
            for l in &self.items {
                let tag = Tag::new(&l.name).ok_or_else(|| LatencyWriteError::Encode {
                    name: l.name.clone(),
                    what: "tag has whitespace or commas".into(),
                })?;
                writer
                    .write_histogram(&l.hist, Duration::ZERO, elapsed, Some(tag))
                    .map_err(|e| LatencyWriteError::Encode {
                        name: l.name.clone(),
                        what: format!("{e:?}"),
                    })?;
            }
        }
        std::fs::write(path, buf).map_err(io)
    }
}

/// Reads every tagged histogram back from an interval log.
pub fn read_hlog(bytes: &[u8]) -> Result<Vec<(String, Histogram<u64>)>, String> {
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;
    let mut out = Vec::new();
    let mut de = Deserializer::new();
    for entry in IntervalLogIterator::new(bytes) {
        match entry.map_err(|e| format!("{e:?}"))? {
            LogEntry::Interval(ilh) => {
                let raw = base64_decode(ilh.encoded_histogram())?;
                let h: Histogram<u64> = de
                    .deserialize(&mut std::io::Cursor::new(raw))
                    .map_err(|e| format!("{e:?}"))?;
                let tag = ilh
                    .tag()
                    .map(|t| t.as_str().to_string())
                    .unwrap_or_default();
                out.push((tag, h));
            }
            LogEntry::StartTime(_) | LogEntry::BaseTime(_) => {}
        }
    }
    Ok(out)
}

fn base64_decode(s: &str) -> Result<Vec<u8>, String> {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut lut = [255u8; 256];
    for (i, &c) in ALPHABET.iter().enumerate() {
        lut[c as usize] = i as u8;
    }
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let mut acc = 0u32;
    let mut bits = 0;
    for &c in s.as_bytes() {
        if c == b'=' {
            break;
        }
        let v = lut[c as usize];
        if v == 255 {
            return Err(format!("bad base64 byte {c}"));
        }
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_monotonic_and_the_log_round_trips() {
        let mut set = LatencySet::new(&["e2e", "compute"]);
        for i in 1..=10_000u64 {
            set.get_mut(0).record_ns(i * 1000);
            set.get_mut(1).record_ns(500 + i % 97);
        }
        let t = set.items[0].table();
        assert_eq!(t.count, 10_000);
        assert!(t.p50 <= t.p90 && t.p90 <= t.p99 && t.p99 <= t.p999);
        assert!(t.p999 <= t.p9999 && t.p9999 <= t.max);
        assert!((t.p50 as f64 - 5_000_000.0).abs() < 10_000.0);
        let dir = std::env::temp_dir().join(format!("tandem-hlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.hlog");
        set.write_hlog(&path).unwrap();
        let back = read_hlog(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].0, "e2e");
        assert_eq!(back[0].1.len(), 10_000);
        assert_eq!(back[0].1.max(), set.items[0].hist.max());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn out_of_range_values_are_clamped_not_lost() {
        let mut l = Latency::new("x");
        l.record_ns(0);
        l.record_ns(u64::MAX);
        assert_eq!(l.hist.len(), 2);
    }
}
