//! `serve` and `fetch`.

use crate::commands::prepare_for_output;
use crate::failure::{Failure, WithPath};
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    /// zstd's level in the stores it encodes.
    pub zstd_level: i32,
    /// The tokens file.
    pub tokens: Option<PathBuf>,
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
            zstd_level: a.zstd_level,
            ..volstream_store::EncodeOptions::default()
        },
        spill: crate::commands::spill_from_env_telling(|m| tracing::info!("{m}"))?,
        access: match &a.tokens {
            None => volstream_server::Access::open(),
            Some(path) => volstream_server::Access::load(path).map_err(Failure::usage)?,
        },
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

/// `volstream fetch`: the client crate's fetch, a line per level as it
/// completes, then the output file.
pub fn fetch(req: &volstream_client::Request<'_>, output: &Path) -> Result<(), Failure> {
    let started = Instant::now();
    let dataset = req.dataset;
    let vol = volstream_client::fetch(
        req,
        |h| {
            eprintln!(
                "stream: {} packets, {} bytes",
                h.packets.len(),
                h.total_bytes
            )
        },
        |l| {
            println!(
                "level {:>2} {:<7} {:>10} bytes  {:>10} total  {:>8.3} s",
                l.level, l.kind, l.bytes, l.total, l.seconds
            )
        },
    )
    .map_err(|e| {
        if e.is_usage() {
            Failure::usage(e.to_string())
        } else {
            Failure::runtime(e.to_string())
        }
    })?;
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
