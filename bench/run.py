#!/usr/bin/env python3
"""Benchmarks of volstream against its peers, side by side, in one run.

`make bench` (bench/run.sh) sets up bench/.venv and bench/node_modules,
builds the release `volstream`, the WASM decoder and bench/rust, then runs
this script. It measures, on every volume of the shared data folder
($VOLSTREAM_SHARED_DATA, else ../shared/data) and the bundled samples
(duplicates by content are measured once):

1. lossless codecs: ratio, encode and decode MB/s on one thread and on all
   cores, volstream (in-process through bench/rust, and the `volstream`
   binary) against JPEG 2000, HTJ2K, JPEG-LS, JPEG XL e1/e3/e7, zstd -3/-19
   and blosc2; 2-D codecs slice by slice at the true bit depth; every round
   trip checked bit for bit;
2. the forward transform in Mvoxel/s against PyWavelets and a numpy integer
   S-transform;
3. browser-side decoders in Node (volstream WASM, OpenJPH WASM, fzstd);
4. progressive transmission: bytes and time to a first 3-D image, to an ROI
   at half resolution and to the ROI lossless, at 30, 10 and 1 Mbit/s with
   10 ms round trips, against whole-file gzip, a Neuroglancer-style
   pyramid and HTJ2K RPCL per slice; computed from real byte counts and
   measured decode times, and measured end to end through
   `volstream serve --max-rate` and `volstream fetch` on 127.0.0.1.

Writes docs/benchmarks.md (between the bench markers; the load test section
is left as it is) and docs/benchmarks.json. BENCH_QUICK=1: one small
volume, 3 runs, 30 Mbit/s end to end only, written to bench/out/ instead of
docs/. BENCH_RUNS=N overrides the number of runs.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import datetime
import gzip
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
import urllib.request
import zlib
from pathlib import Path

import blosc2
import imagecodecs as ic
import nibabel as nib
import numpy as np
import pydicom
import pywt
import zstandard

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "bench"
QUICK = os.environ.get("BENCH_QUICK", "") not in ("", "0")
RUNS = int(os.environ.get("BENCH_RUNS", "3" if QUICK else "5"))
# The row of the fast tier's store (`volstream encode --codec fast`).
FAST_ROW = "volstream fast tier (--codec fast)"
FAST_L1_ROW = "volstream fast tier, quick encode (--codec fast --zstd-level 1)"
WORK = BENCH / "work"
OUT_DIR = BENCH / "out" if QUICK else ROOT / "docs"
VOLSTREAM = ROOT / "target" / "release" / "volstream"
RUST_BENCH = ROOT / "target" / "bench" / "release" / "volstream-bench"
WASM = ROOT / "target" / "wasm32-unknown-unknown" / "release" / "volstream_wasm.wasm"
DECODER_JS = ROOT / "crates" / "wasm" / "js" / "decoder.js"
NCORES = os.cpu_count() or 1
RATES_MBIT = [30, 10, 1]
RTT_S = 0.010
ROI_SIZES = [64, 128]
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def log(*a):
    print("[bench]", *a, file=sys.stderr, flush=True)


def med(xs):
    return statistics.median(xs)


def stats(xs):
    return {"median": med(xs), "min": min(xs), "max": max(xs), "n": len(xs), "all": xs}


def rate_stats(nbytes, times, unit=1e6):
    """MB/s (or Mvoxel/s with unit) of nbytes over each time."""
    return stats([nbytes / unit / t for t in times])


# ---------------------------------------------------------------------------
# Inputs


def shared_dir() -> Path:
    env = os.environ.get("VOLSTREAM_SHARED_DATA")
    return Path(env) if env else (ROOT / ".." / "shared" / "data").resolve()


VOXEL_OF = {np.dtype(np.uint8): "u8", np.dtype(np.int16): "i16", np.dtype(np.uint16): "u16"}


def true_bits(arr, stored=None):
    if stored:
        return int(stored)
    if arr.dtype == np.uint8:
        return 8
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0:
        return 16
    return max(8, hi.bit_length())


def read_nifti(path: Path):
    img = nib.load(str(path))
    a = np.asarray(img.dataobj.get_unscaled())
    while a.ndim > 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim != 3:
        raise ValueError(f"{path.name}: {a.ndim}-D, expected 3-D")
    spacing = [float(v) for v in img.header.get_zooms()[:3]]
    return np.ascontiguousarray(a.transpose(2, 1, 0)), spacing, None


def read_dicom_series(folder: Path):
    ds = [pydicom.dcmread(str(p)) for p in sorted(folder.iterdir()) if p.is_file()]
    ds = [d for d in ds if "PixelData" in d]
    o = np.array(ds[0].ImageOrientationPatient, dtype=float)
    normal = np.cross(o[:3], o[3:])
    ds.sort(key=lambda d: float(np.dot(normal, np.array(d.ImagePositionPatient, float))))
    arr = np.stack([d.pixel_array for d in ds])
    pos = [float(np.dot(normal, np.array(d.ImagePositionPatient, float))) for d in ds]
    dz = (pos[-1] - pos[0]) / (len(pos) - 1) if len(pos) > 1 else float(ds[0].SliceThickness)
    px = [float(v) for v in ds[0].PixelSpacing]
    return np.ascontiguousarray(arr), [px[1], px[0], abs(dz)], int(ds[0].BitsStored)


def load_volumes():
    shared = shared_dir()
    cands = []
    if shared.is_dir():
        for p in sorted(shared.iterdir()):
            if p.name.endswith((".nii", ".nii.gz")):
                cands.append(("shared", p))
            elif p.is_dir() and any(q.suffix == ".dcm" for q in p.iterdir()):
                cands.append(("shared", p))
    else:
        log(f"note: {shared} is missing; only the bundled samples are measured")
    for p in sorted((ROOT / "data" / "samples").glob("*.nii*")):
        cands.append(("samples", p))
    vols, seen = [], {}
    for origin, p in cands:
        arr, spacing, stored = read_dicom_series(p) if p.is_dir() else read_nifti(p)
        if arr.dtype not in VOXEL_OF:
            log(f"skipping {p.name}: voxel type {arr.dtype} is not an integer type volstream codes")
            continue
        key = hashlib.sha256(arr.tobytes() + str(arr.shape).encode()).hexdigest()
        rel = f"{origin}/{p.name}"
        if key in seen:
            seen[key]["also"].append(rel)
            continue
        name = p.name.replace(".nii.gz", "").replace(".nii", "")
        v = {
            "name": name,
            "source": rel,
            "also": [],
            "arr": arr,
            "dims": [arr.shape[2], arr.shape[1], arr.shape[0]],
            "voxel": VOXEL_OF[arr.dtype],
            "bits": true_bits(arr, stored),
            "spacing": spacing,
            "bytes": arr.nbytes,
            "sha256": key,
        }
        seen[key] = v
        vols.append(v)
    if QUICK:
        vols = sorted(vols, key=lambda v: v["bytes"])[:1]
    return vols


def prepare(v):
    """Raw (x fastest, little-endian) and NIfTI copies of the volume in WORK."""
    d = WORK / v["name"]
    d.mkdir(parents=True, exist_ok=True)
    v["dir"] = d
    v["raw"] = d / "volume.raw"
    v["arr"].astype(v["arr"].dtype.newbyteorder("<")).tofile(v["raw"])
    repo = WORK / "repo"
    repo.mkdir(exist_ok=True)
    v["nii"] = repo / f"{v['name']}.nii"
    if not v["nii"].exists():
        img = nib.Nifti1Image(v["arr"].transpose(2, 1, 0), np.diag(v["spacing"] + [1.0]))
        img.set_data_dtype(v["arr"].dtype)
        img.to_filename(str(v["nii"]))
    # The 2-D codecs' view: unsigned at the true bit depth.
    a = v["arr"]
    if a.dtype == np.int16:
        if a.min() < 0:
            v["offset"] = 32768
            v["u"] = (a.astype(np.int32) + 32768).astype(np.uint16)
        else:
            v["u"] = a.astype(np.uint16)
    else:
        v["u"] = a
    v["u_raw"] = d / "volume_u.raw"
    v["u"].astype(v["u"].dtype.newbyteorder("<")).tofile(v["u_raw"])


# ---------------------------------------------------------------------------
# Codecs


def run_json(cmd, env=None):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise RuntimeError(f"{cmd[0]} {cmd[1]} failed: {r.stderr.strip()}")
    return json.loads(r.stdout)


def volstream_inproc(v, threads, policy="smallest", zstd_level=None):
    tag = policy if zstd_level is None else f"{policy}-l{zstd_level}"
    w = v["dir"] / (f"inproc-{threads}" if tag == "smallest" else f"inproc-{tag}-{threads}")
    w.mkdir(exist_ok=True)
    args = [RUST_BENCH, "codec", v["raw"], ",".join(map(str, v["dims"])), v["voxel"], w, 1, threads, policy]
    if zstd_level is not None:
        args.append(zstd_level)
    return run_json(args)


def volstream_cli(v):
    """The `volstream` binary, as a user runs it (default threads)."""
    store = v["dir"] / "cli.store"
    out = v["dir"] / "cli-decoded.raw"
    shutil.rmtree(store, ignore_errors=True)
    t = time.perf_counter()
    subprocess.run([VOLSTREAM, "encode", v["nii"], "-o", store], check=True, capture_output=True)
    te = time.perf_counter() - t
    t = time.perf_counter()
    subprocess.run([VOLSTREAM, "decode", store, "-o", out], check=True, capture_output=True)
    td = time.perf_counter() - t
    if out.read_bytes() != v["raw"].read_bytes():
        raise RuntimeError(f"{v['name']}: volstream decode differs from the input")
    size = (store / "packets.bin").stat().st_size + (store / "manifest.json").stat().st_size
    return te, td, size


def slices_2d(name, enc, dec):
    return {"name": name, "kind": "2d", "enc": enc, "dec": dec}


def peers():
    j2k = slices_2d(
        "JPEG 2000 (OpenJPEG)",
        lambda s, b: ic.jpeg2k_encode(s, level=0, codecformat="J2K", bitspersample=b, numthreads=1),
        lambda c: ic.jpeg2k_decode(c, numthreads=1),
    )
    ht = slices_2d(
        "HTJ2K RPCL (OpenJPH)",
        lambda s, b: ic.htj2k_encode(s, prog_order="RPCL", bitspersample=b),
        ic.htj2k_decode,
    )
    jls = slices_2d(
        "JPEG-LS (CharLS)",
        lambda s, b: ic.jpegls_encode(s, bitspersample=b),
        ic.jpegls_decode,
    )
    out = [j2k, ht, jls]
    for e in (1, 3, 7):
        out.append(
            slices_2d(
                f"JPEG XL e{e} (libjxl)",
                lambda s, b, e=e: ic.jpegxl_encode(s, lossless=True, effort=e, bitspersample=b, numthreads=1),
                lambda c: ic.jpegxl_decode(c, numthreads=1),
            )
        )
    for lvl in (3, 19):
        out.append({"name": f"zstd -{lvl}", "kind": "zstd", "level": lvl})
    out.append({"name": "blosc2 shuffle+bytedelta+zstd", "kind": "blosc2"})
    return out


def peer_round(p, v, threads):
    """One encode and one decode of the whole volume; returns (te, td, bytes)."""
    a = v["u"] if p["kind"] == "2d" else v["arr"]
    if p["kind"] == "2d":
        bits = v["bits"]
        sl = [a[z] for z in range(a.shape[0])]
        if threads == 1:
            t = time.perf_counter()
            cs = [p["enc"](s, bits) for s in sl]
            te = time.perf_counter() - t
            t = time.perf_counter()
            ds = [p["dec"](c) for c in cs]
            td = time.perf_counter() - t
        else:
            with cf.ThreadPoolExecutor(threads) as ex:
                t = time.perf_counter()
                cs = list(ex.map(lambda s: p["enc"](s, bits), sl))
                te = time.perf_counter() - t
                t = time.perf_counter()
                ds = list(ex.map(p["dec"], cs))
                td = time.perf_counter() - t
        for z, (s, d) in enumerate(zip(sl, ds)):
            if d.shape != s.shape or not np.array_equal(d, s):
                raise RuntimeError(f"{p['name']}: slice {z} of {v['name']} differs after the round trip")
        return te, td, sum(len(c) for c in cs)
    raw = a.tobytes()
    if p["kind"] == "zstd":
        cctx = zstandard.ZstdCompressor(level=p["level"], threads=threads if threads > 1 else 0)
        dctx = zstandard.ZstdDecompressor()
        t = time.perf_counter()
        c = cctx.compress(raw)
        te = time.perf_counter() - t
        t = time.perf_counter()
        d = dctx.decompress(c)
        td = time.perf_counter() - t
    else:
        cp = {
            "codec": blosc2.Codec.ZSTD,
            "clevel": 5,
            "typesize": a.dtype.itemsize,
            "filters": [blosc2.Filter.SHUFFLE, blosc2.Filter.BYTEDELTA],
            "filters_meta": [0, 0],
            "nthreads": threads,
        }
        t = time.perf_counter()
        c = blosc2.compress2(raw, **cp)
        te = time.perf_counter() - t
        t = time.perf_counter()
        d = blosc2.decompress2(c, nthreads=threads)
        td = time.perf_counter() - t
    if bytes(d) != raw:
        raise RuntimeError(f"{p['name']}: {v['name']} differs after the round trip")
    return te, td, len(c)


def bench_codecs(v):
    """All codecs, both thread counts, interleaved run by run."""
    ps = peers()
    modes = [1, NCORES] if NCORES > 1 else [1]
    acc = {}

    def add(name, threads, te, td, size, extra=None):
        r = acc.setdefault(name, {"bytes": size, "modes": {}})
        m = r["modes"].setdefault(str(threads), {"enc": [], "dec": [], "bytes": size})
        m["enc"].append(te)
        m["dec"].append(td)
        # zstd's multi-threaded mode writes a (slightly) different frame:
        # sizes are kept per mode and must not change between runs.
        if m["bytes"] != size:
            raise RuntimeError(f"{name}: size changed between runs ({m['bytes']} vs {size})")
        if extra:
            r.update(extra)

    for run in range(RUNS):
        log(f"  codecs run {run + 1}/{RUNS}")
        for threads in modes:
            j = volstream_inproc(v, 0 if threads == NCORES else 1)
            size = j["compressed_bytes"] + j["manifest_bytes"]
            extra = {k: j[k] for k in ("codec", "codec_name", "packet_codecs", "levels", "brick",
                                       "packets", "compressed_bytes", "manifest_bytes", "bytes_per_level")}
            extra["store"] = j["store"]
            add("volstream", threads, j["encode_s"][0], j["decode_s"][0], size, extra)
            # Codec 1 alone (zigzag, byte planes, zstd): the fast-decoding
            # choice, `volstream encode --codec zstd`.
            j1 = volstream_inproc(v, 0 if threads == NCORES else 1, "zstd")
            add("volstream codec 1 (--codec zstd)", threads, j1["encode_s"][0], j1["decode_s"][0],
                j1["compressed_bytes"] + j1["manifest_bytes"], {"store": j1["store"]})
            # The fast tier, `volstream encode --codec fast`: codec 3 (bit-packed
            # groups) where it is about as small as codec 1, else codec 1.
            j3 = volstream_inproc(v, 0 if threads == NCORES else 1, "fast")
            add(FAST_ROW, threads, j3["encode_s"][0], j3["decode_s"][0],
                j3["compressed_bytes"] + j3["manifest_bytes"],
                {"store": j3["store"], "packet_codecs": j3["packet_codecs"]})
            # The same tier encoded for speed (`--zstd-level 1`).
            jq = volstream_inproc(v, 0 if threads == NCORES else 1, "fast", 1)
            add(FAST_L1_ROW, threads, jq["encode_s"][0], jq["decode_s"][0],
                jq["compressed_bytes"] + jq["manifest_bytes"], {"packet_codecs": jq["packet_codecs"]})
            for p in ps:
                add(p["name"], threads, *peer_round(p, v, threads))
        te, td, size = volstream_cli(v)
        add("volstream CLI (process)", "default", te, td, size)
    out = []
    for name, r in acc.items():
        row = {"codec": name, "bytes": r["bytes"], "ratio": v["bytes"] / r["bytes"], "modes": {}}
        for k in ("codec", "codec_name", "packet_codecs", "levels", "brick", "packets",
                  "compressed_bytes", "manifest_bytes", "bytes_per_level"):
            if k in r:
                row[k if k not in ("codec",) else "codec_id"] = r[k]
        for t, m in r["modes"].items():
            row["modes"][t] = {
                "bytes": m["bytes"],
                "ratio": v["bytes"] / m["bytes"],
                "encode_MBps": rate_stats(v["bytes"], m["enc"]),
                "decode_MBps": rate_stats(v["bytes"], m["dec"]),
            }
        out.append(row)
    v["store"] = Path(acc["volstream"]["store"])
    v["store_zstd"] = Path(acc["volstream codec 1 (--codec zstd)"]["store"])
    v["store_fast"] = Path(acc[FAST_ROW]["store"])
    return out


# ---------------------------------------------------------------------------
# Transform


def s_step(a, axis):
    n = a.shape[axis]
    h = n // 2
    idx = lambda s: tuple(s if i == axis else slice(None) for i in range(3))  # noqa: E731
    even = a[idx(slice(0, 2 * h, 2))]
    odd = a[idx(slice(1, 2 * h, 2))]
    d = odd - even
    s = even + (d >> 1)
    if n % 2:
        s = np.concatenate([s, a[idx(slice(n - 1, n))]], axis=axis)
    return s, d


def numpy_s_transform(vol, levels):
    """3-D integer S-transform (x, then y, then z; odd ends pass to the low
    band), all eight subbands per cycle, `levels` cycles on the low band."""
    low = vol.astype(np.int32)
    subbands = []
    for _ in range(levels):
        bands = {(): low}
        for axis in (2, 1, 0):  # x, y, z of a (z, y, x) array
            nxt = {}
            for key, b in bands.items():
                s, d = s_step(b, axis)
                nxt[key + (0,)] = s
                nxt[key + (1,)] = d
            bands = nxt
        low = bands.pop((0, 0, 0))
        subbands.append(bands)
    return low, subbands


def s_unstep(s, d, axis, n):
    h = d.shape[axis]
    idx = lambda sl, arr: arr[tuple(sl if i == axis else slice(None) for i in range(3))]  # noqa: E731
    sp = idx(slice(0, h), s)
    even = sp - (d >> 1)
    odd = even + d
    shape = list(s.shape)
    shape[axis] = n
    out = np.empty(shape, dtype=np.int32)
    put = lambda sl: tuple(sl if i == axis else slice(None) for i in range(3))  # noqa: E731
    out[put(slice(0, 2 * h, 2))] = even
    out[put(slice(1, 2 * h, 2))] = odd
    if n % 2:
        out[put(slice(n - 1, n))] = idx(slice(h, h + 1), s)
    return out


def numpy_s_inverse(low, subbands, shape0):
    shapes = [tuple(shape0)]
    for _ in subbands:
        shapes.append(tuple((n + 1) // 2 for n in shapes[-1]))
    for k in range(len(subbands) - 1, -1, -1):
        bands = dict(subbands[k])
        bands[(0, 0, 0)] = low
        target = shapes[k]
        # Undo z, then y, then x.
        for depth, axis in ((2, 0), (1, 1), (0, 2)):
            nxt = {}
            keys = {key[:depth] for key in bands}
            for key in keys:
                n = target[axis]
                nxt[key] = s_unstep(bands[key + (0,)], bands[key + (1,)], axis, n)
            bands = nxt
        low = bands[()]
    return low


def bench_transform(v, levels):
    arr = v["arr"]
    dims = ",".join(map(str, v["dims"]))
    coarse_file = v["dir"] / "coarse.i32"
    acc = {"volstream (Rust, 1 thread)": [], "PyWavelets wavedecn haar (float64)": [],
           "numpy integer S-transform": []}
    rust_inv = []
    for run in range(RUNS):
        j = run_json([RUST_BENCH, "transform", v["raw"], dims, v["voxel"], 1, coarse_file])
        acc["volstream (Rust, 1 thread)"].append(j["forward_s"][0])
        rust_inv.append(j["inverse_s"][0])
        t = time.perf_counter()
        pywt.wavedecn(arr, "haar", level=levels)
        acc["PyWavelets wavedecn haar (float64)"].append(time.perf_counter() - t)
        t = time.perf_counter()
        low, subs = numpy_s_transform(arr, levels)
        acc["numpy integer S-transform"].append(time.perf_counter() - t)
        if run == 0:
            cz = j["coarse_dims"]
            rust_low = np.fromfile(coarse_file, dtype="<i4").reshape(cz[2], cz[1], cz[0])
            if not np.array_equal(rust_low, low):
                raise RuntimeError(f"{v['name']}: numpy S-transform's coarse band differs from volstream's")
            if not np.array_equal(numpy_s_inverse(low, subs, arr.shape), arr.astype(np.int32)):
                raise RuntimeError(f"{v['name']}: numpy S-transform inverse is not lossless")
    rows = [{"method": k, "levels": levels, "Mvoxel_per_s": rate_stats(arr.size, t)} for k, t in acc.items()]
    rows[0]["inverse_Mvoxel_per_s"] = rate_stats(arr.size, rust_inv)
    return rows


# ---------------------------------------------------------------------------
# Browser-side decoders in Node


def bench_node(v):
    d = v["dir"]
    a = v["u"]
    cs = [ic.htj2k_encode(a[z], prog_order="RPCL", bitspersample=v["bits"]) for z in range(a.shape[0])]
    (d / "slices.j2c").write_bytes(b"".join(cs))
    (d / "volume.zst").write_bytes(zstandard.ZstdCompressor(level=19).compress(a.tobytes()))
    if v["raw"].read_bytes() != v["u_raw"].read_bytes():
        log(f"note: {v['name']}: the node decoders are checked against the unsigned view")
    job = {
        "runs": RUNS,
        "raw": str(v["u_raw"]),
        "volume_raw": str(v["raw"]),
        "volstream": {"decoder_js": str(DECODER_JS), "wasm": str(WASM), "store": str(v["store"]),
                      "store_zstd": str(v["store_zstd"]), "store_fast": str(v["store_fast"])},
        "htj2k": {"file": str(d / "slices.j2c"), "lengths": [len(c) for c in cs],
                  "slice_bytes": a[0].nbytes},
        "zstd": {"file": str(d / "volume.zst")},
    }
    (d / "node-job.json").write_text(json.dumps(job))
    r = run_json(["node", BENCH / "node" / "decode.mjs", d / "node-job.json"])
    names = {"volstream_wasm": "volstream WASM (decoder.js)",
             "volstream_zstd_wasm": "volstream WASM, codec 1 store (--codec zstd)",
             "volstream_fast_wasm": "volstream WASM, fast-tier store (--codec fast)",
             "openjph_wasm": "HTJ2K RPCL, @cornerstonejs/codec-openjph WASM",
             "fzstd": "zstd -19, fzstd (pure JS)"}
    rows = [{"decoder": names[k], "compressed_bytes": r[k]["compressed_bytes"],
             "decode_MBps": rate_stats(v["bytes"], r[k]["decode_s"])} for k in names]
    # The default store again through the web client's own ParallelDecoder
    # (web/e2e/decode_workers.test.ts), with and without decode workers.
    out = d / "decode-workers.json"
    env = {**os.environ, "DECODE_WORKERS_JOB": str(d / "node-job.json"), "DECODE_WORKERS_OUT": str(out)}
    subprocess.run(["npx", "vitest", "run", "--config", "vitest.bench.config.ts", "e2e/decode_workers.test.ts"],
                   cwd=ROOT / "web", env=env, check=True, capture_output=True)
    pw = json.loads(out.read_text())
    alone = rate_stats(v["bytes"], pw["alone_s"])
    pooled = rate_stats(v["bytes"], pw["pooled_s"])
    rows.insert(2, {"decoder": f"volstream WASM, decode worker + {pw['helpers']} "
                               f"helper{'s' if pw['helpers'] != 1 else ''} (the web client's ParallelDecoder; "
                               f"{pooled['median'] / alone['median']:.2f} × the same without helpers, "
                               f"{alone['median']:.0f} MB/s)",
                    "compressed_bytes": rows[0]["compressed_bytes"], "decode_MBps": pooled,
                    "cores": pw["cores"]})
    return {"node": r["node"], "rows": rows}


# ---------------------------------------------------------------------------
# Progressive transmission: byte counts and decode times of each approach


def centred_roi(dims, size):
    lo, hi = [], []
    for n in dims:
        e = min(size, n)
        a = (n - e) // 2
        lo.append(a)
        hi.append(a + e)
    return lo + hi


def at_level(roi, k):
    lo = [c >> k for c in roi[:3]]
    hi = [-((-c) >> k) for c in roi[3:]]
    return lo + hi


def timed(f, runs):
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t)
    return ts, r


def gz(data):
    return gzip.compress(data, compresslevel=6, mtime=0)


def downsample_mean(a):
    """2x2x2 mean (floor) over the voxels that exist; odd ends average fewer."""
    z, y, x = a.shape
    pad = np.zeros(((z + 1) // 2 * 2, (y + 1) // 2 * 2, (x + 1) // 2 * 2), dtype=np.int64)
    cnt = np.zeros_like(pad)
    pad[:z, :y, :x] = a
    cnt[:z, :y, :x] = 1
    s = pad.reshape(pad.shape[0] // 2, 2, pad.shape[1] // 2, 2, pad.shape[2] // 2, 2).sum(axis=(1, 3, 5))
    c = cnt.reshape(cnt.shape[0] // 2, 2, cnt.shape[1] // 2, 2, cnt.shape[2] // 2, 2).sum(axis=(1, 3, 5))
    return (s // c).astype(a.dtype)


def chunks_meeting(shape_zyx, box, c=64):
    """Chunk coordinates (cz, cy, cx) of c^3 chunks meeting box (x0,y0,z0,x1,y1,z1)."""
    x0, y0, z0, x1, y1, z1 = box
    return [(cz, cy, cx)
            for cz in range(z0 // c, (z1 - 1) // c + 1)
            for cy in range(y0 // c, (y1 - 1) // c + 1)
            for cx in range(x0 // c, (x1 - 1) // c + 1)]


class Pyramid:
    """Neuroglancer precomputed-style: each level a separate mean-downsampled
    copy, in 64^3 chunks, raw encoding, each chunk gzip'd."""

    def __init__(self, arr, levels, spacing):
        self.levels = [arr]
        for _ in range(levels):
            self.levels.append(downsample_mean(self.levels[-1]))
        self.chunks = []
        for a in self.levels:
            m = {}
            for cz in range(0, a.shape[0], 64):
                for cy in range(0, a.shape[1], 64):
                    for cx in range(0, a.shape[2], 64):
                        m[(cz // 64, cy // 64, cx // 64)] = gz(
                            np.ascontiguousarray(a[cz:cz + 64, cy:cy + 64, cx:cx + 64]).tobytes())
            self.chunks.append(m)
        info = {"@type": "neuroglancer_multiscale_volume", "data_type": str(arr.dtype), "num_channels": 1,
                "type": "image", "scales": [
                    {"chunk_sizes": [[64, 64, 64]], "encoding": "raw", "key": f"{2 ** k}_{2 ** k}_{2 ** k}",
                     "resolution": [s * 2 ** k for s in spacing],
                     "size": [a.shape[2], a.shape[1], a.shape[0]], "voxel_offset": [0, 0, 0]}
                    for k, a in enumerate(self.levels)]}
        self.info_bytes = len(json.dumps(info))
        self.stored = sum(len(b) for m in self.chunks for b in m.values())

    def fetch(self, level, box):
        keys = chunks_meeting(self.levels[level].shape, box)
        return [self.chunks[level][k] for k in keys], keys

    def decode(self, level, keys, blobs):
        a = self.levels[level]
        out = np.empty_like(a)
        for (cz, cy, cx), b in zip(keys, blobs):
            sub = out[cz * 64:cz * 64 + 64, cy * 64:cy * 64 + 64, cx * 64:cx * 64 + 64]
            sub[...] = np.frombuffer(zlib.decompress(b, 31), dtype=a.dtype).reshape(sub.shape)
        return out


def htj2k_parts(cs):
    """Byte offsets where each resolution's tile-part ends (codestream written
    with one tile-part per resolution)."""
    i = 2
    ends = []
    while i < len(cs):
        (m,) = struct.unpack(">H", cs[i:i + 2])
        if m == 0xFF90:
            psot = struct.unpack(">I", cs[i + 6:i + 10])[0]
            ends.append(i + psot)
            i += psot
        elif m == 0xFFD9:
            break
        else:
            i += 2 + struct.unpack(">H", cs[i + 2:i + 4])[0]
    return ends


def skip_for(n, limit=64):
    s = 0
    while -(-n // (1 << s)) > limit:
        s += 1
    return s


def bench_progressive(v):
    arr, u = v["arr"], v["u"]
    dims = v["dims"]
    runs = RUNS
    rois = []
    for size in ROI_SIZES:
        r = centred_roi(dims, size)
        if r not in [x["roi"] for x in rois]:
            rois.append({"size": size, "roi": r})
    # volstream: plans and in-process decode times (one thread).
    j = run_json([RUST_BENCH, "progressive", v["raw"], ",".join(map(str, dims)), v["voxel"], v["store"], runs,
                  *[",".join(map(str, r["roi"])) for r in rois]])
    levels = j["levels"]
    full_raw = arr.tobytes()
    # Whole file gzip'd.
    gzb = gz(full_raw)
    gz_t, gz_out = timed(lambda: gzip.decompress(gzb), runs)
    assert gz_out == full_raw
    # Pyramid.
    pyr = Pyramid(arr, levels, v["spacing"])
    # HTJ2K RPCL per slice, one tile-part per resolution (TLM in the header).
    cs = [ic.htj2k_encode(u[z], prog_order="RPCL", bitspersample=v["bits"], tlm=True,
                          tilepart=ic.HTJ2K.TILEPART.RESOLUTIONS) for z in range(u.shape[0])]
    parts = [htj2k_parts(c) for c in cs]
    nres = len(parts[0])
    s_prev = min(max(1, skip_for(max(dims[0], dims[1]))), nres - 1)
    s_half = min(1, nres - 1)

    def prefix(z, skip):
        return cs[z][:parts[z][nres - 1 - skip]]

    def ht_decode(zs, skip):
        out = []
        for z in zs:
            c = cs[z] if skip == 0 else prefix(z, skip) + b"\xff\xd9"
            out.append(ic.htj2k_decode(c, skipres=skip) if skip else ic.htj2k_decode(c))
        return out

    ref_prev = [ic.htj2k_decode(c, skipres=s_prev) for c in cs]
    prev_t, prev_out = timed(lambda: ht_decode(range(len(cs)), s_prev), runs)
    if not all(np.array_equal(a, b) for a, b in zip(prev_out, ref_prev)):
        raise RuntimeError(f"{v['name']}: HTJ2K preview from the byte prefix differs")
    top = pyr.levels[levels]
    pyr_first_blobs, pyr_first_keys = pyr.fetch(levels, [0, 0, 0, top.shape[2], top.shape[1], top.shape[0]])
    first_bytes = {
        "gzip": len(gzb),
        "pyramid": pyr.info_bytes + sum(map(len, pyr_first_blobs)),
        "htj2k": sum(len(prefix(z, s_prev)) for z in range(len(cs))),
    }
    pyr_first_t, _ = timed(lambda: pyr.decode(levels, pyr_first_keys, pyr_first_blobs), runs)
    vs_first = j["first"]
    result = {
        "levels": levels,
        "preview": {
            "volstream": {"dims": vs_first["image_dims"]},
            "pyramid": {"dims": [pyr.levels[levels].shape[2], pyr.levels[levels].shape[1],
                                 pyr.levels[levels].shape[0]]},
            "htj2k": {"dims": [-(-dims[0] // 2 ** s_prev), -(-dims[1] // 2 ** s_prev), dims[2]],
                      "skipped_resolutions": s_prev, "resolutions": nres},
        },
        "stored_bytes": {"volstream": v["store_bytes"], "gzip": len(gzb), "pyramid": pyr.stored + pyr.info_bytes,
                         "htj2k": sum(len(c) for c in cs)},
        "manifest_bytes": j["manifest_bytes"],
        "rois": [],
    }
    for r, jr in zip(rois, j["rois"]):
        roi = r["roi"]
        zs = range(roi[2], roi[5])
        # HTJ2K: the ROI's slices to half resolution, then in full.
        half_bytes = first_bytes["htj2k"] + sum(len(prefix(z, s_half)) - len(prefix(z, s_prev)) for z in zs)
        full_bytes = half_bytes + sum(len(cs[z]) - len(prefix(z, s_half)) for z in zs)
        if s_half >= s_prev:
            half_bytes = first_bytes["htj2k"]
            full_bytes = half_bytes + sum(len(cs[z]) - len(prefix(z, s_prev)) for z in zs)
        ht_half_t, _ = timed(lambda: ht_decode(zs, s_half), runs)
        ht_full_t, ht_full = timed(lambda: ht_decode(zs, 0), runs)
        for z, img in zip(zs, ht_full):
            if not np.array_equal(img, u[z]):
                raise RuntimeError(f"{v['name']}: HTJ2K slice {z} differs")
        # Pyramid: level-1 chunks of the ROI, then level-0 chunks.
        b1, k1 = pyr.fetch(1, at_level(roi, 1))
        b0, k0 = pyr.fetch(0, roi)
        p_half_t, _ = timed(lambda: pyr.decode(1, k1, b1), runs)
        p_full_t, p_full = timed(lambda: pyr.decode(0, k0, b0), runs)
        x0, y0, z0, x1, y1, z1 = roi
        assert np.array_equal(p_full[z0:z1, y0:y1, x0:x1], arr[z0:z1, y0:y1, x0:x1])
        vs = {"first": vs_first, "half": jr["half"], "lossless": jr["lossless"]}
        result["rois"].append({
            "size": r["size"], "roi": roi,
            "stages": {
                "first": {
                    "volstream": {"packet_bytes": vs_first["packet_bytes"], "packets": vs_first["packets"],
                                  "decode_s": stats(vs_first["decode_s"])},
                    "gzip": {"bytes": len(gzb), "decode_s": stats(gz_t)},
                    "pyramid": {"bytes": first_bytes["pyramid"], "decode_s": stats(pyr_first_t)},
                    "htj2k": {"bytes": first_bytes["htj2k"], "decode_s": stats(prev_t)},
                },
                "half": {
                    "volstream": {"packet_bytes": vs["half"]["packet_bytes"], "packets": vs["half"]["packets"],
                                  "decode_s": stats(vs["half"]["decode_s"])},
                    "gzip": {"bytes": len(gzb), "decode_s": stats(gz_t)},
                    "pyramid": {"bytes": first_bytes["pyramid"] + sum(map(len, b1)), "decode_s": stats(p_half_t)},
                    "htj2k": {"bytes": half_bytes, "decode_s": stats(ht_half_t)},
                },
                "lossless": {
                    "volstream": {"packet_bytes": vs["lossless"]["packet_bytes"],
                                  "packets": vs["lossless"]["packets"],
                                  "decode_s": stats(vs["lossless"]["decode_s"])},
                    "gzip": {"bytes": len(gzb), "decode_s": stats(gz_t)},
                    "pyramid": {"bytes": first_bytes["pyramid"] + sum(map(len, b1)) + sum(map(len, b0)),
                                "decode_s": stats(p_full_t)},
                    "htj2k": {"bytes": full_bytes, "decode_s": stats(ht_full_t)},
                },
            },
        })
    return result


# Requests in sequence before the data flows (all of a stage's requests are
# pipelined): gzip one GET; the others first fetch their metadata.
ROUNDS = {"volstream": 2, "gzip": 1, "pyramid": 2, "htj2k": 2}


def model_time(nbytes, rounds, decode_s, mbit):
    return rounds * RTT_S + nbytes * 8 / (mbit * 1e6) + decode_s


# ---------------------------------------------------------------------------
# End to end: volstream serve --max-rate + volstream fetch, through a proxy
# on 127.0.0.1 that adds the round trip and paces the link


BUCKET = 16384


def quickack(sock):
    try:
        sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, "TCP_QUICKACK", 12), 1)
    except (OSError, AttributeError):
        pass


class LinkProxy:
    """TCP proxy on 127.0.0.1: every byte is delayed by half the round trip
    in each direction, and the server-to-client direction is paced to the
    link rate (a virtual link clock with at most 16 KiB of idle credit, so
    the server's own paced 16 KiB pieces pass unchanged while a burst such
    as the manifest is paced). ACKs are sent at once (TCP_QUICKACK)."""

    def __init__(self, upstream_port, rate_bytes, one_way_s):
        self.up = upstream_port
        self.rate = rate_bytes
        self.delay = one_way_s
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.ready.wait(10)

    def _run(self):
        asyncio.set_event_loop(self.loop)
        self.server = self.loop.run_until_complete(asyncio.start_server(self._conn, "127.0.0.1", 0))
        self.port = self.server.sockets[0].getsockname()[1]
        self.ready.set()
        self.loop.run_forever()

    async def _pipe(self, reader, sock, writer, paced):
        q: asyncio.Queue = asyncio.Queue()

        async def feed():
            while True:
                data = await reader.read(16384)
                # Acknowledge at once: a delayed ACK (40 ms) held back by the
                # proxy would stall a sender's Nagle algorithm, which the
                # real link's far end would not do.
                quickack(sock)
                await q.put((time.monotonic() + self.delay, data))
                if not data:
                    return

        async def drain():
            # The link's virtual clock: a chunk leaves when the link has
            # sent everything before it; idle time is credited up to one
            # bucket (16 KiB), and none at the start. Sleeping late does not
            # move the clock, so scheduling delays do not add up.
            clock = time.monotonic()
            while True:
                due, data = await q.get()
                if not data:
                    break
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                if paced:
                    clock = max(clock, time.monotonic() - BUCKET / self.rate) + len(data) / self.rate
                    wait = clock - time.monotonic()
                    if wait > 0:
                        await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()
            try:
                writer.write_eof()
            except OSError:
                pass

        f = asyncio.ensure_future(feed())
        try:
            await drain()
        except (ConnectionError, OSError):
            pass
        finally:
            f.cancel()

    async def _conn(self, creader, cwriter):
        try:
            ureader, uwriter = await asyncio.open_connection("127.0.0.1", self.up)
        except OSError:
            cwriter.close()
            return
        csock, usock = cwriter.get_extra_info("socket"), uwriter.get_extra_info("socket")
        for so in (csock, usock):
            quickack(so)
        try:
            await asyncio.gather(self._pipe(creader, csock, uwriter, False),
                                 self._pipe(ureader, usock, cwriter, True), return_exceptions=True)
        except asyncio.CancelledError:
            pass
        for w in (uwriter, cwriter):
            w.close()

    def close(self):
        async def stop():
            self.server.close()
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self.loop.stop()

        asyncio.run_coroutine_threadsafe(stop(), self.loop)
        self.thread.join(5)


class Server:
    def __init__(self, rate_bytes=None):
        cmd = [str(VOLSTREAM), "serve", str(WORK / "repo"), "--cache", str(WORK / "cache"),
               "--addr", "127.0.0.1:0"]
        if rate_bytes:
            cmd += ["--max-rate", str(int(rate_bytes))]
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        line = self.p.stdout.readline()
        m = re.search(r"http://([\d.]+):(\d+)/", line)
        if not m:
            self.close()
            raise RuntimeError(f"volstream serve did not say where it listens: {line!r}")
        self.port = int(m.group(2))
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.time() + 600
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(self.url + "/api/datasets") as r:
                    ds = json.load(r)
                if ds and all(d["status"] in ("ready", "failed") for d in ds):
                    self.datasets = {d["id"]: d for d in ds}
                    return
            except OSError:
                pass
            time.sleep(0.2)
        self.close()
        raise RuntimeError("volstream serve did not finish ingesting")

    def close(self):
        self.p.terminate()
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()


def stream_bytes(url, ds, roi, level):
    """Exact bytes of a stream answer: header, frames, end frame."""
    q = f"roi={','.join(map(str, roi))}&level={level}"
    with urllib.request.urlopen(f"{url}/api/datasets/{ds}/stream?{q}") as r:
        body = r.read()
    (jl,) = struct.unpack("<I", body[8:12])
    header = json.loads(body[12:12 + jl])
    return {"total": len(body), "header": 12 + jl, "packets": len(header["packets"]),
            "payload": header["total_bytes"]}


FETCH_LINE = re.compile(r"^level\s+(\d+)\s+(\w+)\s+(\d+) bytes\s+(\d+) total\s+([\d.]+) s", re.M)


def fetch(url, ds, roi, level, out):
    cmd = [str(VOLSTREAM), "fetch", url, "--dataset", ds, "--level", str(level), "-o", str(out)]
    if roi:
        cmd += ["--roi", ",".join(map(str, roi))]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode:
        raise RuntimeError(f"volstream fetch failed: {r.stderr.strip()}")
    lines = FETCH_LINE.findall(r.stdout)
    m = re.search(r"in ([\d.]+) s\)", r.stdout)
    return {"last_packet_s": float(lines[-1][4]), "frames_bytes": int(lines[-1][3]),
            "image_s": float(m.group(1)) if m else None, "process_s": wall}


def bench_e2e(vols, prog):
    res = {"rates_mbit": [], "exact": {}}
    srv = Server()
    try:
        for v in vols:
            ds = v["name"]
            if srv.datasets.get(ds, {}).get("status") != "ready":
                raise RuntimeError(f"dataset {ds} is not ready: {srv.datasets.get(ds)}")
            with urllib.request.urlopen(f"{srv.url}/api/datasets/{ds}") as r:
                mbytes = len(r.read())
            p = prog[ds]
            ex = {"manifest_http_bytes": mbytes,
                  "first": stream_bytes(srv.url, ds, [0, 0, 0] + v["dims"], p["levels"]), "rois": []}
            for r in p["rois"]:
                ex["rois"].append({"roi": r["roi"],
                                   "half": stream_bytes(srv.url, ds, r["roi"], 1),
                                   "lossless": stream_bytes(srv.url, ds, r["roi"], 0)})
            res["exact"][ds] = ex
    finally:
        srv.close()
    rates = [30] if QUICK else RATES_MBIT
    e2e_runs = 1 if QUICK else 3
    out = WORK / "fetched.raw"
    for mbit in rates:
        rate = mbit * 1e6 / 8
        srv = Server(rate)
        proxy = LinkProxy(srv.port, rate, RTT_S / 2)
        url = f"http://127.0.0.1:{proxy.port}"
        rows = []
        try:
            for v in vols:
                ds = v["name"]
                p = prog[ds]
                log(f"  end to end {mbit} Mbit/s {ds}")
                jobs = [("first", None, None, p["levels"])]
                for r in p["rois"]:
                    jobs += [("half", r["size"], r["roi"], 1), ("lossless", r["size"], r["roi"], 0)]
                for stage, size, roi, level in jobs:
                    ms = [fetch(url, ds, roi, level, out) for _ in range(e2e_runs)]
                    rows.append({"volume": ds, "stage": stage, "roi_size": size, "roi": roi, "level": level,
                                 "image_s": stats([m["image_s"] for m in ms]),
                                 "last_packet_s": stats([m["last_packet_s"] for m in ms]),
                                 "frames_bytes": ms[0]["frames_bytes"]})
        finally:
            proxy.close()
            srv.close()
        res["rates_mbit"].append({"mbit": mbit, "runs": e2e_runs, "rows": rows})
    return res


# ---------------------------------------------------------------------------
# Report


def cmd_out(cmd):
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "n/a"


def dist_version(name):
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "n/a"


def machine():
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    ver = ic.version(dict)
    node_pkgs = {}
    for name in ("@cornerstonejs/codec-openjph", "fzstd"):
        try:
            node_pkgs[name] = json.loads((BENCH / "node_modules" / name / "package.json").read_text())["version"]
        except OSError:
            node_pkgs[name] = "n/a"
    dirty = cmd_out(["git", "-C", str(ROOT), "status", "--porcelain", "--", "crates"])
    return {
        "cpu": cpu, "cores": NCORES, "kernel": platform.release(),
        "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30, 1),
        "python": platform.python_version(), "rustc": cmd_out(["rustc", "--version"]),
        "node": cmd_out(["node", "--version"]), "volstream": cmd_out([str(VOLSTREAM), "--version"]),
        "git": cmd_out(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"]) + (" + uncommitted crates/ changes" if dirty not in ("", "n/a") else ""),
        "python_packages": {
            **{k: dist_version(k) for k in ("imagecodecs", "zstandard", "blosc2", "PyWavelets", "numpy",
                                            "nibabel", "pydicom")},
            "openjpeg": ver.get("openjpeg"), "openjph": ver.get("openjph"), "charls": ver.get("charls"),
            "libjxl": ver.get("libjxl"), "libzstd": ".".join(map(str, zstandard.ZSTD_VERSION)),
        },
        "node_packages": node_pkgs,
    }


def f_rate(s):
    return f"{s['median']:.1f} ({s['min']:.1f}–{s['max']:.1f})" if s["median"] < 100 else \
        f"{s['median']:.0f} ({s['min']:.0f}–{s['max']:.0f})"


def f_ms(s):
    return f"{s['median'] * 1e3:.1f} ({s['min'] * 1e3:.1f}–{s['max'] * 1e3:.1f})"


def f_x(a, b):
    return f"{a / b:.2f}" if b else "–"


def fmt_bytes(n):
    return f"{n:,}".replace(",", " ")


def render(data):
    m = data["machine"]
    L = []
    w = L.append
    pk = m["python_packages"]
    w("## Peer benchmarks (`make bench`)\n")
    w(f"Written by `bench/run.py` on {data['date']} in {data['wall_s'] / 60:.1f} min "
      f"({'quick mode, ' if data['quick'] else ''}{data['runs']} runs per number, all codecs "
      "interleaved run by run so that drift hits them alike). Cells are **median (min–max)**; "
      "the machine is shared and noisy, so read ratios measured side by side, not absolute speeds. "
      "Raw numbers: [benchmarks.json](benchmarks.json).\n")
    w(f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, Linux {m['kernel']}. "
      f"{m['volstream']} ({m['git']}), {m['rustc']}; Python {m['python']}: imagecodecs {pk['imagecodecs']} "
      f"(OpenJPEG {pk['openjpeg']}, OpenJPH {pk['openjph']}, CharLS {pk['charls']}, libjxl {pk['libjxl']}), "
      f"zstandard {pk['zstandard']} (libzstd {pk['libzstd']}), blosc2 {pk['blosc2']}, "
      f"PyWavelets {pk['PyWavelets']}, numpy {pk['numpy']}; Node {m['node']}: "
      + ", ".join(f"{k} {v}" for k, v in m["node_packages"].items()) + ".\n")
    w("### Inputs\n")
    w("| Volume | Dims (x×y×z) | Voxel | Bits coded by 2-D codecs | Bytes | Source |")
    w("| --- | --- | --- | --- | --- | --- |")
    for v in data["volumes"]:
        also = f" (same voxels: {', '.join(v['also'])})" if v["also"] else ""
        w(f"| {v['name']} | {'×'.join(map(str, v['dims']))} | {v['voxel']} | {v['bits']} | "
          f"{fmt_bytes(v['bytes'])} | `{v['source']}`{also} |")
    w("")
    # Codec tables
    w("### Lossless codecs: ratio and speed\n")
    w("Ratio = original bytes / compressed bytes (volstream: `packets.bin` + `manifest.json` of the store). "
      "MB/s of original bytes (10^6). *1 thread*: one core; *N cores*: volstream on rayon's pool, 2-D codecs "
      "slice-parallel on a thread pool, zstd with its worker threads (its decoder is single-threaded), blosc2 "
      "with `nthreads`. 2-D codecs code axial slices at the bit depth in the inputs table; every round trip is "
      "compared bit for bit. `volstream CLI` times the `volstream encode`/`decode` processes "
      "(NIfTI in, raw out, default threads, process start-up included). volstream's in-process decode "
      "(`Store::open` + `Store::decode`) is, per run, the median of five decodes that follow two untimed ones "
      "in the same process (the second leaves glibc's heap holding a whole output; the third still faults "
      "pages in now and then), warm as the peers' decoders are in this long-lived Python process (each peer "
      "decodes slice by slice, into buffers small enough for the allocator to reuse). The *volstream/peer* columns divide "
      "volstream's (in-process) median by the peer's: above 1 volstream is denser or faster.\n")
    n = data["machine"]["cores"]
    for v in data["volumes"]:
        rows = data["codecs"][v["name"]]
        vs = next(r for r in rows if r["codec"] == "volstream")
        w(f"#### {v['name']}\n")
        w(f"volstream codec id {vs.get('codec_id')} (`{vs.get('codec_name')}`), packet codec ids "
          f"{vs.get('packet_codecs')}, {vs.get('levels')} levels, {vs.get('packets')} packets; "
          f"ratio on `packets.bin` alone {v['bytes'] / vs['compressed_bytes']:.3f}.\n")
        w(f"| Codec | Ratio | Encode 1 thread | Decode 1 thread | Encode {n} cores | Decode {n} cores | "
          f"volstream/peer: ratio | enc 1t | dec 1t | enc {n}c | dec {n}c |")
        w("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in rows:
            mo = r["modes"]
            one = mo.get("1")
            al = mo.get(str(n)) or mo.get("default")
            other = {f"{mm['ratio']:.3f}" for mm in mo.values()} - {f"{r['ratio']:.3f}"}
            cells = [r["codec"], f"{r['ratio']:.3f}" + (f" ({n} threads: {', '.join(sorted(other))})" if other else "")]
            cells += [f_rate(one["encode_MBps"]) if one else "–", f_rate(one["decode_MBps"]) if one else "–"]
            cells += [f_rate(al["encode_MBps"]) if al else "–", f_rate(al["decode_MBps"]) if al else "–"]
            cells.append(f_x(vs["ratio"], r["ratio"]))
            for key, mode in (("encode_MBps", "1"), ("decode_MBps", "1"), ("encode_MBps", str(n)),
                              ("decode_MBps", str(n))):
                a, b = vs["modes"].get(mode), mo.get(mode)
                cells.append(f_x(a[key]["median"], b[key]["median"]) if a and b else "–")
            w("| " + " | ".join(cells) + " |")
        w("")
    # headline
    w("### Headline: volstream's lossless ratio / each peer's\n")
    names = [r["codec"] for r in data["codecs"][data["volumes"][0]["name"]]
             if not r["codec"].startswith("volstream")]
    w("| Volume | volstream ratio | " + " | ".join(names) + " |")
    w("| --- | --- | " + " | ".join("---" for _ in names) + " |")
    for v in data["volumes"]:
        rows = {r["codec"]: r for r in data["codecs"][v["name"]]}
        vr = rows["volstream"]["ratio"]
        w(f"| {v['name']} | {vr:.3f} | " + " | ".join(f_x(vr, rows[k]["ratio"]) for k in names) + " |")
    w("")
    # transform
    w("### Forward transform\n")
    w("Mvoxel/s of level-0 voxels through all levels of the volume (volstream's default levels), one thread: "
      "volstream's Rust `forward_cycle_from` + `forward_cycle` (in-process, buffers allocated once); "
      "PyWavelets `wavedecn(vol, 'haar', level=L)` (converts to float64); a numpy integer S-transform "
      "(`bench/run.py`, eight subbands per cycle; its coarse band is checked equal to volstream's and its "
      "inverse lossless).\n")
    w("| Volume | Levels | Method | Mvoxel/s | volstream/peer |")
    w("| --- | --- | --- | --- | --- |")
    for v in data["volumes"]:
        rows = data["transform"][v["name"]]
        base = rows[0]["Mvoxel_per_s"]["median"]
        for r in rows:
            w(f"| {v['name']} | {r['levels']} | {r['method']} | {f_rate(r['Mvoxel_per_s'])} | "
              f"{f_x(base, r['Mvoxel_per_s']['median']) if r is not rows[0] else '–'} |")
        w(f"| {v['name']} | {rows[0]['levels']} | volstream inverse (Rust, 1 thread) | "
          f"{f_rate(rows[0]['inverse_Mvoxel_per_s'])} | – |")
    w("")
    # node
    w("### Browser-side decode (Node)\n")
    w(f"Node {m['node']}, one thread, MB/s of original bytes, the whole volume: volstream's WASM decoder "
      "(`decoder.js`: every packet pushed, then `extractView` at level 0, the volume read in the module's "
      "memory as the web client's worker reads it), OpenJPH's WASM build decoding each "
      "HTJ2K RPCL slice (one decoder reused, so each slice is copied out before the next), fzstd decompressing "
      "the zstd -19 frame of the volume. Every output is compared with the original bytes.\n")
    w("The codec-1 row decodes the store of `volstream encode --codec zstd` (its packets go through libzstd "
      "compiled for wasm32, as natively), the fast-tier row that of `volstream encode --codec fast` (codec-3 "
      "packets unpacked with WASM's 128-bit SIMD, codec-1 packets as before). *volstream/peer* divides the default "
      "store's speed by each peer's, *fast tier/peer* the fast-tier store's.\n")
    w("The *decode worker + helpers* row is the default store through the web client's `ParallelDecoder` "
      "(web/src/backend/decode_pool.ts) with one helper per other core on Node's worker_threads: the decode "
      "worker keeps the reconstructor and decodes too, the helpers decode codec-2 detail packets from the low "
      "band of their brick; its ratio is to the same decoder without helpers in the same job. It is not a "
      "per-worker figure, so the peer ratios use the one-thread rows.\n")
    w("| Volume | Decoder | Compressed bytes | Decode MB/s | volstream/peer | fast tier/peer |")
    w("| --- | --- | --- | --- | --- | --- |")
    for v in data["volumes"]:
        rows = data["node"][v["name"]]["rows"]
        ours = [r for r in rows if r["decoder"].startswith("volstream") and "cores" not in r]
        base = ours[0]["decode_MBps"]["median"]
        fast = next((r["decode_MBps"]["median"] for r in ours if "--codec fast" in r["decoder"]), None)
        for r in rows:
            peer = r["decode_MBps"]["median"]
            mine = r["decoder"].startswith("volstream")
            vs = "–" if mine else f_x(base, peer)
            c1 = "–" if mine or fast is None else f_x(fast, peer)
            w(f"| {v['name']} | {r['decoder']} | {fmt_bytes(r['compressed_bytes'])} | {f_rate(r['decode_MBps'])} | "
              f"{vs} | {c1} |")
    w("")
    # progressive
    w("### Progressive transmission: bytes and time to a first image and to a lossless ROI\n")
    w("Stages of one session: **first** = a first 3-D image of the whole volume; **half** = the ROI at half "
      "resolution; **lossless** = the ROI exact. ROIs are centred cubes of 64³ and 128³ (clamped to the "
      "volume). Bytes are cumulative from the start of the session; time = round trips × 10 ms + bytes / link "
      "rate + the measured time (one thread, median) to decode that stage's image from the bytes held "
      "(no overlap of decoding with transfer assumed, for anyone).\n")
    w("- **volstream**: the manifest (as served), then one `/stream?roi=…&level=0` answer whose prefix "
      "carries each stage: the stream header, 8 bytes of framing per packet, the coarse packets, then the "
      "ROI's detail bricks (exact byte counts read from `volstream serve`); first image = the coarse band "
      "(level L); 2 round trips.")
    w("- **gzip**: the whole volume gzip'd (level 6); every stage needs all of it; 1 round trip.")
    w("- **pyramid** (Neuroglancer precomputed style): each level a separate mean-downsampled copy in 64³ "
      "chunks, each gzip'd; the info JSON, then the coarsest level (first), the level-1 chunks meeting the ROI "
      "(half), the level-0 chunks meeting the ROI (lossless); 2 round trips.")
    w("- **HTJ2K**: each slice an HTJ2K RPCL codestream, one tile-part per resolution, TLM marker; first = the "
      "resolutions of every slice up to the one whose extents are at most 64 (as volstream's coarse band; "
      "in-plane only, every slice), half = the ROI's slices to half resolution, lossless = the ROI's slices in "
      "full (all whole slices: no precincts); 2 round trips, metadata not counted.\n")
    for v in data["volumes"]:
        p = data["progressive"][v["name"]]
        pv = p["preview"]
        w(f"#### {v['name']}\n")
        w(f"First image: volstream {'×'.join(map(str, pv['volstream']['dims']))} (level {p['levels']}), pyramid "
          f"{'×'.join(map(str, pv['pyramid']['dims']))}, HTJ2K {'×'.join(map(str, pv['htj2k']['dims']))} "
          f"({pv['htj2k']['skipped_resolutions']} of {pv['htj2k']['resolutions'] - 1} decomposition levels "
          f"skipped). Stored bytes: " + ", ".join(f"{k} {fmt_bytes(b)}" for k, b in p["stored_bytes"].items())
          + ".\n")
        hdr = " | ".join(f"{r} Mbit/s" for r in RATES_MBIT)
        w(f"| ROI | Stage | Method | Bytes | Decode ms | {hdr} | volstream/peer bytes | "
          + " | ".join(f"time @{r}" for r in RATES_MBIT) + " |")
        w("| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in RATES_MBIT) + " | --- | "
          + " | ".join("---" for _ in RATES_MBIT) + " |")
        for r in p["rois"]:
            for stage in ("first", "half", "lossless"):
                st = r["stages"][stage]
                base = st["volstream"]
                for meth in ("volstream", "gzip", "pyramid", "htj2k"):
                    s = st[meth]
                    tt = [model_time(s["bytes"], ROUNDS[meth], s["decode_s"]["median"], mb) for mb in RATES_MBIT]
                    bt = [model_time(base["bytes"], ROUNDS["volstream"], base["decode_s"]["median"], mb)
                          for mb in RATES_MBIT]
                    roi = "×".join(str(r["roi"][3 + i] - r["roi"][i]) for i in range(3))
                    cells = [roi, stage, meth, fmt_bytes(s["bytes"]), f_ms(s["decode_s"])]
                    cells += [f"{t * 1e3:.0f} ms" for t in tt]
                    if meth == "volstream":
                        cells += ["–"] + ["–" for _ in RATES_MBIT]
                    else:
                        cells += [f_x(base["bytes"], s["bytes"])] + [f_x(a, b) for a, b in zip(bt, tt)]
                    w("| " + " | ".join(cells) + " |")
        w("")
    # e2e
    e = data.get("e2e")
    if e:
        w("### End to end: `volstream serve --max-rate` + `volstream fetch`\n")
        w("Measured on 127.0.0.1: `volstream serve --max-rate RATE` behind a proxy in `bench/run.py` that adds "
          "5 ms each way (10 ms round trips) and paces the server-to-client direction at the same rate (so the "
          "manifest is paced too). One `volstream fetch` per stage (`--level L` for the first image, "
          "`--roi R --level 1`, `--roi R --level 0`): *image* = fetch's own time to the reconstructed image "
          "(manifest, stream, decoding, reconstruction, writing the file), *last packet* = when the stage's last "
          "packet arrived. *Model* = the computed volstream time of the table above; measured/model near 1 "
          "says the model that the peers are judged by holds.\n")
        w("| Rate | Volume | ROI | Stage | Bytes (frames) | Last packet s | Image s | Model s | measured/model |")
        w("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for blk in e["rates_mbit"]:
            for row in blk["rows"]:
                p = data["progressive"][row["volume"]]
                if row["stage"] == "first":
                    st = p["rois"][0]["stages"]["first"]["volstream"]
                    roi = "–"
                else:
                    rr = next(x for x in p["rois"] if x["roi"] == row["roi"])
                    st = rr["stages"][row["stage"]]["volstream"]
                    roi = "×".join(str(row["roi"][3 + i] - row["roi"][i]) for i in range(3))
                mt = model_time(st["bytes"], ROUNDS["volstream"], st["decode_s"]["median"], blk["mbit"])
                w(f"| {blk['mbit']} Mbit/s | {row['volume']} | {roi} | {row['stage']} | "
                  f"{fmt_bytes(row['frames_bytes'])} | {row['last_packet_s']['median']:.3f} "
                  f"({row['last_packet_s']['min']:.3f}–{row['last_packet_s']['max']:.3f}) | "
                  f"{row['image_s']['median']:.3f} ({row['image_s']['min']:.3f}–{row['image_s']['max']:.3f}) | "
                  f"{mt:.3f} | {row['image_s']['median'] / mt:.2f} |")
        w(f"\n{e['rates_mbit'][0]['runs']} run(s) per cell.\n")
    return "\n".join(L)


def write_docs(data):
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    (OUT_DIR / ("benchmarks-quick.json" if QUICK else "benchmarks.json")).write_text(
        json.dumps(data, indent=1, default=str) + "\n")
    section = f"{BEGIN}\n{render(data)}\n{END}"
    md = OUT_DIR / ("benchmarks-quick.md" if QUICK else "benchmarks.md")
    text = md.read_text() if md.exists() else "# Benchmarks\n\nEvery number here is written by a script; see each section.\n"
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + section + text[text.index(END) + len(END):]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    md.write_text(text)
    log(f"wrote {md}")


def main():
    t0 = time.time()
    for p in (VOLSTREAM, RUST_BENCH, WASM):
        if not p.exists():
            raise SystemExit(f"{p} is missing: run bench/run.sh (make bench)")
    if WORK.exists():
        shutil.rmtree(WORK)
    WORK.mkdir(parents=True)
    vols = load_volumes()
    log(f"{len(vols)} volume(s), {RUNS} runs{' (quick)' if QUICK else ''}")
    data = {"date": datetime.datetime.now().isoformat(timespec="seconds"), "quick": QUICK, "runs": RUNS,
            "rtt_s": RTT_S, "rates_mbit": RATES_MBIT, "machine": machine(), "volumes": [], "codecs": {},
            "transform": {}, "node": {}, "progressive": {}}
    for v in vols:
        prepare(v)
    for v in vols:
        log(f"{v['name']}: codecs")
        data["codecs"][v["name"]] = bench_codecs(v)
        vs = next(r for r in data["codecs"][v["name"]] if r["codec"] == "volstream")
        v["store_bytes"] = vs["bytes"]
        log(f"{v['name']}: transform")
        data["transform"][v["name"]] = bench_transform(v, vs["levels"])
        log(f"{v['name']}: node")
        data["node"][v["name"]] = bench_node(v)
        log(f"{v['name']}: progressive")
        data["progressive"][v["name"]] = bench_progressive(v)
    log("end to end")
    e2e = bench_e2e(vols, data["progressive"])
    data["e2e"] = e2e
    # Exact volstream stream bytes into the progressive table.
    for v in vols:
        p = data["progressive"][v["name"]]
        ex = e2e["exact"][v["name"]]
        man = ex["manifest_http_bytes"]
        for r, er in zip(p["rois"], ex["rois"]):
            # The session is one level-0 stream: its header, then frames in plan order.
            hdr = er["lossless"]["header"]
            for stage, key in (("first", None), ("half", "half"), ("lossless", "lossless")):
                s = r["stages"][stage]["volstream"]
                s["bytes"] = man + hdr + s["packet_bytes"] + 8 * s["packets"] + (8 if stage == "lossless" else 0)
                s["manifest_bytes"] = man
                s["stream_header_bytes"] = hdr
            if er["lossless"]["payload"] != r["stages"]["lossless"]["volstream"]["packet_bytes"]:
                raise RuntimeError(f"{v['name']}: the server's plan differs from the library's")
    for v in vols:
        data["volumes"].append({k: v[k] for k in ("name", "source", "also", "dims", "voxel", "bits", "spacing",
                                                  "bytes", "sha256")})
    data["wall_s"] = time.time() - t0
    write_docs(data)
    log(f"done in {data['wall_s'] / 60:.1f} min")


if __name__ == "__main__":
    main()
