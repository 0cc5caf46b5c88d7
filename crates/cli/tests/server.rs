//! End-to-end tests of `volstream serve` and `volstream fetch`: the real
//! binary, a real server on 127.0.0.1 with an ephemeral port.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_volstream")
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn run(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "volstream {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

struct Server {
    child: Child,
    url: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(repo: &Path, cache: &Path, extra: &[&str]) -> Server {
    let (child, line, url) = common::spawn_serve(repo, cache, |cmd| {
        cmd.args(extra).stderr(Stdio::null());
    });
    assert!(url.starts_with("http://127.0.0.1:"), "{line}");
    Server { child, url }
}

fn http(url: &str) -> (u16, Vec<u8>, Option<String>) {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut resp = agent.get(url).call().unwrap();
    let status = resp.status().as_u16();
    let retry = resp
        .headers()
        .get("retry-after")
        .map(|v| v.to_str().unwrap().to_owned());
    let mut body = Vec::new();
    resp.body_mut().as_reader().read_to_end(&mut body).unwrap();
    (status, body, retry)
}

fn json(url: &str) -> serde_json::Value {
    let (status, body, _) = http(url);
    assert_eq!(status, 200, "{url}: {}", String::from_utf8_lossy(&body));
    serde_json::from_slice(&body).unwrap()
}

fn wait_ready(server: &Server, n: usize) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let list = json(&format!("{}/api/datasets", server.url));
        let arr = list.as_array().unwrap();
        if arr.len() == n
            && arr
                .iter()
                .all(|d| d["status"] == "ready" || d["status"] == "failed")
        {
            return list;
        }
        assert!(Instant::now() < deadline, "not ready: {list}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A repository holding only the bundled head CT, as `head.nii.gz`.
fn head_repo(dir: &Path) -> PathBuf {
    let repo = dir.join("repo");
    std::fs::create_dir_all(&repo).unwrap();
    std::fs::copy(
        repo_root().join("data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz"),
        repo.join("head.nii.gz"),
    )
    .unwrap();
    repo
}

/// A repository with the bundled head CT, the chest CT in a subfolder as
/// VOL V2, and a broken file.
fn make_repo(dir: &Path) -> PathBuf {
    let repo = dir.join("repo");
    std::fs::create_dir_all(repo.join("sub")).unwrap();
    let head = repo_root().join("data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    std::fs::copy(&head, repo.join("head.nii.gz")).unwrap();
    let chest = repo_root().join("data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz");
    ok(&[
        "convert",
        s(&chest),
        s(&repo.join("sub/chest.vols")),
        "--chunk",
        "32",
    ]);
    std::fs::write(repo.join("broken.vols"), b"VOLS\n\0\0\0\x09").unwrap();
    repo
}

#[test]
fn fetch_slices_statuses_and_restart() {
    let dir = tempfile::tempdir().unwrap();
    let repo = make_repo(dir.path());
    let cache = dir.path().join("cache");
    let work = dir.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let server = start(&repo, &cache, &["--max-subvolume-bytes", "100000"]);
    let list = wait_ready(&server, 3);
    let by_id = |id: &str| {
        list.as_array()
            .unwrap()
            .iter()
            .find(|d| d["id"] == id)
            .cloned()
            .unwrap()
    };
    assert_eq!(by_id("head")["status"], "ready");
    assert_eq!(by_id("sub~chest")["status"], "ready");
    assert_eq!(by_id("broken")["status"], "failed");
    assert!(by_id("broken")["error"]
        .as_str()
        .unwrap()
        .contains("broken.vols"));
    assert_eq!(by_id("head")["dims"], serde_json::json!([64, 64, 93]));

    // fetch reproduces the source voxels, whole and by ROI, at every level.
    let head_src = repo.join("head.nii.gz");
    let store = work.join("head.store");
    ok(&["encode", s(&head_src), "-o", s(&store)]);
    for (roi, level, context) in [
        (None, 0, None),
        (Some("3,5,7,40,33,90"), 0, None),
        (Some("0,0,0,64,64,93"), 1, None),
        (Some("10,20,30,11,21,31"), 1, None),
        (Some("16,16,16,48,48,48"), 0, Some("1")),
    ] {
        let out = work.join("fetched.raw");
        let mut args = vec![
            "fetch",
            &server.url,
            "--dataset",
            "head",
            "--level",
            "0",
            "-o",
            s(&out),
        ];
        let level_s = level.to_string();
        args[5] = &level_s;
        if let Some(r) = roi {
            args.extend(["--roi", r]);
        }
        if let Some(c) = context {
            args.extend(["--context", c]);
        }
        let printed = ok(&args);
        assert!(printed.contains("level"), "prints per level: {printed}");
        let want = work.join("want.raw");
        let mut dargs = vec!["decode", s(&store), "-o", s(&want), "--level", &level_s];
        if let Some(r) = roi {
            dargs.extend(["--roi", r]);
        }
        ok(&dargs);
        assert_eq!(
            std::fs::read(&out).unwrap(),
            std::fs::read(&want).unwrap(),
            "{roi:?} level {level}"
        );
        if level == 0 {
            let crop = work.join("crop.raw");
            ok(&[
                "extract",
                s(&head_src),
                "--roi",
                roi.unwrap_or("0,0,0,64,64,93"),
                "-o",
                s(&crop),
            ]);
            assert_eq!(
                std::fs::read(&out).unwrap(),
                std::fs::read(&crop).unwrap(),
                "{roi:?} equals the source"
            );
        }
    }

    // The slice endpoint equals the local slice; the later ones decode
    // from the packets the first left in the server's decoded cache.
    for index in ["100", "101", "100"] {
        let local = work.join("local.png");
        ok(&[
            "slice",
            s(&repo.join("sub/chest.vols")),
            "--axis",
            "y",
            "--index",
            index,
            "-o",
            s(&local),
        ]);
        let (status, remote, _) = http(&format!(
            "{}/api/datasets/sub~chest/slice?axis=y&index={index}",
            server.url
        ));
        assert_eq!(status, 200);
        assert_eq!(
            png_pixels(&remote),
            png_pixels(&std::fs::read(&local).unwrap()),
            "slice {index}"
        );
    }

    // An oblique plane with unit steps along y and z is that slice; a
    // tilted one is a picture of the size asked for.
    let (status, oblique, _) = http(&format!(
        "{}/api/datasets/sub~chest/oblique?origin=0,101,0&u=1,0,0&v=0,0,1&size=256,133",
        server.url
    ));
    assert_eq!(status, 200);
    let (_, sliced, _) = http(&format!(
        "{}/api/datasets/sub~chest/slice?axis=y&index=101",
        server.url
    ));
    assert_eq!(png_pixels(&oblique), png_pixels(&sliced), "oblique = slice");
    let (status, tilted, _) = http(&format!(
        "{}/api/datasets/sub~chest/oblique?origin=-20,0,0&u=0.9,0.3,0.2&v=-0.2,0.8,0.5&size=300,200&window=-100,200",
        server.url
    ));
    assert_eq!(status, 200);
    let (w, h, pixels) = png_pixels(&tilted);
    assert_eq!((w, h), (300, 200));
    assert!(pixels.iter().any(|&p| p > 0), "the plane crosses the chest");

    // Sub-volume as raw equals extract.
    let (status, body, _) = http(&format!(
        "{}/api/datasets/head/subvolume?roi=1,2,3,20,21,22&format=raw",
        server.url
    ));
    assert_eq!(status, 200);
    let crop = work.join("sub.raw");
    ok(&[
        "extract",
        s(&head_src),
        "--roi",
        "1,2,3,20,21,22",
        "-o",
        s(&crop),
    ]);
    assert_eq!(body, std::fs::read(&crop).unwrap());

    // Bad requests.
    let u = &server.url;
    for (path, want) in [
        ("/api/datasets/nope", 404),
        ("/api/datasets/..%2F..%2Fetc%2Fpasswd", 404),
        ("/api/datasets/%2e%2e/packets/0", 404),
        ("/api/datasets/head/packets/999999", 404),
        ("/api/datasets/head/stream?roi=1,2,3", 400),
        ("/api/datasets/head/stream?roi=5,5,5,4,9,9", 400),
        ("/api/datasets/head/stream?roi=0,0,0,0,9,9", 400),
        ("/api/datasets/head/stream?roi=0,0,0,65,9,9", 400),
        ("/api/datasets/head/stream?level=99", 400),
        ("/api/datasets/head/stream?level=x", 400),
        ("/api/datasets/head/stream?level=2&context=1", 400),
        ("/api/datasets/head/slice?axis=q&index=1", 400),
        ("/api/datasets/head/slice?axis=z&index=93", 400),
        (
            "/api/datasets/head/oblique?origin=0,0&u=1,0,0&v=0,1,0&size=4,4",
            400,
        ),
        (
            "/api/datasets/head/oblique?origin=0,0,0&u=1,0,0&v=0,1,0&size=0,4",
            400,
        ),
        (
            "/api/datasets/head/oblique?origin=0,0,0&u=1,0,0&v=0,1,0",
            400,
        ),
        (
            "/api/datasets/head/oblique?origin=0,0,0&u=1,0,0&v=0,1,0&size=4,4&interp=x",
            400,
        ),
        ("/api/datasets/head/subvolume?roi=0,0,0,64,64,93", 413),
        ("/api/datasets/broken", 422),
        ("/api/nothing", 404),
    ] {
        let (status, body, _) = http(&format!("{u}{path}"));
        assert_eq!(status, want, "{path}: {}", String::from_utf8_lossy(&body));
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert!(v["error"].is_string(), "{path}");
    }
    let (status, body, _) = http(&format!("{u}/api/openapi.json"));
    assert_eq!(status, 200);
    let spec: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(spec["paths"]["/api/datasets/{id}/stream"].is_object());
    assert!(spec["paths"]["/api/status"].is_object());
    assert!(spec["paths"]["/api/datasets/{id}/oblique"].is_object());
    // The slices above went through the decoded cache: the repeated one
    // found its packets there.
    let st = json(&format!("{u}/api/status"));
    let c = &st["decoded_cache"];
    assert!(c["hits"].as_u64().unwrap() > 0, "{st}");
    assert!(c["misses"].as_u64().unwrap() > 0, "{st}");
    assert!(
        c["bytes"].as_u64().unwrap() <= c["budget"].as_u64().unwrap(),
        "{st}"
    );
    assert_eq!(c["budget"], 256 << 20);
    assert_eq!(st["max_streams"], 64);

    // A restart does not re-encode, and serves the cached stores from its
    // very first request (no 503 while the ingest thread catches up).
    let ready_before: Vec<String> = wait_ready(&server, 3)
        .as_array()
        .unwrap()
        .iter()
        .filter(|d| d["status"] == "ready")
        .map(|d| d["id"].as_str().unwrap().to_owned())
        .collect();
    drop(server);
    let server = start(&repo, &cache, &[]);
    for id in &ready_before {
        let (status, _, _) = http(&format!("{}/api/datasets/{id}", server.url));
        assert_eq!(status, 200, "{id} right after a restart");
    }
    let list = wait_ready(&server, 3);
    for d in list.as_array().unwrap() {
        if d["status"] == "ready" {
            assert_eq!(d["from_cache"], true, "{d}");
        }
    }
}

fn png_pixels(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn raw_get(addr: &str, path: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    s
}

fn status_line(s: &mut TcpStream) -> String {
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    line
}

#[test]
fn disconnect_frees_the_stream_and_concurrency_is_capped() {
    let dir = tempfile::tempdir().unwrap();
    let repo = head_repo(dir.path());
    // 20 kB/s: the whole head takes many seconds to stream.
    let server = start(
        &repo,
        &dir.path().join("cache"),
        &["--max-rate", "20000", "--max-streams", "1"],
    );
    wait_ready(&server, 1);
    let addr = server.url.trim_start_matches("http://").to_owned();
    let mut first = raw_get(&addr, "/api/datasets/head/stream");
    assert!(status_line(&mut first).contains("200"));
    let (status, _, retry) = http(&format!("{}/api/datasets/head/stream", server.url));
    assert_eq!(status, 503, "second stream beyond the cap");
    assert!(retry.is_some(), "503 carries Retry-After");
    drop(first); // the client goes away mid-stream
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let mut again = raw_get(&addr, "/api/datasets/head/stream?level=1");
        let line = status_line(&mut again);
        if line.contains("200") {
            break;
        }
        assert!(Instant::now() < deadline, "stream slot not freed: {line}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn thirty_two_concurrent_fetches_are_exact() {
    let dir = tempfile::tempdir().unwrap();
    let repo = head_repo(dir.path());
    let src = repo.join("head.nii.gz");
    let server = start(&repo, &dir.path().join("cache"), &[]);
    wait_ready(&server, 1);
    let rois: Vec<String> = (0..32)
        .map(|i| {
            format!(
                "{},{},{},{},{},{}",
                i,
                i / 2,
                i * 2,
                33 + i,
                40 + i / 2,
                60 + i
            )
        })
        .collect();
    let children: Vec<(Child, PathBuf, &String)> = rois
        .iter()
        .enumerate()
        .map(|(i, roi)| {
            let out = dir.path().join(format!("f{i}.raw"));
            let child = Command::new(bin())
                .args([
                    "fetch",
                    &server.url,
                    "--dataset",
                    "head",
                    "--roi",
                    roi,
                    "-o",
                    s(&out),
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (child, out, roi)
        })
        .collect();
    for (child, out, roi) in children {
        let o = child.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "{roi}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let want = dir.path().join("want.raw");
        ok(&["extract", s(&src), "--roi", roi, "-o", s(&want)]);
        assert_eq!(
            std::fs::read(&out).unwrap(),
            std::fs::read(&want).unwrap(),
            "{roi}"
        );
    }
}

/// With `VOLSTREAM_SPILL_ABOVE=0` the server's ingest decompresses a
/// `.nii.gz` into an unnamed temporary file in `TMPDIR` and encodes from
/// it: the dataset streams the same voxels as `extract` reads, and nothing
/// is left in `TMPDIR`. A threshold that is not a size stops `serve` with
/// exit 2 before it binds.
#[test]
fn ingest_spills_compressed_inputs_above_the_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let repo = dir.path().join("repo");
    std::fs::create_dir_all(&repo).unwrap();
    let head = repo_root().join("data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    std::fs::copy(&head, repo.join("head.nii.gz")).unwrap();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let cache = dir.path().join("cache");
    let (child, line, url) = common::spawn_serve(&repo, &cache, |cmd| {
        cmd.env("VOLSTREAM_SPILL_ABOVE", "0")
            .env("TMPDIR", &tmp)
            .stderr(Stdio::null());
    });
    assert!(url.starts_with("http://127.0.0.1:"), "{line}");
    let server = Server { child, url };
    let list = wait_ready(&server, 1);
    assert_eq!(list[0]["status"], "ready", "{list}");
    let id = list[0]["id"].as_str().unwrap();
    let roi = "3,5,7,40,50,60";
    let fetched = dir.path().join("fetched.raw");
    ok(&[
        "fetch",
        &server.url,
        "--dataset",
        id,
        "--roi",
        roi,
        "--level",
        "0",
        "-o",
        s(&fetched),
    ]);
    let cut = dir.path().join("cut.raw");
    ok(&["extract", s(&head), "--roi", roi, "-o", s(&cut)]);
    assert_eq!(
        std::fs::read(&fetched).unwrap(),
        std::fs::read(&cut).unwrap()
    );
    assert_eq!(std::fs::read_dir(&tmp).unwrap().count(), 0);

    let out = Command::new(bin())
        .args([
            "serve",
            s(&repo),
            "--addr",
            "127.0.0.1:0",
            "--cache",
            s(&cache),
        ])
        .env("VOLSTREAM_SPILL_ABOVE", "1.5G")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("VOLSTREAM_SPILL_ABOVE=1.5G: not a size"),
        "{err}"
    );
}

/// `serve --codec zstd` serves codec-1 stores (the fast tier), which fetch
/// exactly; `--zstd-level 1` a larger one of the same codec; a restart
/// with other options does not reuse a store made with the old ones.
#[test]
fn serve_codec_and_zstd_level_pick_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let repo = head_repo(dir.path());
    let src = repo.join("head.nii.gz");
    let cache = dir.path().join("cache");
    let fetched = dir.path().join("fetched.raw");
    let want = dir.path().join("want.raw");
    ok(&["convert", s(&src), s(&want)]);
    let mut sizes = Vec::new();
    for (options, id, name) in [
        (&["--codec", "zstd"][..], 1, "zstd-planes"),
        (
            &["--codec", "zstd", "--zstd-level", "1"][..],
            1,
            "zstd-planes",
        ),
        (&["--codec", "smallest"][..], 2, "ctx-rans"),
    ] {
        let server = start(&repo, &cache, options);
        wait_ready(&server, 1);
        let m = json(&format!("{}/api/datasets/head", server.url));
        assert_eq!(m["codec"], id, "{options:?}: {m}");
        assert_eq!(m["codec_name"], name, "{options:?}");
        sizes.push(m["compressed_bytes"].as_u64().expect("compressed_bytes"));
        ok(&["fetch", &server.url, "--dataset", "head", "-o", s(&fetched)]);
        assert_eq!(
            std::fs::read(&fetched).unwrap(),
            std::fs::read(&want).unwrap(),
            "{options:?}: lossless"
        );
    }
    assert!(
        sizes[1] > sizes[0],
        "level 1 codes larger than 19: {sizes:?}"
    );
    let stores = std::fs::read_dir(&cache)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().is_dir())
        .count();
    assert_eq!(stores, 3, "one store per set of options");
}

/// `serve --tokens`: a dataset needs a token that opens it (as a bearer
/// header or a `token` query parameter); without one it is answered as an
/// unknown id and left out of the list; a public rule opens a dataset to
/// everyone; `fetch --token` and VOLSTREAM_TOKEN present it.
#[test]
fn access_tokens_guard_their_datasets() {
    const TOKEN: &str = "cli-test-token-0123456789";
    let dir = tempfile::tempdir().unwrap();
    let repo = make_repo(dir.path());
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, format!("# test\n{TOKEN} head broken\n- sub~*\n")).unwrap();
    let server = start(&repo, &dir.path().join("cache"), &["--tokens", s(&tokens)]);
    let u = &server.url;
    let with = |path: &str| {
        format!(
            "{u}{path}{}token={TOKEN}",
            if path.contains('?') { '&' } else { '?' }
        )
    };
    // Wait for ingest as the token holder, who sees all three.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let list = json(&with("/api/datasets"));
        let arr = list.as_array().unwrap();
        if arr.len() == 3
            && arr
                .iter()
                .all(|d| d["status"] == "ready" || d["status"] == "failed")
        {
            break;
        }
        assert!(Instant::now() < deadline, "not ready: {list}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let ids = |v: serde_json::Value| -> Vec<String> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|d| d["id"].as_str().unwrap().to_owned())
            .collect()
    };
    assert_eq!(ids(json(&format!("{u}/api/datasets"))), ["sub~chest"]);
    let (status, unknown, _) = http(&format!("{u}/api/datasets/nope"));
    assert_eq!(status, 404);
    for path in [
        "/api/datasets/head",
        "/api/datasets/head/packets/0",
        "/api/datasets/head/slice?axis=z&index=3",
        "/api/datasets/head/stream",
    ] {
        let (status, body, _) = http(&format!("{u}{path}"));
        assert_eq!(status, 404, "{path} without a token");
        assert_eq!(
            String::from_utf8_lossy(&body).replace("head", "nope"),
            String::from_utf8_lossy(&unknown),
            "{path}: answered as an unknown id"
        );
        let (status, _, _) = http(&format!(
            "{u}{path}{}token={TOKEN}x",
            if path.contains('?') { '&' } else { '?' }
        ));
        assert_eq!(status, 404, "{path} with a wrong token");
        let (status, _, _) = http(&with(path));
        assert_eq!(status, 200, "{path} with the token");
    }
    // As a bearer header; and what needs a token is not for shared caches.
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let resp = agent
        .get(&format!("{u}/api/datasets/head/packets/0"))
        .header("Authorization", &format!("Bearer {TOKEN}"))
        .call()
        .unwrap();
    assert_eq!(resp.status().as_u16(), 200);
    let cc = resp.headers()["cache-control"].to_str().unwrap().to_owned();
    assert!(cc.starts_with("private"), "{cc}");
    let (status, _, _) = http(&format!("{u}/api/datasets/sub~chest/packets/0"));
    assert_eq!(status, 200, "public rule");
    // fetch: refused without the token, exact with it (flag or environment).
    let out = dir.path().join("f.raw");
    let want = dir.path().join("want.raw");
    ok(&["convert", s(&repo.join("head.nii.gz")), s(&want)]);
    let denied = Command::new(bin())
        .args(["fetch", u, "--dataset", "head", "-o", s(&out)])
        .env_remove("VOLSTREAM_TOKEN")
        .output()
        .unwrap();
    assert_eq!(
        denied.status.code(),
        Some(2),
        "a refused request is a usage error"
    );
    assert!(String::from_utf8_lossy(&denied.stderr).contains("404"));
    assert!(!out.exists(), "nothing written");
    ok(&[
        "fetch",
        u,
        "--dataset",
        "head",
        "--token",
        TOKEN,
        "-o",
        s(&out),
    ]);
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&want).unwrap());
    std::fs::remove_file(&out).unwrap();
    let by_env = Command::new(bin())
        .args(["fetch", u, "--dataset", "head", "-o", s(&out)])
        .env("VOLSTREAM_TOKEN", TOKEN)
        .output()
        .unwrap();
    assert!(
        by_env.status.success(),
        "{}",
        String::from_utf8_lossy(&by_env.stderr)
    );
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&want).unwrap());
    // A bad tokens file stops the server at start, naming the line.
    std::fs::write(&tokens, "short head\n").unwrap();
    let bad = run(&[
        "serve",
        s(&repo),
        "--addr",
        "127.0.0.1:0",
        "--tokens",
        s(&tokens),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("tokens") && err.contains("line 1"), "{err}");
}
