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


def nrrd_file(fields, data=b"", magic=b"NRRD0004"):
    return magic + b"\n" + b"".join(f.encode() + b"\n" for f in fields) + b"\n" + data


NRRD_OK = ["type: uint8", "dimension: 3", "sizes: 4 4 4", "encoding: raw"]


def nifti2(dims=(4, 4, 4), data=b""):
    h = bytearray(544)
    struct.pack_into("<i", h, 0, 540)
    h[4:12] = b"n+2\0\r\n\x1a\n"
    struct.pack_into("<hh", h, 12, 2, 8)
    struct.pack_into("<8q", h, 16, 3, *dims, 1, 1, 1, 1)
    struct.pack_into("<8d", h, 104, 1, 1, 1, 1, 1, 1, 1, 1)
    struct.pack_into("<q", h, 168, 544)
    return bytes(h) + data


def tiff(strip_offset, width=4, height=4, data=b""):
    entries = [(256, 3, 1, width), (257, 3, 1, height), (258, 3, 1, 8), (259, 3, 1, 1),
               (262, 3, 1, 1), (273, 4, 1, strip_offset), (278, 3, 1, height), (279, 4, 1, width * height)]
    b = b"II*\0" + struct.pack("<I", 8) + struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        b += struct.pack("<HHII", tag, typ, count, value)
    return b + struct.pack("<I", 0) + data


def dicom(rows=2, columns=2, pixels=b"\1\2\3\4", pixel_len=None, frames=None, extra=b""):
    def el(g, e, vr, v):
        if len(v) % 2:
            v += b"\0" if vr in (b"UI", b"OB") else b" "
        head = struct.pack("<HH", g, e) + vr
        if vr in (b"OB", b"OW", b"UN", b"SQ", b"UT"):
            return head + b"\0\0" + struct.pack("<I", len(v)) + v
        return head + struct.pack("<H", len(v)) + v
    meta = el(2, 1, b"OB", b"\0\1") + el(2, 2, b"UI", b"1.2.840.10008.5.1.4.1.1.4") + \
        el(2, 3, b"UI", b"2.25.1") + el(2, 0x10, b"UI", b"1.2.840.10008.1.2.1")
    body = el(8, 0x60, b"CS", b"MR") + el(0x20, 0x0E, b"UI", b"2.25.2")
    if frames is not None:
        body += el(0x28, 0x08, b"IS", str(frames).encode())
    body += el(0x28, 2, b"US", struct.pack("<H", 1)) + el(0x28, 4, b"CS", b"MONOCHROME2")
    body += el(0x28, 0x10, b"US", struct.pack("<H", rows)) + el(0x28, 0x11, b"US", struct.pack("<H", columns))
    body += el(0x28, 0x100, b"US", struct.pack("<H", 8)) + el(0x28, 0x101, b"US", struct.pack("<H", 8))
    body += el(0x28, 0x103, b"US", struct.pack("<H", 0)) + extra
    px = el(0x7FE0, 0x10, b"OB", pixels)
    if pixel_len is not None:
        px = px[:8] + struct.pack("<I", pixel_len) + px[12:]
    return bytes(128) + b"DICM" + el(2, 0, b"UL", struct.pack("<I", len(meta))) + meta + body + px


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
    "nifti2-truncated-header.nii": nifti2()[:300],
    "nifti2-huge-dims.nii": nifti2(dims=(1 << 40, 1 << 20, 1 << 2), data=bytes(64)),
    "nifti2-overflow-dims.nii": nifti2(dims=(1 << 62, 1 << 62, 4), data=bytes(64)),
    "nifti2-truncated-data.nii": nifti2(data=bytes(10)),
    "nrrd-bad-magic.nrrd": nrrd_file(NRRD_OK, bytes(64), magic=b"NRRD9999"),
    "nrrd-truncated.nrrd": nrrd_file(NRRD_OK, bytes(63)),
    "nrrd-huge-sizes.nrrd": nrrd_file(["type: uint16", "dimension: 3", "sizes: 100000 100000 100000",
                                       "endian: little", "encoding: gzip"], gzip.compress(bytes(64), mtime=0)),
    "nrrd-overflow-sizes.nrrd": nrrd_file(["type: uint8", "dimension: 3",
                                           "sizes: 18446744073709551615 18446744073709551615 9", "encoding: raw"]),
    "nrrd-missing-type.nrrd": nrrd_file(NRRD_OK[1:], bytes(64)),
    "nrrd-missing-endian.nrrd": nrrd_file(["type: short", "dimension: 3", "sizes: 2 2 2", "encoding: raw"], bytes(16)),
    "nrrd-bzip2.nrrd": nrrd_file(NRRD_OK[:3] + ["encoding: bzip2"], bytes(64)),
    "nrrd-negative-size.nrrd": nrrd_file(["type: uint8", "dimension: 3", "sizes: 4 -4 4", "encoding: raw"], bytes(64)),
    "nrrd-time-series.nrrd": nrrd_file(["type: uint8", "dimension: 4", "sizes: 2 2 2 2", "encoding: raw",
                                        "kinds: domain domain domain time"], bytes(16)),
    "nrrd-corrupt-gzip.nrrd": nrrd_file(NRRD_OK[:3] + ["encoding: gzip"], b"\x1f\x8b\x08\0garbage" * 4),
    "nrrd-dotdot.nhdr": nrrd_file(NRRD_OK + ["data file: ../bad-input/truncated-data.vols"])[:-1],
    "nrrd-absolute.nhdr": nrrd_file(NRRD_OK + ["data file: /etc/hostname"])[:-1],
    "nrrd-missing-data-file.nhdr": nrrd_file(NRRD_OK + ["data file: no-such-file.raw"])[:-1],
    "nrrd-bad-direction.nrrd": nrrd_file(NRRD_OK + ["space: RAS", "space directions: (1,0,0) (0,0,0) (0,0,1)"], bytes(64)),
    "tiff-strip-beyond.tif": tiff(1 << 20),
    "tiff-truncated-strip.tif": tiff(8 + 2 + 8 * 12 + 4, data=bytes(5)),
    "tiff-bad-ifd.tif": b"II*\0" + struct.pack("<I", 1 << 30) + bytes(16),
    "tiff-huge-image.tif": tiff(8 + 2 + 8 * 12 + 4, width=60000, height=60000, data=bytes(64)),
    "dicom-truncated.dcm": dicom()[:-3],
    "dicom-lying-length.dcm": dicom(pixel_len=0x7FFFFFF0),
    "dicom-pixels-short.dcm": dicom(rows=512, columns=512),
    "dicom-frames-beyond.dcm": dicom(frames=2000000000),
    "dicom-no-pixels.dcm": dicom()[:-12],
    "dicom-bad-meta.dcm": bytes(128) + b"DICM" + b"\x02\x00\x10\x00UI\xff\x7f1.2",
}


def main():
    OUT.mkdir(exist_ok=True)
    for name, data in CASES.items():
        (OUT / name).write_bytes(data)


if __name__ == "__main__":
    main()
