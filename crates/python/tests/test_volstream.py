"""Tests of the volstream Python package: the installed wheel, real files and
stores in a temporary folder."""

import gzip
import json
import math
import os
import shutil
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import volstream

ROOT = Path(__file__).resolve().parents[3]
HEAD = ROOT / "data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz"
CHEST = ROOT / "data/samples/ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz"

DTYPES = [np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.float32, np.float64]


def nifti_voxels(path):
    """The voxels of a little-endian NIfTI-1 file, read plainly here: the
    header's dims, datatype and vox_offset, then x fastest."""
    raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    dim = struct.unpack_from("<8h", raw, 40)
    datatype = struct.unpack_from("<h", raw, 70)[0]
    pixdim = struct.unpack_from("<8f", raw, 76)
    offset = int(struct.unpack_from("<f", raw, 108)[0])
    dtype = {2: np.uint8, 4: np.int16, 8: np.int32, 16: np.float32, 256: np.int8, 512: np.uint16}[datatype]
    nx, ny, nz = dim[1], dim[2], dim[3]
    data = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"), count=nx * ny * nz, offset=offset)
    return data.reshape(nz, ny, nx), pixdim[1:4]


def ramp(shape, dtype):
    z, y, x = np.indices(shape)
    v = x * 7 + y * 3 + z * 11 + (x * y) % 5
    if np.issubdtype(dtype, np.signedinteger):
        v = v - 40
    return v.astype(dtype)


def test_read_gives_the_files_voxels_and_geometry():
    want, pixdim = nifti_voxels(HEAD)
    image = volstream.read(HEAD)
    assert image.array.shape == (93, 64, 64)
    assert image.array.dtype == np.int16
    assert image.voxel == "i16"
    np.testing.assert_array_equal(image.array, want)
    assert image.spacing == pytest.approx(tuple(pixdim))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("ext", [".nii", ".nii.gz", ".nrrd", ".raw"])
def test_write_then_read_is_exact(tmp_path, dtype, ext):
    a = ramp((5, 6, 7), dtype)
    path = tmp_path / f"v{ext}"
    volstream.write(path, a, spacing=(0.5, 0.75, 2.0), origin=(1.0, -2.0, 3.0))
    if ext == ".raw":
        # A raw file is the voxels alone, x fastest, little-endian.
        np.testing.assert_array_equal(np.frombuffer(path.read_bytes(), dtype=np.dtype(dtype).newbyteorder("<")), a.ravel())
        return
    image = volstream.read(path)
    np.testing.assert_array_equal(image.array, a)
    assert image.array.dtype == a.dtype
    assert image.spacing == pytest.approx((0.5, 0.75, 2.0))
    assert image.origin is not None


def test_colour_arrays_round_trip(tmp_path):
    a = np.random.default_rng(3).integers(0, 256, size=(4, 5, 6, 4), dtype=np.uint8)
    a[..., 3] = 255
    volstream.write(tmp_path / "c.nii", a)
    np.testing.assert_array_equal(volstream.read(tmp_path / "c.nii").array, a)
    store = volstream.encode(a, tmp_path / "c.store")
    assert store.voxel == "rgba8"
    np.testing.assert_array_equal(store.decode(), a)


def test_encode_a_file_and_decode_it_exactly(tmp_path):
    want, _ = nifti_voxels(CHEST)
    store = volstream.encode(CHEST, tmp_path / "chest.store")
    assert store.dims == (256, 256, 133)
    assert store.voxel == "u8"
    assert store.levels == 2
    assert store.spacing == pytest.approx((1.40625, 1.40625, 2.5))
    np.testing.assert_array_equal(store.decode(), want)
    # Reopened from its folder, and verified packet by packet.
    again = volstream.Store(tmp_path / "chest.store")
    packets, size = again.verify()
    m = again.manifest
    assert packets == len(m["packet_lengths"]) and size == m["compressed_bytes"]
    assert m["dims"] == {"x": 256, "y": 256, "z": 133}
    assert "Store(" in repr(again)


@pytest.mark.parametrize("dtype", [d for d in DTYPES if np.issubdtype(d, np.integer)])
def test_arrays_of_every_type_encode_losslessly(tmp_path, dtype):
    a = ramp((19, 23, 29), dtype)
    store = volstream.encode(a, tmp_path / "s.store", levels=2, brick=8, spacing=(1, 2, 3))
    out = store.decode()
    assert out.dtype == a.dtype
    np.testing.assert_array_equal(out, a)
    assert store.spacing == pytest.approx((1, 2, 3))


@pytest.mark.parametrize("codec", ["smallest", "context", "zstd", "fast"])
def test_every_codec_is_lossless(tmp_path, codec):
    a = ramp((17, 33, 40), np.uint16)
    store = volstream.encode(a, tmp_path / "s.store", codec=codec)
    np.testing.assert_array_equal(store.decode(), a)
    want = {"zstd": 1, "context": 2, "smallest": None, "fast": None}[codec]
    if want is not None:
        assert store.manifest["codec"] == want


def test_the_fast_tier_bit_packs_noisy_detail(tmp_path):
    a = np.random.default_rng(7).integers(-2048, 2048, size=(17, 30, 41), dtype=np.int16)
    store = volstream.encode(a, tmp_path / "s.store", codec="fast", levels=2, brick=8)
    np.testing.assert_array_equal(store.decode(), a)
    assert (store.manifest["codec"], store.manifest["codec_name"]) == (3, "bitpack-g8")


def test_a_lower_zstd_level_is_lossless_and_larger(tmp_path):
    a = ramp((37, 30, 45), np.int16) + np.random.default_rng(3).integers(0, 4, size=(37, 30, 45), dtype=np.int16)
    sizes = []
    for level in (1, 19):
        store = volstream.encode(a, tmp_path / f"l{level}.store", codec="fast", levels=2, brick=8, zstd_level=level)
        np.testing.assert_array_equal(store.decode(), a)
        sizes.append(store.manifest["compressed_bytes"])
    assert sizes[0] > sizes[1], sizes
    for bad in (0, 23):
        with pytest.raises(volstream.VolstreamError, match="zstd_level"):
            volstream.encode(a, tmp_path / "bad.store", zstd_level=bad)
    assert not (tmp_path / "bad.store").exists()


def test_levels_regions_and_slices(tmp_path):
    a = ramp((37, 30, 45), np.int16)
    store = volstream.encode(a, tmp_path / "s.store", levels=2, brick=8)
    # A region is the crop of the whole, at every level.
    np.testing.assert_array_equal(store.decode(roi=(3, 4, 5, 40, 21, 30)), a[5:30, 4:21, 3:40])
    for level in (1, 2):
        whole = store.decode(level=level)
        assert whole.shape == tuple(math.ceil(n / 2**level) for n in a.shape)
        part = store.decode(level=level, roi=(8, 8, 8, 32, 24, 36))
        s = 2**level
        np.testing.assert_array_equal(part, whole[8 // s : -(-36 // s), 8 // s : -(-24 // s), 8 // s : -(-32 // s)])
    # Slices across each axis are planes of the volume.
    np.testing.assert_array_equal(store.slice("z", 20), a[20])
    np.testing.assert_array_equal(store.slice("y", 7), a[:, 7, :])
    np.testing.assert_array_equal(store.slice("x", 44), a[:, :, 44])
    np.testing.assert_array_equal(store.slice("z", 20, level=1), store.decode(level=1)[10])


def test_oblique_planes(tmp_path):
    a = ramp((40, 30, 50), np.uint16)
    store = volstream.encode(a, tmp_path / "s.store", levels=2, brick=8)
    # An axis-aligned plane with unit steps is the slice.
    np.testing.assert_array_equal(store.oblique((0, 0, 12), (1, 0, 0), (0, 1, 0), (50, 30)), a[12])
    np.testing.assert_array_equal(store.oblique((0, 0, 12), (1, 0, 0), (0, 1, 0), (50, 30), interp="nearest"), a[12])
    # Halfway between two planes, the linear sample is their mean (rounded
    # half away from zero); outside the volume, 0.
    mid = store.oblique((0, 0, 12.5), (1, 0, 0), (0, 1, 0), (50, 30))
    np.testing.assert_array_equal(mid, np.floor((a[12].astype(float) + a[13]) / 2 + 0.5).astype(np.uint16))
    out = store.oblique((-10, -10, 12), (1, 0, 0), (0, 1, 0), (5, 5))
    assert out.shape == (5, 5) and not out.any()
    # A tilted plane: nearest samples are voxels of the volume.
    t = store.oblique((2, 3, 4), (0.9, 0.1, 0.3), (-0.1, 0.8, 0.5), (40, 30), interp="nearest")
    for j in range(0, 30, 7):
        for i in range(0, 40, 9):
            p = np.array([2, 3, 4]) + i * np.array([0.9, 0.1, 0.3]) + j * np.array([-0.1, 0.8, 0.5])
            top = np.array([49, 29, 39])
            if (p < -0.5).any() or (p > top + 0.5).any():
                assert t[j, i] == 0
                continue
            x, y, z = np.floor(np.clip(p, 0, top) + 0.5).astype(int)
            assert t[j, i] == a[z, y, x]


def test_errors_name_the_file_and_the_problem(tmp_path):
    with pytest.raises(volstream.VolstreamError, match="nope.nii"):
        volstream.read(tmp_path / "nope.nii")
    bad = tmp_path / "bad.vols"
    bad.write_bytes(b"VOLS\n\0\0\0\x09")
    with pytest.raises(volstream.VolstreamError, match="bad.vols"):
        volstream.read(bad)
    with pytest.raises(volstream.VolstreamError, match="shape"):
        volstream.encode(np.zeros((3, 4), np.uint8), tmp_path / "x.store")
    with pytest.raises(volstream.VolstreamError, match="float16|cannot take"):
        volstream.write(tmp_path / "h.nii", np.zeros((2, 2, 2), np.float16))
    with pytest.raises(volstream.VolstreamError, match="codec"):
        volstream.encode(np.zeros((4, 4, 4), np.uint8), tmp_path / "x.store", codec="lzw")
    with pytest.raises(volstream.VolstreamError, match="integer types only"):
        volstream.encode(np.zeros((4, 4, 4), np.float32), tmp_path / "f.store")
    assert not (tmp_path / "f.store").exists(), "a failed encode leaves nothing behind"
    store = volstream.encode(np.zeros((8, 8, 8), np.uint8), tmp_path / "z.store")
    with pytest.raises(volstream.VolstreamError, match="level"):
        store.decode(level=9)
    with pytest.raises(volstream.VolstreamError, match="beyond"):
        store.slice("z", 8)
    with pytest.raises(volstream.VolstreamError, match="axis"):
        store.slice("w", 0)
    with pytest.raises(volstream.VolstreamError, match="interpolation"):
        store.oblique((0, 0, 0), (1, 0, 0), (0, 1, 0), (2, 2), interp="cubic")
    with pytest.raises(volstream.VolstreamError, match="pixels"):
        store.oblique((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 2))
    with pytest.raises(volstream.VolstreamError, match="spacing"):
        volstream.encode(np.zeros((4, 4, 4), np.uint8), tmp_path / "y.store", spacing=(1, 0, 1))
    with pytest.raises(volstream.VolstreamError, match="manifest|No such file"):
        volstream.Store(tmp_path / "missing.store")


def test_damage_is_found_and_named(tmp_path):
    store = volstream.encode(ramp((20, 20, 20), np.uint8), tmp_path / "s.store", brick=8)
    packets = tmp_path / "s.store" / "packets.bin"
    b = bytearray(packets.read_bytes())
    b[len(b) // 2] ^= 0xFF
    packets.write_bytes(bytes(b))
    with pytest.raises(volstream.VolstreamError, match="damaged"):
        volstream.Store(tmp_path / "s.store").verify()
    with pytest.raises(volstream.VolstreamError, match="s.store"):
        store.decode()


def test_manifest_is_the_stores_json(tmp_path):
    store = volstream.encode(ramp((9, 10, 11), np.uint8), tmp_path / "s.store")
    on_disk = json.loads((tmp_path / "s.store" / "manifest.json").read_text())
    m = store.manifest
    for key in ("dims", "voxel", "levels", "brick", "codec", "compressed_bytes", "packet_lengths"):
        assert m[key] == on_disk[key], key


TOKEN = "py-test-token-0123456789"


def serve(tmp_path, *extra, token=None):
    """Starts `volstream serve` (VOLSTREAM_BIN, else the release build) on a
    repository holding the bundled head CT, on an ephemeral loopback port,
    and waits until the dataset is ready; the process and its URL."""
    binary = os.environ.get("VOLSTREAM_BIN", str(ROOT / "target/release/volstream"))
    repo = tmp_path / "repo"
    repo.mkdir()
    shutil.copy(HEAD, repo / "head.nii.gz")
    proc = subprocess.Popen(
        [binary, "serve", str(repo), "--addr", "127.0.0.1:0", "--cache", str(tmp_path / "cache"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    url = proc.stdout.readline().strip().rsplit(" ", 1)[-1].rstrip("/")
    assert url.startswith("http://127.0.0.1:"), url
    for _ in range(600):
        try:
            volstream.fetch(url, "head", roi=(0, 0, 0, 1, 1, 1), token=token)
            break
        except volstream.VolstreamError as e:
            assert "503" in str(e), e
            time.sleep(0.1)
    return proc, url


@pytest.fixture
def server(tmp_path):
    proc, url = serve(tmp_path)
    try:
        yield url
    finally:
        proc.kill()
        proc.wait()


def test_fetch_with_an_access_token(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text(f"{TOKEN} head\n")
    proc, url = serve(tmp_path, "--tokens", str(tokens), token=TOKEN)
    try:
        with pytest.raises(volstream.VolstreamError, match="404"):
            volstream.fetch(url, "head")
        with pytest.raises(volstream.VolstreamError, match="404"):
            volstream.fetch(url, "head", token=TOKEN + "x")
        got = volstream.fetch(url, "head", roi=(3, 5, 7, 40, 33, 90), token=TOKEN)
        np.testing.assert_array_equal(got.array, volstream.read(HEAD).array[7:90, 5:33, 3:40])
    finally:
        proc.kill()
        proc.wait()


def test_fetch_from_a_server_is_exact(server):
    want = volstream.read(HEAD).array
    levels = []
    got = volstream.fetch(server, "head", roi=(3, 5, 7, 40, 33, 90), progress=levels.append)
    np.testing.assert_array_equal(got.array, want[7:90, 5:33, 3:40])
    assert got.voxel == "i16"
    assert got.spacing == pytest.approx((3.2, 3.2, 1.5))
    assert [l["kind"] for l in levels][0] == "coarse" and levels[-1]["level"] == 1
    assert levels[-1]["total"] > 0 and all(l["bytes"] > 0 for l in levels)
    whole = volstream.fetch(server, "head")
    np.testing.assert_array_equal(whole.array, want)
    half = volstream.fetch(server, "head", level=1)
    assert half.array.shape == (47, 32, 32)
    with_context = volstream.fetch(server, "head", roi=(16, 16, 20, 48, 48, 60), context=1)
    np.testing.assert_array_equal(with_context.array, want[20:60, 16:48, 16:48])


def test_fetch_errors_name_the_request(server):
    with pytest.raises(volstream.VolstreamError, match="404.*nope"):
        volstream.fetch(server, "nope")
    with pytest.raises(volstream.VolstreamError, match="roi"):
        volstream.fetch(server, "head", roi=(0, 0, 0, 65, 1, 1))
    with pytest.raises(volstream.VolstreamError, match="level"):
        volstream.fetch(server, "head", level=9)

    def fails(_):
        raise KeyError("from the callback")

    with pytest.raises(KeyError, match="from the callback"):
        volstream.fetch(server, "head", progress=fails)
    with pytest.raises(volstream.VolstreamError, match="127.0.0.1:9"):
        volstream.fetch("http://127.0.0.1:9", "head")
