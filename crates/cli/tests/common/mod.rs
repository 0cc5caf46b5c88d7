//! Helpers shared by the CLI's integration tests.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

/// Starts `volstream serve REPO --addr 127.0.0.1:0 --cache CACHE` (plus
/// whatever `configure` adds: arguments, environment, stderr) and reads
/// the line it prints. The child, that line and the URL it names (no
/// trailing slash).
pub fn spawn_serve(
    repo: &Path,
    cache: &Path,
    configure: impl FnOnce(&mut Command),
) -> (Child, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_volstream"));
    cmd.arg("serve")
        .arg(repo)
        .args(["--addr", "127.0.0.1:0", "--cache"])
        .arg(cache)
        .stdout(Stdio::piped());
    configure(&mut cmd);
    let mut child = cmd.spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let url = line
        .trim()
        .rsplit(' ')
        .next()
        .unwrap()
        .trim_end_matches('/')
        .to_owned();
    (child, line, url)
}
