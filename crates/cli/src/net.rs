//! `serve` and `fetch`.

use crate::commands::prepare_for_output;
use crate::failure::{Failure, WithPath};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;
use volstream_codec::{Manifest, PacketKind, Reconstructor};
use volstream_server::protocol::{Event, FrameParser};
use volstream_volume::Box3;

/// Options of `volstream serve`.
pub struct ServeArgs {
    /// Repository.
    pub repo: PathBuf,
    /// Address.
    pub addr: std::net::SocketAddr,
    /// Cache folder.
    pub cache: Option<PathBuf>,
    /// Pacing.
    pub max_rate: Option<u64>,
    /// Web client folder.
    pub web: Option<PathBuf>,
    /// Stream cap.
    pub max_streams: usize,
    /// Sub-volume cap.
    pub max_subvolume_bytes: u64,
    /// Decoded-packet cache budget.
    pub decoded_cache_bytes: usize,
    /// Packet codec of the stores it encodes.
    pub codec: crate::args::CodecChoice,
}

fn default_web_dir() -> Option<PathBuf> {
    let mut candidates = vec![PathBuf::from("web/dist")];
    if let Ok(exe) = std::env::current_exe() {
        // target/release/volstream -> ../../web/dist
        if let Some(root) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
            candidates.push(root.join("web/dist"));
        }
    }
    candidates
        .into_iter()
        .find(|p| p.join("index.html").is_file())
}

/// `volstream serve`.
pub fn serve(a: ServeArgs) -> Result<(), Failure> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    let web = a.web.or_else(default_web_dir);
    let config = volstream_server::Config {
        repo: a.repo.clone(),
        addr: a.addr,
        cache: a.cache,
        web,
        limits: volstream_server::Limits {
            max_rate: a.max_rate,
            max_streams: a.max_streams.max(1),
            max_subvolume_bytes: a.max_subvolume_bytes,
            decoded_cache_bytes: a.decoded_cache_bytes,
            ..volstream_server::Limits::default()
        },
        encode: volstream_store::EncodeOptions {
            codec: a.codec.into(),
            ..volstream_store::EncodeOptions::default()
        },
        spill: crate::commands::spill_from_env_telling(|m| tracing::info!("{m}"))?,
    };
    let server =
        volstream_server::Server::new(config).map_err(|e| Failure::usage(e.to_string()))?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| Failure::runtime(format!("cannot start the runtime: {e}")))?;
    rt.block_on(server.run(|addr| {
        println!("volstream: serving {} at http://{addr}/", a.repo.display());
    }))
    .map_err(|e| match e {
        volstream_server::ServerError::Bind { .. } => Failure::usage(e.to_string()),
        other => Failure::runtime(other.to_string()),
    })
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into()
}

fn get(agent: &ureq::Agent, url: &str) -> Result<ureq::http::Response<ureq::Body>, Failure> {
    let resp = agent
        .get(url)
        .call()
        .map_err(|e| Failure::runtime(format!("{url}: {e}")))?;
    let status = resp.status();
    if !status.is_success() {
        let mut resp = resp;
        let body = resp.body_mut().read_to_string().unwrap_or_default();
        let msg = serde_json::from_str::<serde_json::Value>(&body)
            .ok()
            .and_then(|v| v["error"].as_str().map(str::to_owned))
            .unwrap_or(body);
        let text = format!("{url}: HTTP {}: {}", status.as_u16(), msg.trim());
        return Err(if status.is_client_error() {
            Failure::usage(text)
        } else {
            Failure::runtime(text)
        });
    }
    Ok(resp)
}

/// `volstream fetch`.
pub fn fetch(
    url: &str,
    dataset: &str,
    roi: Option<Box3>,
    level: u32,
    context: Option<u32>,
    output: &Path,
) -> Result<(), Failure> {
    let base = url.trim_end_matches('/');
    let agent = agent();
    let started = Instant::now();
    let manifest_url = format!("{base}/api/datasets/{dataset}");
    let mut resp = get(&agent, &manifest_url)?;
    let text = resp
        .body_mut()
        .with_config()
        .limit(256 << 20)
        .read_to_string()
        .map_err(|e| Failure::runtime(format!("{manifest_url}: {e}")))?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| Failure::runtime(format!("{manifest_url}: not a volstream manifest: {e}")))?;
    manifest
        .validate()
        .map_err(|e| Failure::runtime(format!("{manifest_url}: {e}")))?;
    let roi = roi.unwrap_or_else(|| manifest.dims.full_box());
    roi.check_within(manifest.dims)
        .map_err(|e| Failure::usage(format!("{dataset}: roi: {e}")))?;
    let mut rec = Reconstructor::new(&manifest)
        .map_err(|e| Failure::runtime(format!("{manifest_url}: {e}")))?;
    let mut query = format!("roi={roi}&level={level}");
    if let Some(c) = context {
        query.push_str(&format!("&context={c}"));
    }
    let stream_url = format!("{base}/api/datasets/{dataset}/stream?{query}");
    let mut resp = get(&agent, &stream_url)?;
    let max_frame = manifest.packets.iter().map(|p| p.length).max().unwrap_or(0) as u32;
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
    // A level's line is printed when its last packet (by the header's
    // order) has arrived and been decoded.
    let report = |label: (u32, &str), bytes: u64, total: u64| {
        println!(
            "level {:>2} {:<7} {:>10} bytes  {:>10} total  {:>8.3} s",
            label.0,
            label.1,
            bytes,
            total,
            started.elapsed().as_secs_f64()
        );
    };
    loop {
        let n = reader
            .read(&mut buf)
            .map_err(|e| Failure::runtime(format!("{stream_url}: {e}")))?;
        if n == 0 {
            break;
        }
        for ev in parser
            .push(&buf[..n])
            .map_err(|e| Failure::runtime(format!("{stream_url}: {e}")))?
        {
            match ev {
                Event::Header(h) => {
                    eprintln!(
                        "stream: {} packets, {} bytes",
                        h.packets.len(),
                        h.total_bytes
                    );
                    order = h.packets;
                }
                Event::Packet { index, bytes } => {
                    let label = label_of(index).ok_or_else(|| {
                        Failure::runtime(format!(
                            "{stream_url}: packet index {index} is not in the manifest"
                        ))
                    })?;
                    if order.get(pos) != Some(&index) {
                        return Err(Failure::runtime(format!(
                            "{stream_url}: packet {index} arrived out of the announced order"
                        )));
                    }
                    rec.push_packet(&bytes).map_err(|e| {
                        Failure::runtime(format!("{stream_url}: packet {index}: {e}"))
                    })?;
                    level_bytes += bytes.len() as u64 + 8;
                    total += bytes.len() as u64 + 8;
                    pos += 1;
                    let next = order.get(pos).and_then(|&i| label_of(i));
                    if next != Some(label) {
                        report(label, level_bytes, total);
                        level_bytes = 0;
                    }
                }
                Event::End => {}
            }
        }
    }
    if !parser.is_complete() {
        return Err(Failure::runtime(format!(
            "{stream_url}: the stream was cut before its end frame"
        )));
    }
    let vol = rec
        .extract(&roi, level)
        .map_err(|e| Failure::runtime(format!("{dataset}: reconstruction failed: {e}")))?;
    let vol = prepare_for_output(vol, Path::new(dataset), output, None)?;
    volstream_format::write_path(&vol, output, None).at(output)?;
    println!(
        "wrote {} ({} in {:.3} s)",
        output.display(),
        vol.dims(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
