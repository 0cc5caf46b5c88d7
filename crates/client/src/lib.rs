//! The client of volstream's progressive stream (`docs/protocol.md`): reads
//! a dataset's manifest from a server, asks for the stream of an ROI at a
//! level (with an optional whole-volume context level), checks and decodes
//! each packet as it arrives, and reconstructs the ROI, exactly. The
//! `volstream fetch` command and the Python package's `fetch` are built on
//! [`fetch`].

use std::io::Read;
use std::time::Instant;
use volstream_codec::{Manifest, PacketKind, Reconstructor};
use volstream_protocol::{Event, FrameParser, StreamHeader};
use volstream_volume::{Box3, Volume};

/// Largest manifest read, in bytes.
const MAX_MANIFEST: u64 = 256 << 20;

/// Why a fetch failed; each names the URL or dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// The server refused the request (HTTP 4xx): a bad ROI or level, an
    /// unknown dataset.
    #[error("{url}: HTTP {status}: {message}")]
    Refused {
        /// The request.
        url: String,
        /// Its status.
        status: u16,
        /// The server's message.
        message: String,
    },
    /// The server failed (HTTP 5xx, or 503 while the dataset is ingested).
    #[error("{url}: HTTP {status}: {message}")]
    Server {
        /// The request.
        url: String,
        /// Its status.
        status: u16,
        /// The server's message.
        message: String,
    },
    /// The connection failed or was cut.
    #[error("{url}: {detail}")]
    Transport {
        /// The request.
        url: String,
        /// What happened.
        detail: String,
    },
    /// The answer is not what the protocol says: a bad manifest, a
    /// malformed or cut stream, a damaged packet.
    #[error("{url}: {detail}")]
    Protocol {
        /// The request.
        url: String,
        /// What is wrong.
        detail: String,
    },
    /// The request was wrong before it was sent (an ROI outside the
    /// volume).
    #[error("{dataset}: {detail}")]
    Usage {
        /// The dataset.
        dataset: String,
        /// What is wrong.
        detail: String,
    },
}

impl ClientError {
    /// True when the request was at fault rather than the server or the
    /// network.
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            ClientError::Refused { .. } | ClientError::Usage { .. }
        )
    }
}

/// What a fetch asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request<'a> {
    /// Server URL, e.g. `http://127.0.0.1:8080`.
    pub url: &'a str,
    /// Dataset id.
    pub dataset: &'a str,
    /// Box in level-0 voxels; the whole volume by default.
    pub roi: Option<Box3>,
    /// Level of the ROI (0: the original voxels).
    pub level: u32,
    /// Level of a whole-volume context, coarser than `level`.
    pub context: Option<u32>,
    /// The dataset's access token, where it needs one (sent as
    /// `Authorization: Bearer`).
    pub token: Option<&'a str>,
}

/// One level of the stream, complete: all its packets arrived and decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelArrived {
    /// The level.
    pub level: u32,
    /// `"coarse"` or `"detail"` packets.
    pub kind: &'static str,
    /// Bytes of its frames.
    pub bytes: u64,
    /// Bytes of the stream so far.
    pub total: u64,
    /// Seconds since the fetch started.
    pub seconds: f64,
}

/// Fetches the ROI of `req` at its level: `on_header` sees the stream's
/// header when it arrives, `on_level` each level as it completes.
///
/// # Errors
/// A [`ClientError`] naming the request and what failed.
pub fn fetch(
    req: &Request<'_>,
    mut on_header: impl FnMut(&StreamHeader),
    mut on_level: impl FnMut(&LevelArrived),
) -> Result<Volume, ClientError> {
    let base = req.url.trim_end_matches('/');
    let dataset = req.dataset;
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let started = Instant::now();
    let manifest_url = format!("{base}/api/datasets/{dataset}");
    let bad = |url: &str, detail: String| ClientError::Protocol {
        url: url.to_owned(),
        detail,
    };
    let mut resp = get(&agent, &manifest_url, req.token)?;
    let text = resp
        .body_mut()
        .with_config()
        .limit(MAX_MANIFEST)
        .read_to_string()
        .map_err(|e| transport(&manifest_url, e))?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| bad(&manifest_url, format!("not a volstream manifest: {e}")))?;
    manifest
        .validate()
        .map_err(|e| bad(&manifest_url, e.to_string()))?;
    let roi = req.roi.unwrap_or_else(|| manifest.dims.full_box());
    roi.check_within(manifest.dims)
        .map_err(|e| ClientError::Usage {
            dataset: dataset.to_owned(),
            detail: format!("roi: {e}"),
        })?;
    let mut rec = Reconstructor::new(&manifest).map_err(|e| bad(&manifest_url, e.to_string()))?;
    let mut query = format!("roi={roi}&level={}", req.level);
    if let Some(c) = req.context {
        query.push_str(&format!("&context={c}"));
    }
    let stream_url = format!("{base}/api/datasets/{dataset}/stream?{query}");
    let mut resp = get(&agent, &stream_url, req.token)?;
    let max_frame = manifest.packets.iter().map(|p| p.length).max().unwrap_or(0);
    let mut parser = FrameParser::new(max_frame);
    let mut reader = resp.body_mut().as_reader();
    let mut buf = vec![0u8; 64 << 10];
    let label_of = |index: u32| {
        manifest.packets.get(index as usize).map(|e| {
            let kind = if e.kind == PacketKind::Coarse {
                "coarse"
            } else {
                "detail"
            };
            (e.level, kind)
        })
    };
    let mut order: Vec<u32> = Vec::new();
    let mut pos = 0usize;
    let mut level_bytes = 0u64;
    let mut total = 0u64;
    loop {
        let n = reader
            .read(&mut buf)
            .map_err(|e| transport(&stream_url, e))?;
        if n == 0 {
            break;
        }
        let events = parser
            .push(&buf[..n])
            .map_err(|e| bad(&stream_url, e.to_string()))?;
        for ev in events {
            match ev {
                Event::Header(h) => {
                    on_header(&h);
                    order = h.packets;
                }
                Event::Packet { index, bytes } => {
                    let label = label_of(index).ok_or_else(|| {
                        bad(
                            &stream_url,
                            format!("packet index {index} is not in the manifest"),
                        )
                    })?;
                    if order.get(pos) != Some(&index) {
                        return Err(bad(
                            &stream_url,
                            format!("packet {index} arrived out of the announced order"),
                        ));
                    }
                    rec.push_packet(&bytes)
                        .map_err(|e| bad(&stream_url, format!("packet {index}: {e}")))?;
                    level_bytes += bytes.len() as u64 + 8;
                    total += bytes.len() as u64 + 8;
                    pos += 1;
                    // A level is complete when its last packet (by the
                    // header's order) has arrived and been decoded.
                    if order.get(pos).and_then(|&i| label_of(i)) != Some(label) {
                        on_level(&LevelArrived {
                            level: label.0,
                            kind: label.1,
                            bytes: level_bytes,
                            total,
                            seconds: started.elapsed().as_secs_f64(),
                        });
                        level_bytes = 0;
                    }
                }
                Event::End => {}
            }
        }
    }
    if !parser.is_complete() {
        return Err(bad(
            &stream_url,
            "the stream was cut before its end frame".into(),
        ));
    }
    rec.extract(&roi, req.level)
        .map_err(|e| ClientError::Protocol {
            url: stream_url,
            detail: format!("reconstruction failed: {e}"),
        })
}

fn transport(url: &str, e: impl std::fmt::Display) -> ClientError {
    ClientError::Transport {
        url: url.to_owned(),
        detail: e.to_string(),
    }
}

/// GET `url`; a status other than 2xx becomes an error with the server's
/// message (its JSON `error`, else the body).
fn get(
    agent: &ureq::Agent,
    url: &str,
    token: Option<&str>,
) -> Result<ureq::http::Response<ureq::Body>, ClientError> {
    let mut request = agent.get(url);
    if let Some(t) = token {
        request = request.header("Authorization", &format!("Bearer {t}"));
    }
    let mut resp = request.call().map_err(|e| transport(url, e))?;
    let status = resp.status();
    if status.is_success() {
        return Ok(resp);
    }
    let body = resp
        .body_mut()
        .with_config()
        .limit(1 << 20)
        .read_to_string()
        .unwrap_or_default();
    let message = serde_json::from_str::<serde_json::Value>(&body)
        .ok()
        .and_then(|v| v["error"].as_str().map(str::to_owned))
        .unwrap_or(body)
        .trim()
        .to_owned();
    let (url, status) = (url.to_owned(), status.as_u16());
    Err(if (400..500).contains(&status) && status != 429 {
        ClientError::Refused {
            url,
            status,
            message,
        }
    } else {
        ClientError::Server {
            url,
            status,
            message,
        }
    })
}
