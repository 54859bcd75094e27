//! What one forwarded sample looks like on the link: a 24-byte header,
//! then the sample's `#[repr(C)]` bytes as they are in shared memory (up
//! to [`Message::used_len`]). The header carries the sender's message
//! layout version and the sample type's size, so a peer built from
//! another tree is refused instead of misread, and the sender's
//! CLOCK_MONOTONIC send time, for the hop's latency.
//!
//! Both hosts are little-endian x86_64 or aarch64 machines; the samples
//! are not byte-swapped (a big-endian peer would be refused by its magic).

use tandem_pipeline::messages::{Header, LAYOUT_VERSION};

/// "tdm1" as a little-endian u32.
pub const MAGIC: u32 = u32::from_le_bytes(*b"tdm1");
pub const HEADER_LEN: usize = 24;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WireHeader {
    pub layout_version: u32,
    /// `size_of` the sample type at the sender.
    pub type_size: u32,
    /// The bytes that follow.
    pub payload_len: u32,
    /// The sender's CLOCK_MONOTONIC when it put the sample on the link, ns.
    pub sent_ns: u64,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    #[error("{0} bytes: shorter than the {HEADER_LEN}-byte bridge header")]
    Short(usize),
    #[error("not a tandem bridge sample (magic {0:#010x})")]
    Magic(u32),
    #[error(
        "the peer sends tandem message layout v{peer}, this host has v{ours}: \
         build every host from one tree"
    )]
    Layout { peer: u32, ours: u32 },
    #[error(
        "the peer's sample type is {peer} bytes, this host's {ours}: \
         build every host from one tree"
    )]
    TypeSize { peer: u32, ours: u32 },
    #[error("payload of {len} bytes for a {ours}-byte sample type")]
    Payload { len: usize, ours: usize },
}

/// Appends the header and `payload` to `out` (cleared first).
pub fn encode(h: &WireHeader, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC.to_le_bytes());
    out.extend_from_slice(&h.layout_version.to_le_bytes());
    out.extend_from_slice(&h.type_size.to_le_bytes());
    out.extend_from_slice(&h.payload_len.to_le_bytes());
    out.extend_from_slice(&h.sent_ns.to_le_bytes());
    out.extend_from_slice(payload);
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

/// Splits `bytes` into header and payload, checking them against this
/// host's layout for a sample type of `type_size` bytes.
pub fn decode(bytes: &[u8], type_size: usize) -> Result<(WireHeader, &[u8]), WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::Short(bytes.len()));
    }
    let magic = u32_at(bytes, 0);
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    let h = WireHeader {
        layout_version: u32_at(bytes, 4),
        type_size: u32_at(bytes, 8),
        payload_len: u32_at(bytes, 12),
        sent_ns: u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes")),
    };
    if h.layout_version != LAYOUT_VERSION {
        return Err(WireError::Layout {
            peer: h.layout_version,
            ours: LAYOUT_VERSION,
        });
    }
    if h.type_size as usize != type_size {
        return Err(WireError::TypeSize {
            peer: h.type_size,
            ours: type_size as u32,
        });
    }
    let payload = &bytes[HEADER_LEN..];
    if payload.len() != h.payload_len as usize
        || payload.len() > type_size
        || payload.len() < core::mem::size_of::<Header>()
    {
        return Err(WireError::Payload {
            len: payload.len(),
            ours: type_size,
        });
    }
    Ok((h, payload))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(len: usize) -> WireHeader {
        WireHeader {
            layout_version: LAYOUT_VERSION,
            type_size: 512,
            payload_len: len as u32,
            sent_ns: 123_456_789,
        }
    }

    #[test]
    fn a_sample_round_trips() {
        let payload: Vec<u8> = (0..300).map(|i| i as u8).collect();
        let mut buf = Vec::new();
        encode(&header(300), &payload, &mut buf);
        let (h, p) = decode(&buf, 512).unwrap();
        assert_eq!(h, header(300));
        assert_eq!(p, &payload[..]);
    }

    #[test]
    fn another_layout_or_a_damaged_sample_is_refused() {
        let payload = vec![0u8; 300];
        let mut buf = Vec::new();
        let other = WireHeader {
            layout_version: LAYOUT_VERSION + 1,
            ..header(300)
        };
        encode(&other, &payload, &mut buf);
        let e = decode(&buf, 512).unwrap_err();
        assert!(matches!(e, WireError::Layout { .. }));
        assert!(e.to_string().contains("one tree"), "{e}");
        encode(&header(300), &payload, &mut buf);
        assert!(matches!(decode(&buf, 256), Err(WireError::TypeSize { .. })));
        assert_eq!(decode(&buf[..10], 512), Err(WireError::Short(10)));
        assert!(matches!(
            decode(&buf[..200], 512),
            Err(WireError::Payload { .. })
        ));
        buf[0] ^= 0xff;
        assert!(matches!(decode(&buf, 512), Err(WireError::Magic(_))));
        encode(&header(4), &payload[..4], &mut buf);
        assert!(matches!(decode(&buf, 512), Err(WireError::Payload { .. })));
    }
}
