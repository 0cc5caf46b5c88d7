#!/usr/bin/env python3
"""Load test of `volstream serve` with wrk, on the bundled samples.

Starts the server on 127.0.0.1 (ephemeral port), waits for ingest, then runs
wrk against three endpoints: single packets, server-side slices and whole
progressive streams (level 2). Records requests/s, p50/p99 latency and the
server's peak RSS, and rewrites the "Load test" section of
docs/benchmarks.md. Traffic goes to loopback only; every run is bounded in
time (DURATION seconds per endpoint).

usage: loadtest.py VOLSTREAM_BINARY
"""
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DURATION = int(os.environ.get("LOADTEST_SECONDS", "10"))
CONNECTIONS = int(os.environ.get("LOADTEST_CONNECTIONS", "16"))
THREADS = 2
BEGIN = "<!-- loadtest:begin -->"
END = "<!-- loadtest:end -->"


def rss_kib(pid, field):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def wait_ready(url):
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(url + "/api/datasets") as r:
                ds = json.load(r)
            if ds and all(d["status"] in ("ready", "failed") for d in ds):
                return ds
        except OSError:
            pass
        time.sleep(0.2)
    raise SystemExit("server did not become ready")


def parse_latency(text, pct):
    m = re.search(rf"^\s*{pct}%\s+([\d.]+)(us|ms|s)\s*$", text, re.M)
    if not m:
        return None
    v, unit = float(m.group(1)), m.group(2)
    return v / 1000 if unit == "us" else v * 1000 if unit == "s" else v


def wrk(url, script=None):
    extra = ["-s", str(script)] if script else []
    out = subprocess.run(
        ["wrk", "-t", str(THREADS), "-c", str(CONNECTIONS), "-d", f"{DURATION}s", "--latency", *extra, url],
        capture_output=True, text=True, timeout=DURATION + 60, check=True,
    ).stdout
    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))
    tr = re.search(r"Transfer/sec:\s+([\d.]+)(\w+)", out)
    errors = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", out)
    return {
        "requests_per_s": rps,
        "p50_ms": parse_latency(out, 50),
        "p99_ms": parse_latency(out, 99),
        "transfer_per_s": f"{tr.group(1)} {tr.group(2)}" if tr else None,
        "non_2xx": int(errors.group(1)) if errors else 0,
    }


def serve(binary, work, extra=()):
    """Starts `volstream serve` on work/repo; returns the process and its URL once the dataset is ready."""
    proc = subprocess.Popen(
        [str(binary), "serve", str(work / "repo"), "--addr", "127.0.0.1:0", "--cache", str(work / "cache"), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    line = proc.stdout.readline()
    url = line.strip().rsplit(" ", 1)[-1].rstrip("/")
    wait_ready(url)
    return proc, url


def stop(proc):
    proc.terminate()
    proc.wait(timeout=30)


# Every axial plane in turn (each wrk thread its own counter), as a viewer
# scrolling through the volume asks for them.
SCROLL_LUA = """
local i = 0
request = function()
  local path = string.format("/api/datasets/chest/slice?axis=z&index=%d", i % PLANES)
  i = i + 1
  return wrk.format("GET", path)
end
"""


def main():
    binary = Path(sys.argv[1]).resolve()
    if not shutil.which("wrk"):
        raise SystemExit("wrk is not installed (apt-get install wrk)")
    work = Path(tempfile.mkdtemp(prefix="volstream-loadtest-"))
    repo = work / "repo"
    repo.mkdir()
    sample = ROOT / "data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz"
    shutil.copy(sample, repo / "chest.nii.gz")
    rows = []
    proc, url = serve(binary, work)
    try:
        base = f"{url}/api/datasets/chest"
        with urllib.request.urlopen(base) as r:
            manifest = json.load(r)
        mid = len(manifest["packet_lengths"]) // 2
        planes = manifest["dims"]["z"] if isinstance(manifest["dims"], dict) else manifest["dims"][2]
        scroll = work / "scroll.lua"
        scroll.write_text(SCROLL_LUA.replace("PLANES", str(planes)))
        idle_rss = rss_kib(proc.pid, "VmRSS")
        for name, path, script in [
            ("packet", f"{base}/packets/{mid}", None),
            ("slice (PNG, z=66)", f"{base}/slice?axis=z&index=66", None),
            (f"slice (PNG, z = 0..{planes - 1} in turn)", url, scroll),
            ("stream (level 2, whole volume)", f"{base}/stream?level=2", None),
            ("stream (ROI 64^3, lossless)", f"{base}/stream?roi=96,96,40,160,160,104&level=0", None),
        ]:
            r = wrk(path, script)
            r["endpoint"] = name
            r["peak_rss_mib"] = round(rss_kib(proc.pid, "VmHWM") / 1024, 1)
            rows.append(r)
        stop(proc)
        # The same slices with the decoded cache off: each decodes its packets.
        proc, url = serve(binary, work, ["--decoded-cache-bytes", "0"])
        for name, path, script in [
            ("slice (PNG, z=66), --decoded-cache-bytes 0", f"{url}/api/datasets/chest/slice?axis=z&index=66", None),
            (f"slice (PNG, z = 0..{planes - 1} in turn), --decoded-cache-bytes 0", url, scroll),
        ]:
            r = wrk(path, script)
            r["endpoint"] = name
            r["peak_rss_mib"] = round(rss_kib(proc.pid, "VmHWM") / 1024, 1)
            rows.append(r)
    finally:
        stop(proc)
        shutil.rmtree(work, ignore_errors=True)
    cpu = next((l.split(":", 1)[1].strip() for l in Path("/proc/cpuinfo").read_text().splitlines() if l.startswith("model name")), "unknown")
    wrk_version = (subprocess.run(["wrk", "-v"], capture_output=True, text=True).stdout.split() or ["wrk", "?"])[:2]
    wrk_version = " ".join(wrk_version).replace("debian/", "")
    d = manifest["dims"]
    dims = f"{d['x']}x{d['y']}x{d['z']}" if isinstance(d, dict) else "x".join(map(str, d))
    lines = [
        BEGIN,
        "## Load test (`make loadtest`)",
        "",
        f"Machine: {os.cpu_count()} cores ({cpu}); {wrk_version.strip()}; {THREADS} threads, "
        f"{CONNECTIONS} connections, {DURATION} s per endpoint, against `volstream serve` on 127.0.0.1 "
        f"with the bundled CT chest sample ({dims}, {manifest['voxel']}, {manifest['compressed_bytes']} bytes stored). "
        f"Server RSS idle after ingest: {idle_rss / 1024:.1f} MiB. Written by `bench/loadtest.py`.",
        "",
        "Slices decode from the server's decoded-packet cache (`--decoded-cache-bytes`, default 256 MiB): "
        "the same plane every time, then every axial plane in turn (a viewer scrolling; after the first pass "
        "all the packets are held), and both again with the cache off, where each request decodes the "
        "packets its plane crosses. Concurrent requests that need the same packet decode it once.",
        "",
        "| endpoint | requests/s | p50 ms | p99 ms | transfer/s | non-2xx | server peak RSS MiB |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['endpoint']} | {r['requests_per_s']:.0f} | {r['p50_ms']} | {r['p99_ms']} | "
            f"{r['transfer_per_s']} | {r['non_2xx']} | {r['peak_rss_mib']} |"
        )
    lines.append(END)
    section = "\n".join(lines)
    doc = ROOT / "docs/benchmarks.md"
    text = doc.read_text() if doc.exists() else "# Benchmarks\n\nEvery number here is written by a script; see each section.\n"
    if BEGIN in text:
        text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), section, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    doc.write_text(text)
    (ROOT / "docs/loadtest.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(section)


if __name__ == "__main__":
    main()
