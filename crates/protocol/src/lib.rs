//! The framing of the progressive stream (`GET .../stream`), documented in
//! `docs/protocol.md`:
//!
//! ```text
//! stream := header frame* end
//! header := "VSST" version:u32le json_len:u32le json          ; StreamHeader
//! frame  := packet_index:u32le length:u32le packet_bytes
//! end    := 0xFFFFFFFF:u32le 0:u32le
//! ```
//!
//! A body that ends without the end frame was cut. [`FrameParser`] decodes
//! incrementally from chunks split anywhere, with bounded buffering.

/// Magic of the stream header.
pub const MAGIC: &[u8; 4] = b"VSST";
/// The version this crate writes and reads.
pub const VERSION: u32 = 1;
/// Packet index of the end frame.
pub const END_INDEX: u32 = u32::MAX;
/// Largest header JSON accepted.
pub const MAX_HEADER_JSON: usize = 16 << 20;

/// The JSON of the stream header.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StreamHeader {
    /// Packet indices in the order they will be sent.
    pub packets: Vec<u32>,
    /// Sum of the packets' lengths.
    pub total_bytes: u64,
    /// Finest level asked for inside the ROI.
    pub level: u32,
    /// Level of the whole-volume context, if asked.
    pub context: Option<u32>,
    /// The ROI in level-0 voxels `[x0, y0, z0, x1, y1, z1]`.
    pub roi: [usize; 6],
}

/// Encodes the header frame.
pub fn encode_header(h: &StreamHeader) -> Vec<u8> {
    let json = serde_json::to_vec(h).expect("stream header serialises");
    let mut out = Vec::with_capacity(12 + json.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    out
}

/// Encodes the 8-byte prefix of a packet frame.
pub fn frame_prefix(index: u32, len: u32) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[..4].copy_from_slice(&index.to_le_bytes());
    b[4..].copy_from_slice(&len.to_le_bytes());
    b
}

/// The end frame.
pub fn end_frame() -> [u8; 8] {
    frame_prefix(END_INDEX, 0)
}

/// What the parser found.
#[derive(Debug, PartialEq, Eq)]
pub enum Event {
    /// The header.
    Header(StreamHeader),
    /// A whole packet.
    Packet {
        /// Its index in the manifest.
        index: u32,
        /// Its bytes.
        bytes: Vec<u8>,
    },
    /// The end frame.
    End,
}

/// Errors of a malformed stream.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum ProtocolError {
    /// Not a volstream stream.
    #[error("stream does not start with VSST (got {0:02x?})")]
    BadMagic([u8; 4]),
    /// Another protocol version.
    #[error("stream version {0} is not supported (expected {VERSION})")]
    Version(u32),
    /// The header JSON is too large or malformed.
    #[error("stream header is malformed: {0}")]
    Header(String),
    /// A frame longer than allowed.
    #[error("frame of packet {index} is {len} bytes, above the limit {max}")]
    FrameTooLarge {
        /// Packet index.
        index: u32,
        /// Declared length.
        len: u32,
        /// The limit.
        max: u32,
    },
    /// Bytes after the end frame.
    #[error("data after the end frame")]
    TrailingData,
}

/// Incremental decoder of the framing.
#[derive(Debug)]
pub struct FrameParser {
    buf: Vec<u8>,
    started: bool,
    ended: bool,
    max_frame: u32,
}

impl FrameParser {
    /// A parser refusing frames above `max_frame` bytes (use the largest
    /// packet length of the manifest).
    pub fn new(max_frame: u32) -> Self {
        Self {
            buf: Vec::new(),
            started: false,
            ended: false,
            max_frame,
        }
    }

    /// True once the end frame was seen.
    pub fn is_complete(&self) -> bool {
        self.ended
    }

    /// Feeds a chunk and returns the events it completes.
    ///
    /// # Errors
    /// A [`ProtocolError`] for a malformed stream.
    pub fn push(&mut self, chunk: &[u8]) -> Result<Vec<Event>, ProtocolError> {
        if self.ended && !chunk.is_empty() {
            return Err(ProtocolError::TrailingData);
        }
        self.buf.extend_from_slice(chunk);
        let mut events = Vec::new();
        let mut at = 0;
        loop {
            let rest = &self.buf[at..];
            if !self.started {
                if rest.len() < 12 {
                    break;
                }
                let magic = [rest[0], rest[1], rest[2], rest[3]];
                if &magic != MAGIC {
                    return Err(ProtocolError::BadMagic(magic));
                }
                let version = u32::from_le_bytes([rest[4], rest[5], rest[6], rest[7]]);
                if version != VERSION {
                    return Err(ProtocolError::Version(version));
                }
                let len = u32::from_le_bytes([rest[8], rest[9], rest[10], rest[11]]) as usize;
                if len > MAX_HEADER_JSON {
                    return Err(ProtocolError::Header(format!("{len} bytes of JSON")));
                }
                if rest.len() < 12 + len {
                    break;
                }
                let h: StreamHeader = serde_json::from_slice(&rest[12..12 + len])
                    .map_err(|e| ProtocolError::Header(e.to_string()))?;
                events.push(Event::Header(h));
                self.started = true;
                at += 12 + len;
                continue;
            }
            if self.ended {
                if !rest.is_empty() {
                    return Err(ProtocolError::TrailingData);
                }
                break;
            }
            if rest.len() < 8 {
                break;
            }
            let index = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]);
            let len = u32::from_le_bytes([rest[4], rest[5], rest[6], rest[7]]);
            if index == END_INDEX && len == 0 {
                self.ended = true;
                events.push(Event::End);
                at += 8;
                continue;
            }
            if len > self.max_frame {
                return Err(ProtocolError::FrameTooLarge {
                    index,
                    len,
                    max: self.max_frame,
                });
            }
            if rest.len() < 8 + len as usize {
                break;
            }
            events.push(Event::Packet {
                index,
                bytes: rest[8..8 + len as usize].to_vec(),
            });
            at += 8 + len as usize;
        }
        self.buf.drain(..at);
        Ok(events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_chunks_split_anywhere() {
        let h = StreamHeader {
            packets: vec![3, 1],
            total_bytes: 7,
            level: 0,
            context: None,
            roi: [0, 0, 0, 4, 4, 4],
        };
        let mut s = encode_header(&h);
        s.extend_from_slice(&frame_prefix(3, 4));
        s.extend_from_slice(b"abcd");
        s.extend_from_slice(&frame_prefix(1, 3));
        s.extend_from_slice(b"xyz");
        s.extend_from_slice(&end_frame());
        for split in 1..s.len() {
            let mut p = FrameParser::new(100);
            let mut ev = p.push(&s[..split]).unwrap();
            ev.extend(p.push(&s[split..]).unwrap());
            assert_eq!(
                ev,
                vec![
                    Event::Header(h.clone()),
                    Event::Packet {
                        index: 3,
                        bytes: b"abcd".to_vec()
                    },
                    Event::Packet {
                        index: 1,
                        bytes: b"xyz".to_vec()
                    },
                    Event::End
                ]
            );
            assert!(p.is_complete());
        }
        let mut p = FrameParser::new(2);
        assert!(matches!(
            p.push(&s),
            Err(ProtocolError::FrameTooLarge { .. })
        ));
        assert!(matches!(
            FrameParser::new(9).push(b"HTTP/1.1 200"),
            Err(ProtocolError::BadMagic(_))
        ));
    }
}
