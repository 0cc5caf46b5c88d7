//! The HTTP handlers (documented in `docs/api.md` and `openapi.json`).

use crate::access::Token;
use crate::error::ApiError;
use crate::ingest::{Dataset, Status};
use crate::preview;
use crate::protocol::{self, StreamHeader};
use crate::AppState;
use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::Json;
use bytes::Bytes;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};
use volstream_store::Store;
use volstream_volume::{Axis, Box3, Image2D};

type Params = Query<HashMap<String, String>>;

/// The dataset `id`, where the request's token may see it (else it is
/// answered as an unknown id: docs/api.md, access tokens).
fn dataset(state: &AppState, id: &str, token: &Token) -> Result<Arc<Dataset>, ApiError> {
    state
        .datasets
        .get(id)
        .filter(|_| state.access.allows(id, token))
        .cloned()
        .ok_or_else(|| ApiError::not_found(format!("no dataset with id {id:?}")))
}

fn ready(
    state: &AppState,
    id: &str,
    token: &Token,
) -> Result<(Arc<Dataset>, Arc<Store>), ApiError> {
    let d = dataset(state, id, token)?;
    if let Some(store) = d.ready_store() {
        return Ok((d, store));
    }
    let status = d.status.read().map(|s| s.clone()).unwrap_or(Status::Queued);
    Err(match status {
        Status::Failed { error } => ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("dataset {id:?} failed to load: {error}"),
        ),
        Status::Ingesting { progress } => ApiError::unavailable(
            format!("dataset {id:?} is ingesting ({:.0} %)", progress * 100.0),
            1,
        ),
        _ => ApiError::unavailable(format!("dataset {id:?} is queued for ingest"), 2),
    })
}

/// The JSON of one dataset in the list.
pub fn dataset_json(d: &Dataset) -> serde_json::Value {
    let status = d.status.read().map(|s| s.clone()).unwrap_or(Status::Queued);
    let facts = d.facts.read().map(|f| f.clone()).unwrap_or_default();
    let store = d.ready_store();
    let (status_name, progress, error) = match &status {
        Status::Queued => ("queued", 0.0, None),
        Status::Ingesting { progress } => ("ingesting", *progress, None),
        Status::Ready => ("ready", 1.0, None),
        Status::Failed { error } => ("failed", 0.0, Some(error.clone())),
    };
    serde_json::json!({
        "id": d.entry.id,
        "name": d.entry.name,
        "status": status_name,
        "progress": progress,
        "error": error,
        "dims": facts.dims.map(|d| d.to_array()),
        "voxel": facts.voxel.map(|v| v.name()),
        "spacing": facts.spacing,
        "original_bytes": facts.original_bytes,
        "compressed_bytes": store.as_ref().map(|s| s.manifest().compressed_bytes),
        "levels": store.as_ref().map(|s| s.manifest().levels),
        "from_cache": *d.from_cache.read().expect("lock"),
    })
}

/// `GET /api/datasets`.
pub async fn list(State(state): State<AppState>, token: Token) -> Json<serde_json::Value> {
    Json(serde_json::Value::Array(
        visible(&state, &token)
            .map(|id| dataset_json(&state.datasets[id]))
            .collect(),
    ))
}

/// The ids the request's token may see, in repository order.
fn visible<'a>(state: &'a AppState, token: &'a Token) -> impl Iterator<Item = &'a String> {
    state
        .order
        .iter()
        .filter(move |id| state.access.allows(id, token))
}

/// `Cache-Control` scope of a dataset's answers: `private` where a token
/// is needed, so that no shared cache hands them to others.
fn scope(state: &AppState, id: &str) -> &'static str {
    if state.access.is_public(id) {
        "public"
    } else {
        "private"
    }
}

/// `GET /api/status`: what the server is doing: streams being sent, and
/// what the decoded-packet cache holds and how it has served.
pub async fn status(State(state): State<AppState>) -> Json<serde_json::Value> {
    let c = state.decoded.stats();
    Json(serde_json::json!({
        "active_streams": state.active_streams(),
        "max_streams": state.limits.max_streams,
        "decoded_cache": {
            "entries": c.entries,
            "bytes": c.bytes,
            "budget": c.budget,
            "hits": c.hits,
            "misses": c.misses,
            "waits": c.waits,
        },
    }))
}

/// `GET /api/datasets/{id}`: the manifest.
pub async fn manifest(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let body = serde_json::to_vec(store.manifest()).map_err(ApiError::internal)?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response())
}

fn etag(store: &Store, what: &str) -> String {
    format!("\"{}-{what}\"", store.manifest().checksum)
}

fn immutable_headers(resp: &mut Response, tag: &str, scope: &str) {
    let h = resp.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&format!("{scope}, max-age=31536000, immutable")) {
        h.insert(header::CACHE_CONTROL, v);
    }
    if let Ok(v) = HeaderValue::from_str(tag) {
        h.insert(header::ETAG, v);
    }
}

fn not_modified(headers: &HeaderMap, tag: &str) -> bool {
    headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag || t.trim() == "*"))
}

/// `GET /api/datasets/{id}/packets/{n}`.
pub async fn packet(
    State(state): State<AppState>,
    Path((id, n)): Path<(String, String)>,
    token: Token,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let count = store.manifest().packets.len();
    let n: usize = n.parse().ok().filter(|&n| n < count).ok_or_else(|| {
        ApiError::not_found(format!("dataset {id:?} has packets 0..{count}, not {n:?}"))
    })?;
    let tag = etag(&store, &format!("p{n}"));
    if not_modified(&headers, &tag) {
        let mut resp = StatusCode::NOT_MODIFIED.into_response();
        immutable_headers(&mut resp, &tag, scope(&state, &id));
        return Ok(resp);
    }
    let bytes = blocking(move || store.read_packet(n).map_err(ApiError::internal)).await?;
    let mut resp = ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
    immutable_headers(&mut resp, &tag, scope(&state, &id));
    Ok(resp)
}

/// `GET /api/datasets/{id}/packets.bin`: the packet file, with single
/// HTTP Range requests (`bytes=a-b`, `bytes=a-`, `bytes=-n`).
pub async fn packet_file(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let total = store.manifest().compressed_bytes;
    let tag = etag(&store, "all");
    if not_modified(&headers, &tag) {
        let mut resp = StatusCode::NOT_MODIFIED.into_response();
        immutable_headers(&mut resp, &tag, scope(&state, &id));
        return Ok(resp);
    }
    let range = match headers.get(header::RANGE).and_then(|v| v.to_str().ok()) {
        None => None,
        Some(r) => Some(parse_range(r, total).ok_or_else(|| {
            ApiError::new(
                StatusCode::RANGE_NOT_SATISFIABLE,
                format!("range {r:?} is not satisfiable for {total} bytes"),
            )
        })?),
    };
    let (start, end) = range.unwrap_or((0, total));
    if end - start > state.limits.max_range_bytes {
        return Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "range of {} bytes is above the limit of {} bytes; ask for less",
                end - start,
                state.limits.max_range_bytes
            ),
        ));
    }
    let s2 = store.clone();
    let bytes =
        blocking(move || read_range(&s2, start, end - start).map_err(ApiError::internal)).await?;
    let mut resp = (
        [
            (header::CONTENT_TYPE, "application/octet-stream"),
            (header::ACCEPT_RANGES, "bytes"),
        ],
        bytes,
    )
        .into_response();
    if range.is_some() {
        *resp.status_mut() = StatusCode::PARTIAL_CONTENT;
        if let Ok(v) =
            HeaderValue::from_str(&format!("bytes {start}-{}/{total}", end.saturating_sub(1)))
        {
            resp.headers_mut().insert(header::CONTENT_RANGE, v);
        }
    }
    immutable_headers(&mut resp, &tag, scope(&state, &id));
    Ok(resp)
}

fn read_range(store: &Store, start: u64, len: u64) -> std::io::Result<Vec<u8>> {
    use std::os::unix::fs::FileExt;
    let file = std::fs::File::open(store.dir().join(volstream_store::PACKETS_FILE))?;
    let mut buf = vec![0u8; usize::try_from(len).map_err(std::io::Error::other)?];
    file.read_exact_at(&mut buf, start)?;
    Ok(buf)
}

/// Parses a single byte range into `[start, end)`.
pub fn parse_range(spec: &str, total: u64) -> Option<(u64, u64)> {
    let spec = spec.trim().strip_prefix("bytes=")?;
    if spec.contains(',') {
        return None;
    }
    let (a, b) = spec.split_once('-')?;
    let (start, end) = if a.is_empty() {
        let n: u64 = b.parse().ok()?;
        (total.saturating_sub(n), total)
    } else {
        let start: u64 = a.parse().ok()?;
        let end = if b.is_empty() {
            total
        } else {
            b.parse::<u64>().ok()?.saturating_add(1).min(total)
        };
        (start, end)
    };
    (start < end && end <= total).then_some((start, end))
}

fn parse_roi_param(p: &HashMap<String, String>, store: &Store) -> Result<Box3, ApiError> {
    let dims = store.manifest().dims;
    match p.get("roi") {
        None => Ok(dims.full_box()),
        Some(s) => {
            let roi: Box3 = s
                .parse()
                .map_err(|e| ApiError::bad_request(format!("roi: {e}")))?;
            roi.check_within(dims)
                .map_err(|e| ApiError::bad_request(format!("roi: {e}")))?;
            Ok(roi)
        }
    }
}

fn parse_level_param(
    p: &HashMap<String, String>,
    name: &str,
    store: &Store,
) -> Result<Option<u32>, ApiError> {
    let levels = store.manifest().levels;
    match p.get(name) {
        None => Ok(None),
        Some(s) => {
            let v: u32 = s.parse().map_err(|_| {
                ApiError::bad_request(format!("{name}: {s:?} is not a level (0..={levels})"))
            })?;
            if v > levels {
                return Err(ApiError::bad_request(format!(
                    "{name}: {v} is beyond the coarsest level {levels}"
                )));
            }
            Ok(Some(v))
        }
    }
}

/// `GET /api/datasets/{id}/stream?roi=..&level=T[&context=C]`.
pub async fn stream(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    Query(p): Params,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let roi = parse_roi_param(&p, &store)?;
    let level = parse_level_param(&p, "level", &store)?.unwrap_or(0);
    let context = parse_level_param(&p, "context", &store)?;
    if let Some(c) = context {
        if c <= level {
            return Err(ApiError::bad_request(format!(
                "context: level {c} must be coarser than level {level}"
            )));
        }
    }
    let order = volstream_codec::plan(store.manifest(), &roi, level, context)
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    let permit = state.streams.clone().try_acquire_owned().map_err(|_| {
        ApiError::unavailable(
            format!(
                "too many concurrent streams (limit {}); retry shortly",
                state.limits.max_streams
            ),
            1,
        )
    })?;
    let packets = &store.manifest().packets;
    let total_bytes = order.iter().map(|&i| u64::from(packets[i].length)).sum();
    let header = StreamHeader {
        packets: order.iter().map(|&i| i as u32).collect(),
        total_bytes,
        level,
        context,
        roi: [
            roi.min[0], roi.min[1], roi.min[2], roi.max[0], roi.max[1], roi.max[2],
        ],
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(4);
    let rate = state.limits.max_rate;
    let active = state.active_streams.clone();
    active.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let _guard = Decrement(active);
        let mut pacer = Pacer::new(rate);
        let mut send = |b: Vec<u8>| -> bool {
            // Split into small pieces so pacing is smooth and a gone client
            // is noticed within one piece.
            for piece in b.chunks(16 << 10) {
                pacer.wait(piece.len());
                if tx.blocking_send(Ok(Bytes::copy_from_slice(piece))).is_err() {
                    return false;
                }
            }
            true
        };
        if !send(protocol::encode_header(&header)) {
            return;
        }
        for &i in &order {
            let bytes = match store.read_packet(i) {
                Ok(b) => b,
                Err(e) => {
                    tracing::error!(packet = i, error = %e, "stream read failed");
                    let _ = tx.blocking_send(Err(std::io::Error::other(e.to_string())));
                    return;
                }
            };
            let mut frame = protocol::frame_prefix(i as u32, bytes.len() as u32).to_vec();
            frame.extend_from_slice(&bytes);
            if !send(frame) {
                tracing::debug!("client went away; stream stopped");
                return;
            }
        }
        send(protocol::end_frame().to_vec());
    });
    let body = Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
    Ok((
        [
            (header::CONTENT_TYPE, "application/x-volstream-stream"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        body,
    )
        .into_response())
}

struct Decrement(Arc<std::sync::atomic::AtomicUsize>);
impl Drop for Decrement {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

/// Paces a stream to a byte rate.
struct Pacer {
    rate: Option<u64>,
    start: Instant,
    sent: u64,
}

impl Pacer {
    fn new(rate: Option<u64>) -> Self {
        Self {
            rate: rate.filter(|&r| r > 0),
            start: Instant::now(),
            sent: 0,
        }
    }
    fn wait(&mut self, bytes: usize) {
        self.sent += bytes as u64;
        if let Some(rate) = self.rate {
            let due = Duration::from_secs_f64(self.sent as f64 / rate as f64);
            let now = self.start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

/// `GET /api/datasets/{id}/slice?axis=x|y|z&index=N[&level=T][&window=LO,HI]`:
/// a PNG cut on the server from only the packets the plane touches. `index`
/// is in level-0 voxels (divided by 2^T at level T, like ROIs).
pub async fn slice(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    Query(p): Params,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let axis: Axis = p
        .get("axis")
        .ok_or_else(|| ApiError::bad_request("axis: missing; expected x, y or z"))?
        .parse()
        .map_err(|e: String| ApiError::bad_request(format!("axis: {e}")))?;
    let dims = store.manifest().dims;
    let index: usize = p
        .get("index")
        .ok_or_else(|| ApiError::bad_request("index: missing"))?
        .parse()
        .map_err(|_| ApiError::bad_request("index: not a non-negative integer"))?;
    let plane = dims.plane_box(axis, index).ok_or_else(|| {
        ApiError::bad_request(format!(
            "index: {index} is beyond the extent {} along {axis}",
            dims.get(axis)
        ))
    })?;
    let level = parse_level_param(&p, "level", &store)?.unwrap_or(0);
    let window = window_param(&p)?;
    // The decode stops before its next packet once the client is gone.
    let (_gone_on_drop, gone) = ClientGone::watch();
    let png = blocking(move || {
        let stop = || gone.is_set();
        let vol = store
            .decode_until(level, Some(plane), &stop)
            .map_err(ApiError::internal)?;
        let image = vol.slice(axis, 0).map_err(ApiError::internal)?;
        cross_section_png(image, window, &store)
    })
    .await?;
    Ok(png_response(png, scope(&state, &id)))
}

/// Whether a request's client has gone away: set when the guard that
/// [`ClientGone::watch`] returns is dropped, as a handler's locals are when
/// its client disconnects or the request times out. The blocking work of
/// the handler polls it to stop early.
struct ClientGone(Arc<std::sync::atomic::AtomicBool>);

impl ClientGone {
    /// The flag, and the guard (kept by the handler) that sets it.
    fn watch() -> (SetOnDrop, ClientGone) {
        let flag = Arc::new(std::sync::atomic::AtomicBool::new(false));
        (SetOnDrop(flag.clone()), ClientGone(flag))
    }

    fn is_set(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Sets its flag when dropped.
struct SetOnDrop(Arc<std::sync::atomic::AtomicBool>);

impl Drop for SetOnDrop {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// The `window` parameter, where given.
fn window_param(p: &HashMap<String, String>) -> Result<Option<(f64, f64)>, ApiError> {
    p.get("window")
        .map(|w| parse_window(w).map_err(|e| ApiError::bad_request(format!("window: {e}"))))
        .transpose()
}

/// A cross-section as PNG (`docs/api.md`): windowed to 8 bits where asked,
/// wide types rescaled from the store's value range.
fn cross_section_png(
    mut image: Image2D,
    window: Option<(f64, f64)>,
    store: &Store,
) -> Result<Vec<u8>, ApiError> {
    if let Some((lo, hi)) = window {
        image = image
            .window_to_u8(lo, hi)
            .map_err(|e| ApiError::bad_request(format!("window: {e}")))?;
    }
    let [lo, hi] = store.manifest().value_range;
    let mut out = Vec::new();
    volstream_format::png_out::encode(&image, (lo, hi), &mut out).map_err(ApiError::internal)?;
    Ok(out)
}

fn png_response(png: Vec<u8>, scope: &str) -> Response {
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("{scope}, max-age=3600")) {
        resp.headers_mut().insert(header::CACHE_CONTROL, v);
    }
    resp
}

/// `GET /api/datasets/{id}/oblique?origin=X,Y,Z&u=..&v=..&size=W,H[&level=T][&interp=linear|nearest][&window=LO,HI]`:
/// a PNG of any plane, pixel `(i, j)` at level-0 voxel coordinates
/// `origin + i·u + j·v` (row 0 at the top), cut on the server from only the
/// packets its samples need ([`Store::oblique`]).
pub async fn oblique(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    Query(p): Params,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let vec3 = |name: &str| -> Result<[f64; 3], ApiError> {
        let s = p
            .get(name)
            .ok_or_else(|| ApiError::bad_request(format!("{name}: missing; expected A,B,C")))?;
        volstream_store::parse_vec3(s).map_err(|e| ApiError::bad_request(format!("{name}: {e}")))
    };
    let (origin, u, v) = (vec3("origin")?, vec3("u")?, vec3("v")?);
    let size = p
        .get("size")
        .ok_or_else(|| ApiError::bad_request("size: missing; expected W,H"))?;
    let (width, height) = volstream_store::parse_size(size)
        .map_err(|e| ApiError::bad_request(format!("size: {e}")))?;
    let plane = volstream_store::Plane {
        origin,
        u,
        v,
        width,
        height,
    };
    plane
        .check()
        .map_err(|e| ApiError::bad_request(format!("size: {e}")))?;
    let level = parse_level_param(&p, "level", &store)?.unwrap_or(0);
    let interpolation: volstream_store::Interpolation = match p.get("interp") {
        None => Default::default(),
        Some(s) => s
            .parse()
            .map_err(|e: String| ApiError::bad_request(format!("interp: {e}")))?,
    };
    let window = window_param(&p)?;
    // The decode stops before its next layer of tiles once the client is
    // gone.
    let (_gone_on_drop, gone) = ClientGone::watch();
    let png = blocking(move || {
        let stop = || gone.is_set();
        let image = store
            .oblique_until(&plane, level, interpolation, &stop)
            .map_err(ApiError::internal)?;
        cross_section_png(image, window, &store)
    })
    .await?;
    Ok(png_response(png, scope(&state, &id)))
}

/// `GET /api/datasets/{id}/preview.png[?camera=..][&window=LO,HI]`: a
/// maximum-intensity projection of the coarse band seen through the web
/// client's first 3-D view (see `preview.rs`), for the page to show before
/// its own first frame is drawn.
pub async fn preview(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    Query(p): Params,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let (d, store) = ready(&state, &id, &token)?;
    let camera = match p.get("camera") {
        None => None,
        Some(c) => Some(
            c.parse::<preview::Camera>()
                .map_err(|e| ApiError::bad_request(format!("camera: {e}")))?,
        ),
    };
    let window = window_param(&p)?;
    // The picture depends on the store, the parameters and the renderer.
    let key = format!("{}{camera:?}{window:?}", preview::VERSION);
    let tag = etag(
        &store,
        &format!("preview-{:08x}", crc32c::crc32c(key.as_bytes())),
    );
    let headers_of = |resp: &mut Response| {
        let h = resp.headers_mut();
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
        if let Ok(v) = HeaderValue::from_str(&tag) {
            h.insert(header::ETAG, v);
        }
    };
    if not_modified(&headers, &tag) {
        let mut resp = StatusCode::NOT_MODIFIED.into_response();
        headers_of(&mut resp);
        return Ok(resp);
    }
    // The default picture is made once per dataset, by the ingest thread as
    // soon as the dataset is ready (ingest::cache_preview).
    let default = camera.is_none() && window.is_none();
    let cached = if default { d.cached_preview() } else { None };
    let png = match cached {
        Some(png) => png,
        None => {
            let d = d.clone();
            blocking(move || {
                let png = Bytes::from(preview::render_png(&store, camera, window).map_err(
                    |e| match e {
                        preview::PreviewError::TooLarge { .. } => ApiError::new(
                            StatusCode::PAYLOAD_TOO_LARGE,
                            format!("preview of dataset {id:?}: {e}"),
                        ),
                        other => ApiError::internal(format!("preview of {id:?}: {other}")),
                    },
                )?);
                if default {
                    d.set_cached_preview(png.clone());
                }
                Ok(png)
            })
            .await?
        }
    };
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    headers_of(&mut resp);
    Ok(resp)
}

fn parse_window(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or("expected LO,HI")?;
    let lo: f64 = a.trim().parse().map_err(|_| "LO is not a number")?;
    let hi: f64 = b.trim().parse().map_err(|_| "HI is not a number")?;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err("expected LO < HI".into());
    }
    Ok((lo, hi))
}

/// `GET /api/datasets/{id}/subvolume?roi=..&level=T&format=raw|nii`.
pub async fn subvolume(
    State(state): State<AppState>,
    Path(id): Path<String>,
    token: Token,
    Query(p): Params,
) -> Result<Response, ApiError> {
    let (_, store) = ready(&state, &id, &token)?;
    let roi = match p.get("roi") {
        Some(_) => parse_roi_param(&p, &store)?,
        None => {
            return Err(ApiError::bad_request(
                "roi: missing; expected X0,Y0,Z0,X1,Y1,Z1",
            ))
        }
    };
    let level = parse_level_param(&p, "level", &store)?.unwrap_or(0);
    let format = p.get("format").map_or("raw", String::as_str);
    if format != "raw" && format != "nii" {
        return Err(ApiError::bad_request(format!(
            "format: {format:?} is not raw or nii"
        )));
    }
    let nii = format == "nii";
    let voxel = store.manifest().voxel;
    let out_dims = roi.at_level(level).dims();
    let bytes = out_dims.byte_len(voxel).map_or(u64::MAX, |n| n as u64);
    if bytes > state.limits.max_subvolume_bytes {
        return Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "sub-volume of {out_dims} {voxel} voxels is {bytes} bytes, above the limit of {} bytes; use a smaller roi, a coarser level, or the stream endpoint",
                state.limits.max_subvolume_bytes
            ),
        ));
    }
    // The decode stops before its next packet once the client is gone.
    let (_gone_on_drop, gone) = ClientGone::watch();
    let body = blocking(move || {
        let stop = || gone.is_set();
        let vol = store
            .decode_until(level, Some(roi), &stop)
            .map_err(ApiError::internal)?;
        if nii {
            let mut out = Vec::new();
            volstream_format::nifti::write_to(&vol, &mut out).map_err(ApiError::internal)?;
            Ok(out)
        } else {
            Ok(vol.into_data())
        }
    })
    .await?;
    let dims = format!("{},{},{}", out_dims.x, out_dims.y, out_dims.z);
    let mut resp = ([(header::CONTENT_TYPE, "application/octet-stream")], body).into_response();
    let h = resp.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&dims) {
        h.insert("x-volstream-dims", v);
    }
    h.insert("x-volstream-voxel", HeaderValue::from_static(voxel.name()));
    let name = if nii {
        format!("{id}.nii")
    } else {
        format!("{id}.raw")
    };
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}

/// `GET /api/openapi.json`.
pub async fn openapi() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        include_str!("openapi.json"),
    )
        .into_response()
}

/// `GET /` when no web client is built: a plain page listing the datasets.
pub async fn index_page(State(state): State<AppState>, token: Token) -> Html<String> {
    let mut rows = String::new();
    for id in visible(&state, &token) {
        let j = dataset_json(&state.datasets[id]);
        rows.push_str(&format!(
            "<tr><td><code>{}</code></td><td>{}</td><td>{}</td><td>{}</td></tr>",
            html_escape(id),
            html_escape(&state.datasets[id].entry.name),
            j["status"].as_str().unwrap_or(""),
            j["dims"]
                .as_array()
                .map(|a| a
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join(" x "))
                .unwrap_or_default()
        ));
    }
    Html(format!(
        "<!doctype html><meta charset=utf-8><title>volstream</title><h1>volstream</h1>\
         <p>The web client is not built (run <code>make run</code>). API: <a href=/api/datasets>/api/datasets</a>, \
         <a href=/api/openapi.json>/api/openapi.json</a>.</p><table><tr><th>id<th>file<th>status<th>dims</tr>{rows}</table>"
    ))
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Unknown routes: JSON 404.
pub async fn fallback() -> ApiError {
    ApiError::not_found("no such endpoint; see /api/openapi.json")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("bytes=0-9", 100), Some((0, 10)));
        assert_eq!(parse_range("bytes=90-", 100), Some((90, 100)));
        assert_eq!(parse_range("bytes=-10", 100), Some((90, 100)));
        assert_eq!(parse_range("bytes=95-200", 100), Some((95, 100)));
        assert_eq!(parse_range("bytes=100-", 100), None);
        assert_eq!(parse_range("bytes=0-1,5-6", 100), None);
        assert_eq!(parse_range("items=0-1", 100), None);
    }
}
