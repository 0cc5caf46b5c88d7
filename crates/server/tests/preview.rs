//! `GET /api/datasets/{id}/preview.png` against a real server on an
//! ephemeral loopback port: the PNG decodes, has the preview's size and
//! the volume's aspect, is not uniform, shows a synthetic volume's bright
//! corner where the web client's first 3-D view shows it, works for every
//! voxel type the store holds, and errors are JSON.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};
use volstream_server::{Config, Limits, Server};
use volstream_volume::{Dims, Metadata, Orientation, Space, Volume, VoxelType};

/// The preview's height (`preview::HEIGHT`).
const HEIGHT: u32 = 256;

/// Starts `volstream serve` on `repo` in a thread of its own (it lives
/// until the test process ends) and waits until no dataset is queued or
/// ingesting.
fn serve(repo: &Path, cache: &Path) -> SocketAddr {
    let server = Server::new(Config {
        repo: repo.to_owned(),
        addr: "127.0.0.1:0".parse().unwrap(),
        cache: Some(cache.to_owned()),
        web: None,
        limits: Limits::default(),
        encode: volstream_store::EncodeOptions::default(),
        spill: volstream_format::Spill::default(),
        access: volstream_server::Access::open(),
    })
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
            .block_on(server.run(move |addr| tx.send(addr).unwrap()))
            .unwrap();
    });
    let addr = rx.recv_timeout(Duration::from_secs(30)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let (_, _, body) = get(addr, "/api/datasets", &[]);
        let list: serde_json::Value = serde_json::from_slice(&body).unwrap();
        if list
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d["status"] == "ready" || d["status"] == "failed")
        {
            return addr;
        }
        assert!(Instant::now() < deadline, "not ingested: {list}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A GET over HTTP/1.1: status, headers (lower-case names), body.
fn get(
    addr: SocketAddr,
    path: &str,
    extra: &[(&str, &str)],
) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    let mut req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in extra {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8(raw[..split].to_vec()).unwrap();
    let mut lines = head.split("\r\n");
    let status: u16 = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_owned()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    if headers
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"))
    {
        body = dechunk(&body);
    }
    (status, headers, body)
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").unwrap();
        let n = usize::from_str_radix(std::str::from_utf8(&b[..eol]).unwrap().trim(), 16).unwrap();
        if n == 0 {
            return out;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + n]);
        b = &b[eol + 4 + n..];
    }
}

fn header<'a>(h: &'a [(String, String)], name: &str) -> Option<&'a str> {
    h.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
}

/// A decoded RGBA preview.
struct Png {
    width: u32,
    height: u32,
    rgba: Vec<u8>,
}

impl Png {
    fn decode(bytes: &[u8]) -> Png {
        let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgba);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        buf.truncate(info.buffer_size());
        Png {
            width: info.width,
            height: info.height,
            rgba: buf,
        }
    }
    fn alpha(&self, x: u32, y: u32) -> u8 {
        self.rgba[((y * self.width + x) * 4 + 3) as usize]
    }
    /// Pixels with alpha at least `min`.
    fn pixels(&self, min: u8) -> impl Iterator<Item = (u32, u32)> + '_ {
        (0..self.height)
            .flat_map(move |y| (0..self.width).map(move |x| (x, y)))
            .filter(move |&(x, y)| self.alpha(x, y) >= min)
    }
    /// Mean position of the pixels with alpha at least `min`, relative to the
    /// image centre (x right, y down).
    fn centroid(&self, min: u8) -> (f64, f64) {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for (x, y) in self.pixels(min) {
            sx += f64::from(x) + 0.5 - f64::from(self.width) / 2.0;
            sy += f64::from(y) + 0.5 - f64::from(self.height) / 2.0;
            n += 1.0;
        }
        assert!(n > 0.0, "no pixel with alpha >= {min}");
        (sx / n, sy / n)
    }
    /// Width and height of the box around the pixels with alpha at least `min`.
    fn bbox(&self, min: u8) -> (u32, u32) {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (x, y) in self.pixels(min) {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        (x1 - x0 + 1, y1 - y0 + 1)
    }
    fn distinct_alphas(&self) -> usize {
        let mut seen = [false; 256];
        for a in self.rgba.chunks_exact(4).map(|p| p[3]) {
            seen[a as usize] = true;
        }
        seen.iter().filter(|&&s| s).count()
    }
}

/// A 32³ u8 volume: dim (20 to 79) everywhere, a bright (250) 8³ block in
/// the corner of the largest x, the smallest y and the largest z.
fn corner_volume() -> Volume {
    let n = 32;
    let mut data: Vec<u8> = (0..n * n * n).map(|i| 20 + (i % 60) as u8).collect();
    for z in n - 8..n {
        for y in 0..8 {
            for x in n - 8..n {
                data[x + n * (y + n * z)] = 250;
            }
        }
    }
    Volume::new(Dims::new(n, n, n), VoxelType::U8, data).unwrap()
}

fn oriented(vol: Volume, space: Space) -> Volume {
    vol.with_metadata(Metadata {
        orientation: Some(Orientation::identity(space)),
        ..Metadata::default()
    })
}

#[test]
fn the_preview_shows_the_volume_as_the_first_3d_view_does() {
    let dir = tempfile::tempdir().unwrap();
    let repo = dir.path().join("repo");
    std::fs::create_dir_all(&repo).unwrap();
    let write = |vol: &Volume, name: &str| {
        volstream_format::write_path(vol, &repo.join(name), None).unwrap();
    };
    write(&oriented(corner_volume(), Space::Ras), "ras.nii");
    write(&oriented(corner_volume(), Space::Lps), "lps.nii");
    // VOL has no orientation: the client's three-quarter view.
    write(&corner_volume(), "plain.vols");
    // Twice as wide (x) as high (z) in millimetres, from the spacing.
    let wide = Volume::new(
        Dims::new(32, 32, 32),
        VoxelType::U8,
        vec![200; 32 * 32 * 32],
    )
    .unwrap()
    .with_spacing(Some([2.0, 1.0, 1.0]));
    write(&oriented(wide, Space::Ras), "wide.nii");
    std::fs::write(repo.join("broken.vols"), b"VOLS\n\0\0\0\x09").unwrap();
    let addr = serve(&repo, &dir.path().join("cache"));

    let preview = |id: &str| {
        let (status, h, body) = get(addr, &format!("/api/datasets/{id}/preview.png"), &[]);
        assert_eq!(status, 200, "{id}: {}", String::from_utf8_lossy(&body));
        assert_eq!(header(&h, "content-type"), Some("image/png"));
        (h, Png::decode(&body))
    };

    // RAS header, anterior view: the patient's right (+x) on the viewer's
    // left, superior (+z) up: the bright corner is top left.
    let (h, ras) = preview("ras");
    assert_eq!(ras.height, HEIGHT);
    assert!(ras.width > 16 && ras.width <= HEIGHT, "{}", ras.width);
    assert!(ras.distinct_alphas() > 2, "uniform preview");
    let (cx, cy) = ras.centroid(240);
    assert!(
        cx < -5.0 && cy < -5.0,
        "RAS bright corner at {cx}, {cy}: not top left"
    );
    // Outside the box: transparent.
    assert_eq!(ras.alpha(0, 0), 0);
    assert_eq!(ras.alpha(ras.width / 2, 2), 0);

    // LPS header: +x is the patient's left, on the viewer's right.
    let (_, lps) = preview("lps");
    let (cx, cy) = lps.centroid(240);
    assert!(
        cx > 5.0 && cy < -5.0,
        "LPS bright corner at {cx}, {cy}: not top right"
    );

    // No orientation: from the front-left-above; +x runs to the right and
    // away, +z up, so the (x max, y min, z max) corner is top right.
    let (_, plain) = preview("plain");
    let (cx, cy) = plain.centroid(240);
    assert!(
        cx > 5.0 && cy < -5.0,
        "plain bright corner at {cx}, {cy}: not top right"
    );

    // The aspect comes from the spacing: the front face, 64 x 32 mm, is the
    // silhouette of the anterior view.
    // (A window: the default one of a constant volume shows nothing, as
    // the client's does.)
    let (status, _, body) = get(addr, "/api/datasets/wide/preview.png?window=0,255", &[]);
    assert_eq!(status, 200);
    let wide = Png::decode(&body);
    let (bw, bh) = wide.bbox(1);
    let aspect = f64::from(bw) / f64::from(bh);
    assert!((aspect - 2.0).abs() < 0.08, "aspect {aspect} ({bw} x {bh})");

    // ETag and If-None-Match.
    let tag = header(&h, "etag").expect("an ETag").to_owned();
    let (status, _, body) = get(
        addr,
        "/api/datasets/ras/preview.png",
        &[("If-None-Match", &tag)],
    );
    assert_eq!(status, 304);
    assert!(body.is_empty());
    // Another view is another picture with another tag; a window too.
    let q = "camera=0,0,0,1,2.8,0,0,0&window=0,100";
    let (status, h2, body) = get(addr, &format!("/api/datasets/ras/preview.png?{q}"), &[]);
    assert_eq!(status, 200);
    assert_ne!(header(&h2, "etag"), Some(tag.as_str()));
    let other = Png::decode(&body);
    assert_eq!(other.height, HEIGHT);
    // From +z (above), +y up: the bright corner, at small y, is at the bottom.
    let (_, cy) = other.centroid(255);
    assert!(cy > 5.0, "seen from above the corner is at {cy}");

    for (path, want, says) in [
        ("/api/datasets/nope/preview.png", 404, "nope"),
        ("/api/datasets/..%2F..%2Fetc/preview.png", 404, "no dataset"),
        ("/api/datasets/ras/preview.png?camera=1,2,3", 400, "camera"),
        (
            "/api/datasets/ras/preview.png?camera=0,0,0,1,0,0,0,0",
            400,
            "camera",
        ),
        ("/api/datasets/ras/preview.png?window=5,1", 400, "window"),
        ("/api/datasets/broken/preview.png", 422, "broken"),
    ] {
        let (status, h, body) = get(addr, path, &[]);
        assert_eq!(status, want, "{path}: {}", String::from_utf8_lossy(&body));
        assert_eq!(
            header(&h, "content-type"),
            Some("application/json"),
            "{path}"
        );
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let e = v["error"].as_str().unwrap();
        assert!(e.contains(says), "{path}: {e}");
    }
}

#[test]
fn every_voxel_type_of_the_store_gets_a_preview() {
    let dir = tempfile::tempdir().unwrap();
    let repo = dir.path().join("repo");
    std::fs::create_dir_all(&repo).unwrap();
    let n = 24usize;
    // A ball whose values rise toward its centre, from near the bottom of
    // the type's range to near its top.
    let ball = |x: usize, y: usize, z: usize| {
        let d = [x, y, z].map(|c| c as f64 + 0.5 - n as f64 / 2.0);
        (1.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() / (n as f64 / 2.0)).max(0.0)
    };
    let types = [
        (VoxelType::U8, "nii"),
        (VoxelType::I8, "nii"),
        (VoxelType::U16, "nii"),
        (VoxelType::I16, "nii"),
        (VoxelType::U32, "nii"),
        (VoxelType::I32, "nii"),
        (VoxelType::Rgba8, "nii"),
        (VoxelType::Rgbab64, "volc"),
    ];
    for (voxel, ext) in types {
        let (lo, hi) = voxel.component_range();
        let mut data = Vec::with_capacity(n * n * n * voxel.bytes_per_voxel());
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let t = ball(x, y, z);
                    match voxel {
                        // Red toward the centre, blue outside, opaque.
                        VoxelType::Rgba8 => {
                            let r = (t * 255.0) as u8;
                            data.extend_from_slice(&[r, 0, 255 - r, 255]);
                        }
                        VoxelType::Rgbab64 => {
                            let r = (t * 1023.0) as u16;
                            for c in [r, 0, 1023 - r, 0xffff, 0] {
                                data.extend_from_slice(&c.to_le_bytes());
                            }
                        }
                        // Signed 16 and 32 bits reaching down to air are CT
                        // to the client: HU, through its CT window.
                        VoxelType::I16 | VoxelType::I32 => {
                            voxel.push_component(&mut data, (-1000.0 + 3000.0 * t).round());
                        }
                        _ => {
                            let v = lo + 0.01 * (hi - lo) + t * 0.98 * (hi - lo);
                            voxel.push_component(&mut data, v.round());
                        }
                    }
                }
            }
        }
        let vol = Volume::new(Dims::new(n, n, n), voxel, data).unwrap();
        let name = format!("ball-{}.{ext}", voxel.name());
        volstream_format::write_path(&vol, &repo.join(name), None).unwrap();
    }
    let addr = serve(&repo, &dir.path().join("cache"));
    for (voxel, _) in types {
        let id = format!("ball-{}", voxel.name());
        let (status, _, body) = get(addr, &format!("/api/datasets/{id}/preview.png"), &[]);
        assert_eq!(status, 200, "{id}: {}", String::from_utf8_lossy(&body));
        let png = Png::decode(&body);
        assert_eq!(png.height, HEIGHT, "{id}");
        if !matches!(voxel, VoxelType::Rgba8 | VoxelType::Rgbab64) {
            assert!(png.distinct_alphas() > 10, "{id}: nearly uniform");
            // The ball's centre is the brightest: near the middle of the image.
            let (cx, cy) = png.centroid(250);
            assert!(
                cx.abs() < 4.0 && cy.abs() < 4.0,
                "{id}: brightest at {cx}, {cy}"
            );
        } else {
            // The centre is red, the rim blue.
            let at = |x: u32, y: u32| {
                let i = ((y * png.width + x) * 4) as usize;
                [png.rgba[i], png.rgba[i + 1], png.rgba[i + 2]]
            };
            let c = at(png.width / 2, png.height / 2);
            assert!(
                c[0] > 200 && c[0] > 2 * c[2] && c[1] < 20,
                "{id}: centre {c:?} is not red"
            );
            let rim = png
                .pixels(1)
                .map(|(x, y)| at(x, y))
                .filter(|p| p[2] > 200 && p[0] < 80)
                .count();
            assert!(rim > 50, "{id}: no blue rim");
        }
    }
}
