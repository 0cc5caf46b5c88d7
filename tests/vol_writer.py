#!/usr/bin/env python3
"""An independent VOL writer (V1 and the adopted V2), written from
docs/formats/vol.md alone, used to check volstream's reader.

usage: vol_writer.py OUTDIR

For each case it writes NAME.volX (the VOL file) and NAME.expected.raw: the
same voxels in volstream's canonical layout (x fastest; components
little-endian; VOLC as five u16: R10 G12 B10 alpha16 beta16).
"""
import struct
import sys
from pathlib import Path

CASES = [
    # name, flavor, (w, h, d), chunk (None for V1), axis order for V2
    ("one_vols", "VOLS", (1, 1, 1), None, "XYZ"),
    ("one_volb", "VOLB", (1, 1, 1), None, "XYZ"),
    ("one_volc", "VOLC", (1, 1, 1), None, "XYZ"),
    ("odd_vols", "VOLS", (255, 17, 3), None, "XYZ"),
    ("odd_volb", "VOLB", (255, 17, 3), None, "XYZ"),
    ("odd_volc", "VOLC", (255, 17, 3), None, "XYZ"),
    ("odd_vols_v2", "VOLS", (255, 17, 3), (32, 8, 2), "XYZ"),
    ("odd_volb_v2", "VOLB", (255, 17, 3), (16, 16, 3), "XYZ"),
    ("odd_volc_v2", "VOLC", (255, 17, 3), (7, 5, 1), "XYZ"),
    ("one_vols_v2", "VOLS", (1, 1, 1), (1, 1, 1), "XYZ"),
    ("zyx_vols_v2", "VOLS", (9, 6, 5), (4, 4, 4), "ZYX"),
    ("yzx_volc_v2", "VOLC", (6, 5, 4), (3, 2, 3), "YZX"),
]


def voxel(flavor, x, y, z):
    """Deterministic component values of voxel (x, y, z)."""
    h = (x * 73856093) ^ (y * 19349663) ^ (z * 83492791)
    if flavor == "VOLS":
        return ((h >> 3) & 0xFF,)
    if flavor == "VOLB":
        return tuple((h >> s) & 0xFF for s in (0, 8, 16, 24))
    return ((h >> 1) & 0x3FF, (h >> 5) & 0xFFF, (h >> 11) & 0x3FF, (h >> 7) & 0xFFFF, (h >> 13) & 0xFFFF)


def file_bytes(flavor, comps):
    if flavor == "VOLC":
        r, g, b, a, beta = comps
        return struct.pack(">II", (r << 22) | (g << 10) | b, (a << 16) | beta)
    return bytes(comps)


def canonical_bytes(flavor, comps):
    if flavor == "VOLC":
        return struct.pack("<5H", *comps)
    return bytes(comps)


def write_case(out, name, flavor, dims, chunk, order):
    w, h, d = dims
    ext = flavor.lower()
    body = bytearray(flavor.encode() + b"\n")
    if chunk is None:
        body += struct.pack(">iii", w, h, d)
        for x in range(w):
            for y in range(h):
                for z in range(d):
                    body += file_bytes(flavor, voxel(flavor, x, y, z))
    else:
        extent = {"X": w, "Y": h, "Z": d}
        csize = {"X": chunk[0], "Y": chunk[1], "Z": chunk[2]}
        body += struct.pack(">i", 3)
        for a in order:
            body += struct.pack(">i", 1) + a.encode() + struct.pack(">i", extent[a])
        for a in order:
            body += struct.pack(">i", csize[a])
        grid = {a: -(-extent[a] // csize[a]) for a in "XYZ"}
        a0, a1, a2 = order
        for g0 in range(grid[a0]):
            for g1 in range(grid[a1]):
                for g2 in range(grid[a2]):
                    for l0 in range(csize[a0]):
                        for l1 in range(csize[a1]):
                            for l2 in range(csize[a2]):
                                pos = {a0: g0 * csize[a0] + l0, a1: g1 * csize[a1] + l1, a2: g2 * csize[a2] + l2}
                                x, y, z = pos["X"], pos["Y"], pos["Z"]
                                if x < w and y < h and z < d:
                                    body += file_bytes(flavor, voxel(flavor, x, y, z))
                                else:
                                    body += bytes(8 if flavor == "VOLC" else (4 if flavor == "VOLB" else 1))
    (out / f"{name}.{ext}").write_bytes(bytes(body))
    expected = bytearray()
    for z in range(d):
        for y in range(h):
            for x in range(w):
                expected += canonical_bytes(flavor, voxel(flavor, x, y, z))
    (out / f"{name}.expected.raw").write_bytes(bytes(expected))


def main():
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    for case in CASES:
        write_case(out, *case)


if __name__ == "__main__":
    main()
