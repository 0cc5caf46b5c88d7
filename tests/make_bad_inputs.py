#!/usr/bin/env python3
"""Generates the bad-input corpus in tests/bad-input/ (committed; rerun to
regenerate). Every file must be refused by volstream with a clean one-line
error and exit status 2, fast, without allocating by the header's word."""
import gzip
import struct
from pathlib import Path

OUT = Path(__file__).parent / "bad-input"


def v1(magic, w, h, d, data=b""):
    return magic + struct.pack(">iii", w, h, d) + data


def v2(magic, axes, chunk, data=b""):
    b = magic + struct.pack(">i", len(axes))
    for name, extent in axes:
        b += struct.pack(">i", len(name)) + name + struct.pack(">i", extent)
    for c in chunk:
        b += struct.pack(">i", c)
    return b + data


def nifti(dims=(4, 4, 4), datatype=2, bitpix=8, vox_offset=352.0, ndim=3, magic=b"n+1\0", sizeof=348, data=None):
    h = bytearray(352)
    struct.pack_into("<i", h, 0, sizeof)
    dim = [ndim, *dims] + [1] * (7 - len(dims))
    struct.pack_into("<8h", h, 40, *dim[:8])
    struct.pack_into("<hh", h, 70, datatype, bitpix)
    struct.pack_into("<8f", h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
    struct.pack_into("<f", h, 108, vox_offset)
    h[344:348] = magic
    if data is None:
        data = bytes(64)
    return bytes(h) + data


CASES = {
    "empty.vols": b"",
    "wrong-magic.vols": b"VOLZ\n" + bytes(20),
    "lowercase-magic.vols": b"vols\n" + struct.pack(">iii", 1, 1, 1) + b"\0",
    "no-newline.vols": b"VOLS" + struct.pack(">iii", 1, 1, 1) + b"\0",
    "hash-vols.vols": b"#VOLS\n" + struct.pack(">iii", 1, 1, 1) + b"\0",
    "header-only-part.vols": b"VOLS\n\0\0\0",
    "truncated-data.vols": v1(b"VOLS\n", 4, 4, 4, bytes(63)),
    "truncated-data.volc": v1(b"VOLC\n", 2, 2, 2, bytes(60)),
    "truncated-legacy.volc": v1(b"#VOLC\n", 2, 2, 2, bytes(60)),
    "zero-width.vols": v1(b"VOLS\n", 0, 4, 4),
    "zero-depth.volb": v1(b"VOLB\n", 4, 4, 0),
    "negative-height.vols": v1(b"VOLS\n", 4, -4, 4, bytes(64)),
    "negative-all.volc": v1(b"VOLC\n", -1, -1, -1, bytes(8)),
    "overflow-product.vols": v1(b"VOLS\n", 0x7FFFFFFF, 0x7FFFFFFF, 0x7FFFFFFF, bytes(16)),
    "exceeds-file.volb": v1(b"VOLB\n", 1024, 1024, 1024, bytes(4096)),
    "v2-chunk-zero.vols": v2(b"VOLS\n", [(b"X", 4), (b"Y", 4), (b"Z", 4)], [0, 4, 4], bytes(64)),
    "v2-chunk-negative.vols": v2(b"VOLS\n", [(b"X", 4), (b"Y", 4), (b"Z", 4)], [4, -4, 4], bytes(64)),
    "v2-chunk-beyond.vols": v2(b"VOLS\n", [(b"X", 4), (b"Y", 4), (b"Z", 4)], [4, 4, 8], bytes(128)),
    "v2-bad-axis-name.vols": v2(b"VOLS\n", [(b"X", 4), (b"Q", 4), (b"Z", 4)], [4, 4, 4], bytes(64)),
    "v2-duplicate-axis.vols": v2(b"VOLS\n", [(b"X", 4), (b"X", 4), (b"Z", 4)], [4, 4, 4], bytes(64)),
    "v2-two-axes.vols": v2(b"VOLS\n", [(b"X", 4), (b"Y", 4)], [4, 4], bytes(16)),
    "v2-huge-name.vols": b"VOLS\n" + struct.pack(">ii", 3, 0x7FFFFFFF) + b"X" * 32,
    "v2-truncated.volb": v2(b"VOLB\n", [(b"X", 8), (b"Y", 8), (b"Z", 8)], [4, 4, 4], bytes(1000)),
    "v2-overflow.vols": v2(b"VOLS\n", [(b"X", 0x7FFFFFFF), (b"Y", 0x7FFFFFFF), (b"Z", 0x7FFFFFFF)], [1, 1, 1], bytes(8)),
    "nifti-truncated-header.nii": nifti()[:200],
    "nifti-bad-sizeof.nii": nifti(sizeof=999),
    "nifti-bad-magic.nii": nifti(magic=b"abc\0"),
    "nifti-zero-dim.nii": nifti(dims=(4, 0, 4)),
    "nifti-negative-dim.nii": nifti(dims=(4, -2, 4)),
    "nifti-dim0-nine.nii": nifti(ndim=9),
    "nifti-huge-dims.nii": nifti(dims=(32767, 32767, 32767)),
    "nifti-truncated-data.nii": nifti(dims=(8, 8, 8)),
    "nifti-bad-bitpix.nii": nifti(bitpix=16),
    "nifti-bad-vox-offset.nii": nifti(vox_offset=-5.0),
    "nifti-nan-vox-offset.nii": nifti(vox_offset=float("nan")),
    "nifti-vox-offset-beyond.nii": nifti(vox_offset=1e9),
    "nifti-unknown-datatype.nii": nifti(datatype=77, bitpix=8),
    "nifti-4d.nii": nifti(dims=(4, 4, 4, 3), ndim=4, data=bytes(192)),
    "nifti-huge-dims.nii.gz": gzip.compress(nifti(dims=(32767, 32767, 32767)), mtime=0),
    "nifti-truncated.nii.gz": gzip.compress(nifti(dims=(8, 8, 8)), mtime=0),
    "nifti-corrupt.nii.gz": gzip.compress(nifti(), mtime=0)[:30] + b"\xff" * 40,
    "not-gzip.nii.gz": b"this is not gzip data at all",
    "text.vols": b"hello, this is not a volume\n",
}


def main():
    OUT.mkdir(exist_ok=True)
    for name, data in CASES.items():
        (OUT / name).write_bytes(data)


if __name__ == "__main__":
    main()
