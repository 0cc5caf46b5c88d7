//! The volstream server.
//!
//! `volstream serve REPO` scans REPO for volumes, encodes each once into a
//! store in the cache folder (in the background, one at a time, ready ones
//! served at once), and answers the HTTP API of `docs/api.md`: the dataset
//! list, manifests, packets (by index and by byte range, cacheable
//! forever), the progressive ROI stream of `docs/protocol.md`, and
//! server-side slices, sub-volumes and the preview picture of the web
//! client's first view.
//!
//! Safety rules: binds 127.0.0.1 by default; ids are looked up in a table
//! built at startup, never joined to a path, so no request reaches a file
//! outside REPO; every request's memory is bounded (streams send packet by
//! packet, sub-volumes and ranges have size limits); a stream, a slice, a
//! sub-volume or an oblique plane stops as soon as its client goes away;
//! concurrent streams are capped (503 beyond).

mod access;
mod api;
mod error;
mod ingest;
mod preview;
/// The stream's framing (the `volstream-protocol` crate).
pub use volstream_protocol as protocol;
mod repo;

pub use access::{Access, Token};
pub use error::ApiError;
pub use ingest::Status;
pub use repo::{id_for, scan, Entry};

use axum::routing::get;
use axum::Router;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::AtomicUsize;
use std::sync::Arc;
use std::time::Duration;

/// Limits that bound what one request may cost.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Bytes per second of every stream (`--max-rate`); `None` for no pacing.
    pub max_rate: Option<u64>,
    /// Concurrent streams before 503.
    pub max_streams: usize,
    /// Largest sub-volume answer in bytes before 413.
    pub max_subvolume_bytes: u64,
    /// Largest byte range of the packet file per request before 413.
    pub max_range_bytes: u64,
    /// Memory for decoded packets kept between requests, in bytes (0:
    /// none): slices and sub-volumes of the same region then decode only
    /// what the last requests did not.
    pub decoded_cache_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_rate: None,
            max_streams: 64,
            max_subvolume_bytes: 256 << 20,
            max_range_bytes: 64 << 20,
            decoded_cache_bytes: 256 << 20,
        }
    }
}

/// How to run the server.
#[derive(Clone, Debug)]
pub struct Config {
    /// The repository folder.
    pub repo: PathBuf,
    /// Address to bind.
    pub addr: SocketAddr,
    /// Cache folder for stores (default `REPO/.volstream-cache`).
    pub cache: Option<PathBuf>,
    /// The built web client to serve at `/`, if any.
    pub web: Option<PathBuf>,
    /// Request limits.
    pub limits: Limits,
    /// Encoder options for ingest.
    pub encode: volstream_store::EncodeOptions,
    /// Where ingest decodes volumes that cannot be read in place (a large
    /// `.nii.gz`, DICOM series ...) instead of holding them in memory.
    pub spill: volstream_format::Spill,
    /// Which datasets need which token (`--tokens`; open by default).
    pub access: Access,
}

/// Errors that stop the server from starting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServerError {
    /// The repository cannot be read.
    #[error("repository {path}: {source}")]
    Repo {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The cache folder cannot be created.
    #[error("cache folder {path}: {source} (choose another with --cache DIR)")]
    Cache {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The address cannot be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// Serving failed.
    #[error("server failed: {0}")]
    Serve(std::io::Error),
}

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState {
    datasets: Arc<HashMap<String, Arc<ingest::Dataset>>>,
    order: Arc<Vec<String>>,
    limits: Arc<Limits>,
    streams: Arc<tokio::sync::Semaphore>,
    active_streams: Arc<AtomicUsize>,
    decoded: Arc<volstream_store::DecodedCache>,
    access: Arc<Access>,
}

impl AppState {
    /// Streams being sent right now.
    pub fn active_streams(&self) -> usize {
        self.active_streams
            .load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// A prepared server: the datasets found, ingest not yet started.
pub struct Server {
    state: AppState,
    datasets: Vec<Arc<ingest::Dataset>>,
    config: Config,
}

impl Server {
    /// Scans the repository and prepares the state.
    ///
    /// # Errors
    /// When the repository or the cache folder is unusable.
    pub fn new(config: Config) -> Result<Self, ServerError> {
        let repo = config
            .repo
            .canonicalize()
            .map_err(|source| ServerError::Repo {
                path: config.repo.clone(),
                source,
            })?;
        let cache = config
            .cache
            .clone()
            .unwrap_or_else(|| repo.join(".volstream-cache"));
        std::fs::create_dir_all(&cache).map_err(|source| ServerError::Cache {
            path: cache.clone(),
            source,
        })?;
        let cache = cache.canonicalize().map_err(|source| ServerError::Cache {
            path: cache.clone(),
            source,
        })?;
        let entries = repo::scan(&repo, &cache).map_err(|source| ServerError::Repo {
            path: repo.clone(),
            source,
        })?;
        let decoded = Arc::new(volstream_store::DecodedCache::new(
            config.limits.decoded_cache_bytes,
        ));
        let datasets: Vec<Arc<ingest::Dataset>> = entries
            .into_iter()
            .map(|e| {
                Arc::new(ingest::Dataset::new(
                    e,
                    &cache,
                    &config.encode,
                    decoded.clone(),
                ))
            })
            .collect();
        // Stores already in the cache are served from the first request on.
        for d in &datasets {
            ingest::load_cached(d);
        }
        let state = AppState {
            datasets: Arc::new(
                datasets
                    .iter()
                    .map(|d| (d.entry.id.clone(), d.clone()))
                    .collect(),
            ),
            order: Arc::new(datasets.iter().map(|d| d.entry.id.clone()).collect()),
            streams: Arc::new(tokio::sync::Semaphore::new(config.limits.max_streams)),
            limits: Arc::new(config.limits.clone()),
            active_streams: Arc::new(AtomicUsize::new(0)),
            decoded,
            access: Arc::new(config.access.clone()),
        };
        Ok(Self {
            state,
            datasets,
            config,
        })
    }

    /// The handler state (for tests).
    pub fn state(&self) -> AppState {
        self.state.clone()
    }

    /// Starts the background ingest thread.
    pub fn start_ingest(&self) {
        let datasets = self.datasets.clone();
        let options = self.config.encode.clone();
        let spill = self.config.spill.clone();
        std::thread::Builder::new()
            .name("volstream-ingest".into())
            .spawn(move || ingest::run(datasets, options, spill))
            .expect("spawn ingest thread");
    }

    /// The router.
    pub fn router(&self) -> Router {
        app(self.state.clone(), self.config.web.clone())
    }

    /// Binds, starts ingest and serves until SIGINT or SIGTERM. `ready` is
    /// called with the bound address (useful with port 0).
    ///
    /// # Errors
    /// When binding or serving fails.
    pub async fn run(self, ready: impl FnOnce(SocketAddr)) -> Result<(), ServerError> {
        let listener = tokio::net::TcpListener::bind(self.config.addr)
            .await
            .map_err(|source| ServerError::Bind {
                addr: self.config.addr,
                source,
            })?;
        let addr = listener.local_addr().map_err(ServerError::Serve)?;
        tracing::info!(%addr, datasets = self.datasets.len(), "listening");
        self.start_ingest();
        ready(addr);
        // Small frames go out at once (no Nagle stall with delayed ACKs).
        let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
            let _ = tcp.set_nodelay(true);
        });
        axum::serve(listener, self.router())
            .with_graceful_shutdown(shutdown_signal())
            .await
            .map_err(ServerError::Serve)?;
        tracing::info!("stopped");
        Ok(())
    }
}

/// The router of the API and, when built, the web client.
pub fn app(state: AppState, web: Option<PathBuf>) -> Router {
    let bounded = Router::new()
        .route("/api/datasets", get(api::list))
        .route("/api/datasets/{id}", get(api::manifest))
        .route("/api/datasets/{id}/packets/{n}", get(api::packet))
        .route("/api/datasets/{id}/packets.bin", get(api::packet_file))
        .route("/api/datasets/{id}/slice", get(api::slice))
        .route("/api/datasets/{id}/oblique", get(api::oblique))
        .route("/api/datasets/{id}/preview.png", get(api::preview))
        .route("/api/datasets/{id}/subvolume", get(api::subvolume))
        .route("/api/openapi.json", get(api::openapi))
        .route("/api/status", get(api::status))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            Duration::from_secs(120),
        ));
    // Streams are long by design: paced, not timed out.
    let streaming = Router::new().route("/api/datasets/{id}/stream", get(api::stream));
    let mut router = bounded
        .merge(streaming)
        .route("/api", get(api::fallback))
        .route("/api/{*rest}", get(api::fallback));
    router = match web.filter(|w| w.join("index.html").is_file()) {
        Some(dir) => router.fallback_service(
            tower_http::services::ServeDir::new(&dir)
                .fallback(tower_http::services::ServeFile::new(dir.join("index.html"))),
        ),
        None => router
            .route("/", get(api::index_page))
            .fallback(api::fallback),
    };
    router
        .with_state(state)
        .layer(tower_http::trace::TraceLayer::new_for_http())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
    tracing::info!("shutting down");
}
