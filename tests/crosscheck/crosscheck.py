#!/usr/bin/env python3
"""Cross-checks volstream's readers against the libraries people use.

Every input is converted by `volstream convert` to NIfTI (and to NRRD), and
the output is compared voxel for voxel, and for spacing and orientation,
with what nibabel, pydicom, pynrrd and tifffile read from the *source*:

* every file of the shared data folder (VOLSTREAM_SHARED_DATA, else
  ../shared/data beside the repository);
* inputs this script generates with those libraries: NIfTI-1/-2 of every
  datatype, big-endian, scaled; NRRD attached/detached, gzip, big-endian,
  LPS/RAS; TIFF stacks (grey 8/16-bit, float, RGB, ImageJ spacing); DICOM
  series (uncompressed, RLE Lossless, explicit big endian, signed with
  rescale, JPEG 2000 Lossless and JPEG-LS Lossless when pylibjpeg-openjpeg
  and pyjpegls are installed, enhanced multi-frame).

Usage: crosscheck.py VOLSTREAM_BINARY [WORK_DIR]
Needs numpy, nibabel, pydicom, pynrrd, tifffile (see `make crosscheck`).
Prints one line per check and "crosscheck: N passed, M failed"; exits 1
when anything failed.
"""
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
import pydicom
import tifffile
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import (
    DeflatedExplicitVRLittleEndian,
    ExplicitVRBigEndian,
    ImplicitVRLittleEndian,
    ExplicitVRLittleEndian,
    RLELossless,
    generate_uid,
)

from pydicom.pixels import get_encoder
from pydicom.uid import JPEG2000Lossless, JPEGLSLossless

COMPRESSED = [RLELossless, JPEG2000Lossless, JPEGLSLossless]
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])
results = {"passed": 0, "failed": 0}


def check(name, ok, detail=""):
    if ok:
        results["passed"] += 1
        print(f"ok    {name}")
    else:
        results["failed"] += 1
        print(f"FAIL  {name}: {detail}")


def run(binary, *args):
    p = subprocess.run([binary, *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"volstream {' '.join(map(str, args))}: {p.stderr.strip()}")
    return p.stdout


def info(binary, path):
    return json.loads(run(binary, "info", path, "--json"))


def compare(name, binary, src, want, spacing, affine_ras=None, slope=None, work=None, rgb=False, extra=()):
    """Converts src with volstream (`extra`: more arguments of `convert`,
    such as a raw input's layout) and compares the NIfTI and NRRD outputs
    with `want` (an array indexed [x, y, z] or [x, y, z, c]), spacing and
    affine (RAS, as nibabel gives it)."""
    out = Path(work) / (Path(str(src)).name.replace("#", "_") + ".nii.gz")
    try:
        run(binary, "convert", src, out, *extra)
    except RuntimeError as e:
        check(name, False, str(e))
        return
    img = nib.load(str(out))
    got = np.asanyarray(img.dataobj.get_unscaled()) if hasattr(img.dataobj, "get_unscaled") else np.asanyarray(img.dataobj)
    if rgb:
        got = np.stack([got[f] for f in got.dtype.names], axis=-1) if got.dtype.names else got
    want = np.asarray(want)
    same = got.shape == want.shape and np.array_equal(got, want)
    detail = f"shape {got.shape} vs {want.shape}, dtype {got.dtype} vs {want.dtype}"
    if got.shape == want.shape and not same:
        diff = np.argwhere(got != want)
        detail += f", {len(diff)} voxels differ, first at {tuple(diff[0])}: {got[tuple(diff[0])]} vs {want[tuple(diff[0])]}"
    check(f"{name}: voxels", same, detail)
    check(f"{name}: dtype", got.dtype.kind == want.dtype.kind and got.dtype.itemsize == want.dtype.itemsize,
          f"{got.dtype} vs {want.dtype}")
    if spacing is not None:
        zooms = img.header.get_zooms()[:3]
        check(f"{name}: spacing", np.allclose(zooms, spacing, rtol=1e-5, atol=1e-6), f"{zooms} vs {spacing}")
    if affine_ras is not None:
        check(f"{name}: affine", np.allclose(img.affine[:3], np.asarray(affine_ras)[:3], atol=1e-3),
              f"\n{img.affine}\nvs\n{affine_ras}")
    if slope is not None:
        # nibabel moves scl_slope/scl_inter from the header to the proxy.
        s, i = float(img.dataobj.slope), float(img.dataobj.inter)
        check(f"{name}: scaling", np.isclose(s, slope[0], rtol=1e-6) and np.isclose(i, slope[1], atol=1e-5),
              f"({s}, {i}) vs {slope}")
    # `extract` reads a box through the box-by-box readers (positioned reads
    # for raw, .nii, raw NRRD and uncompressed TIFF): the reference's crop,
    # with the affine moved to the box's first voxel.
    shape = want.shape[:3]
    lo = [n // 4 for n in shape[:2]] + [shape[2] // 2]
    hi = [shape[0], max(lo[1] + 1, (2 * shape[1]) // 3), shape[2]]
    box = Path(work) / (Path(str(src)).name.replace("#", "_") + ".box.nii.gz")
    try:
        run(binary, "extract", src, "--roi", ",".join(str(v) for v in lo + hi), "-o", box, *extra)
        bimg = nib.load(str(box))
        bgot = np.asanyarray(bimg.dataobj.get_unscaled()) if hasattr(bimg.dataobj, "get_unscaled") else np.asanyarray(bimg.dataobj)
        if rgb:
            bgot = np.stack([bgot[f] for f in bgot.dtype.names], axis=-1) if bgot.dtype.names else bgot
        bwant = want[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        check(f"{name}: extract voxels", bgot.shape == bwant.shape and np.array_equal(bgot, bwant),
              f"shape {bgot.shape} vs {bwant.shape}")
        if affine_ras is not None:
            a = np.asarray(affine_ras, dtype=float)
            moved = a[:3, 3] + a[:3, :3] @ np.asarray(lo, dtype=float)
            check(f"{name}: extract affine", np.allclose(bimg.affine[:3, 3], moved, atol=1e-3)
                  and np.allclose(bimg.affine[:3, :3], a[:3, :3], atol=1e-3), f"\n{bimg.affine}\nvs origin {moved}")
    except RuntimeError as e:
        check(f"{name}: extract", False, str(e))
    # The same box as NRRD: its space origin moves the same way (a sheared
    # or oblique source included) and its directions stay.
    if affine_ras is not None:
        nbox = Path(work) / (Path(str(src)).name.replace("#", "_") + ".box.nrrd")
        try:
            run(binary, "extract", src, "--roi", ",".join(str(v) for v in lo + hi), "-o", nbox, *extra)
            ndata, nheader = nrrd.read(str(nbox))
            if rgb and ndata.ndim == 4:
                ndata = np.moveaxis(ndata, 0, -1)
            bwant = want[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
            check(f"{name}: NRRD extract voxels", ndata.shape == bwant.shape and np.array_equal(ndata, bwant),
                  f"shape {ndata.shape} vs {bwant.shape}")
            a = np.asarray(affine_ras, dtype=float)
            moved = a[:3, 3] + a[:3, :3] @ np.asarray(lo, dtype=float)
            got_aff = nrrd_affine_ras(nheader)
            check(f"{name}: NRRD extract origin", got_aff is not None and np.allclose(got_aff[:3, 3], moved, atol=1e-3)
                  and np.allclose(got_aff[:3, :3], a[:3, :3], atol=1e-3), f"\n{got_aff}\nvs origin {moved}")
        except RuntimeError as e:
            check(f"{name}: NRRD extract", False, str(e))
    # The NRRD export carries the same voxels and spacing (pynrrd reads x fastest).
    nout = Path(work) / (Path(str(src)).name.replace("#", "_") + ".nrrd")
    try:
        run(binary, "convert", src, nout, *extra)
        data, header = nrrd.read(str(nout))
        if rgb and data.ndim == 4:
            data = np.moveaxis(data, 0, -1)
        check(f"{name}: NRRD voxels", data.shape == want.shape and np.array_equal(data, want),
              f"shape {data.shape} vs {want.shape}")
        if spacing is not None and "space directions" in header:
            # NRRD's spacing is the length of each space direction: the
            # affine's column lengths (pixdim may differ from those of an
            # sform with shear or scaling).
            want_sp = spacing if affine_ras is None else np.linalg.norm(np.asarray(affine_ras)[:3, :3], axis=0)
            dirs = np.array([d for d in header["space directions"] if not np.any(np.isnan(d))], dtype=float)
            check(f"{name}: NRRD spacing", np.allclose(np.linalg.norm(dirs, axis=1), want_sp, rtol=1e-6),
                  f"{np.linalg.norm(dirs, axis=1)} vs {want_sp}")
        if affine_ras is not None:
            got_aff = nrrd_affine_ras(header)
            check(f"{name}: NRRD orientation", got_aff is not None and np.allclose(got_aff[:3], np.asarray(affine_ras)[:3], atol=1e-3),
                  f"\n{got_aff}\nvs\n{affine_ras}")
    except RuntimeError as e:
        check(f"{name}: NRRD", False, str(e))


# --- sources read by the reference libraries ------------------------------

def nifti_source(path):
    img = nib.load(str(path))
    data = np.asanyarray(img.dataobj.get_unscaled())
    rgb = data.dtype.names is not None
    if rgb:
        data = np.stack([data[f] for f in data.dtype.names], axis=-1)
    while data.ndim > 3 and data.shape[-1] == 1 and not rgb:
        data = data[..., 0]
    s, i = float(img.dataobj.slope), float(img.dataobj.inter)
    slope = (s, i)
    return data, img.header.get_zooms()[:3], img.affine, slope, rgb


def dicom_source(files):
    ds = [pydicom.dcmread(str(f)) for f in files]
    iop = np.array(ds[0].ImageOrientationPatient, dtype=float)
    normal = np.cross(iop[:3], iop[3:])
    ds.sort(key=lambda d: float(np.dot(np.array(d.ImagePositionPatient, dtype=float), normal)))
    # pixel_array: (rows, columns); the volume is [x = column, y = row, z].
    rgb = ds[0].SamplesPerPixel == 3
    if rgb:  # (rows, columns, 3) per image
        vol = np.stack([d.pixel_array for d in ds], axis=2).transpose(1, 0, 2, 3)
    else:
        vol = np.stack([d.pixel_array for d in ds], axis=-1).transpose(1, 0, 2)
    ps = [float(v) for v in ds[0].PixelSpacing]
    p0 = np.array(ds[0].ImagePositionPatient, dtype=float)
    p1 = np.array(ds[-1].ImagePositionPatient, dtype=float)
    step = (p1 - p0) / max(len(ds) - 1, 1)
    dz = np.linalg.norm(step) if len(ds) > 1 else float(getattr(ds[0], "SliceThickness", 1.0))
    lps = np.eye(4)
    lps[:3, 0] = iop[:3] * ps[1]
    lps[:3, 1] = iop[3:] * ps[0]
    lps[:3, 2] = (step / dz if len(ds) > 1 else normal) * dz
    lps[:3, 3] = p0
    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps
    slope = None
    if "RescaleSlope" in ds[0] and (float(ds[0].RescaleSlope), float(ds[0].RescaleIntercept)) != (1.0, 0.0):
        slope = (float(ds[0].RescaleSlope), float(ds[0].RescaleIntercept))
    return vol, [ps[1], ps[0], dz], ras, slope, rgb


def multiframe_source(path):
    d = pydicom.dcmread(str(path))
    arr = d.pixel_array  # (frames, rows, columns)
    pf = d.PerFrameFunctionalGroupsSequence
    iop = np.array(d.SharedFunctionalGroupsSequence[0].PlaneOrientationSequence[0].ImageOrientationPatient, dtype=float)
    normal = np.cross(iop[:3], iop[3:])
    pos = [np.array(f.PlanePositionSequence[0].ImagePositionPatient, dtype=float) for f in pf]
    order = np.argsort([np.dot(p, normal) for p in pos])
    vol = arr[order].transpose(2, 1, 0)
    ps = [float(v) for v in d.SharedFunctionalGroupsSequence[0].PixelMeasuresSequence[0].PixelSpacing]
    dz = float(np.linalg.norm(pos[order[-1]] - pos[order[0]]) / (len(pos) - 1))
    return vol, [ps[1], ps[0], dz]


def nrrd_affine_ras(header):
    """The RAS voxel-to-world affine of a NRRD header (space directions and
    origin), or None without them."""
    if "space directions" not in header or "space" not in header:
        return None
    dirs = np.array([d for d in header["space directions"] if not np.any(np.isnan(d))], dtype=float)
    flip = {"right-anterior-superior": [1, 1, 1], "left-anterior-superior": [-1, 1, 1],
            "left-posterior-superior": [-1, -1, 1]}.get(header["space"])
    if flip is None or dirs.shape != (3, 3):
        return None
    aff = np.eye(4)
    aff[:3, :3] = np.diag(flip) @ dirs.T
    aff[:3, 3] = np.diag(flip) @ np.asarray(header.get("space origin", np.zeros(3)), dtype=float)
    return aff


def nrrd_source(path):
    data, header = nrrd.read(str(path))
    spacing = None
    if "space directions" in header:
        dirs = np.array([d for d in header["space directions"] if not np.any(np.isnan(d))], dtype=float)
        spacing = list(np.linalg.norm(dirs, axis=1))
    elif "spacings" in header:
        spacing = list(header["spacings"])
    rgb = data.ndim == 4
    if rgb:
        data = np.moveaxis(data, 0, -1)
    return data, spacing, nrrd_affine_ras(header), rgb


def tiff_source(path):
    arr = tifffile.imread(str(path))
    rgb = arr.ndim == 4 or (arr.ndim == 3 and arr.shape[-1] in (3, 4) and tifffile.TiffFile(str(path)).pages[0].photometric == 2)
    if arr.ndim == 2:
        arr = arr[None]
    if rgb:
        if arr.ndim == 3:
            arr = arr[None]
        return arr.transpose(2, 1, 0, 3), True
    return arr.transpose(2, 1, 0), False


# --- generated inputs -----------------------------------------------------

def gen_nifti(d):
    rng = np.random.default_rng(5)
    out = []
    aff = np.array([[0, -0.9, 0, 10], [1.1, 0, 0, -20], [0, 0, 2.5, 30], [0, 0, 0, 1]], dtype=float)
    for dt in ["uint8", "int8", "int16", "uint16", "int32", "uint32", "float32", "float64"]:
        info_ = np.iinfo(dt) if dt[0] in "ui" else None
        if info_:
            a = rng.integers(info_.min, info_.max, size=(5, 4, 3), dtype=dt, endpoint=True)
        else:
            a = rng.normal(size=(5, 4, 3)).astype(dt)
        p = d / f"gen_{dt}.nii.gz"
        img = nib.Nifti1Image(a, aff)
        img.header.set_data_dtype(dt)
        img.header.set_xyzt_units("mm")
        nib.save(img, str(p))
        out.append(p)
    a = rng.integers(0, 4000, size=(6, 5, 4), dtype="int16")
    img = nib.Nifti2Image(a, aff)
    p = d / "gen_nifti2.nii"
    nib.save(img, str(p))
    out.append(p)
    img = nib.Nifti1Image(a, aff)
    img.header.set_slope_inter(0.5, -1024)
    p = d / "gen_scaled.nii"
    nib.save(img, str(p))
    out.append(p)
    # big-endian
    img = nib.Nifti1Image(a.astype(">i2"), aff)
    hdr = img.header.as_byteswapped(">")
    img = nib.Nifti1Image(a.astype(">i2"), aff, header=hdr)
    p = d / "gen_bigendian.nii"
    nib.save(img, str(p))
    out.append(p)
    rgb = np.zeros((3, 2, 2), dtype=[("R", "u1"), ("G", "u1"), ("B", "u1")])
    rgb["R"] = rng.integers(0, 255, size=(3, 2, 2))
    rgb["G"] = 7
    rgb["B"] = rng.integers(0, 255, size=(3, 2, 2))
    p = d / "gen_rgb24.nii"
    nib.save(nib.Nifti1Image(rgb, aff), str(p))
    out.append(p)
    rgba = np.zeros((3, 2, 2), dtype=[("R", "u1"), ("G", "u1"), ("B", "u1"), ("A", "u1")])
    for c in "RGBA":
        rgba[c] = rng.integers(0, 255, size=(3, 2, 2))
    p = d / "gen_rgba32.nii.gz"
    nib.save(nib.Nifti1Image(rgba, aff), str(p))
    out.append(p)
    # qform only (sform_code 0): the affine is the qform's
    img = nib.Nifti1Image(a, None)
    img.set_qform(aff, code=1)
    img.set_sform(np.eye(4), code=0)
    p = d / "gen_qform_only.nii"
    nib.save(img, str(p))
    out.append(p)
    # sform (oblique) and qform both set: nibabel (and the NIfTI rule) take the sform
    oblique = np.array([[0.8, -0.3, 0.1, 4], [0.3, 0.8, 0.2, -7], [-0.1, -0.2, 1.9, 12], [0, 0, 0, 1]])
    img = nib.Nifti1Image(a, None)
    img.set_qform(aff, code=1)
    img.set_sform(oblique, code=2)
    p = d / "gen_sform_oblique.nii.gz"
    nib.save(img, str(p))
    out.append(p)
    return out


def gen_nrrd(d):
    rng = np.random.default_rng(7)
    out = []
    a = rng.integers(-3000, 3000, size=(7, 5, 4)).astype("int16")
    lps = {"space": "left-posterior-superior",
           "space directions": np.array([[0.7, 0, 0], [0, 0.7, 0.1], [0, 0, 2.0]]),
           "space origin": np.array([-10.0, 5.0, 3.0])}
    for name, opts in [
        ("gen_gzip.nrrd", {"encoding": "gzip"}),
        ("gen_raw_be.nrrd", {"encoding": "raw", "endian": "big"}),
        ("gen_ascii.nrrd", {"encoding": "ascii"}),
    ]:
        p = d / name
        nrrd.write(str(p), a, header={**lps, **opts})
        out.append(p)
    p = d / "gen_detached.nhdr"
    nrrd.write(str(p), a.astype("float64") / 3, header={"space": "right-anterior-superior",
               "space directions": np.diag([1.5, 1.25, 3.0]), "space origin": np.zeros(3),
               "encoding": "raw"}, detached_header=True)
    out.append(p)
    p = d / "gen_spacings.nrrd"
    nrrd.write(str(p), rng.integers(0, 65535, size=(3, 3, 3)).astype("uint16"),
               header={"spacings": [0.5, 0.5, 1.0], "encoding": "gzip"})
    out.append(p)
    rgb = rng.integers(0, 255, size=(3, 4, 3, 2)).astype("uint8")
    p = d / "gen_rgb.nrrd"
    nrrd.write(str(p), rgb, header={"kinds": ["RGB-color", "domain", "domain", "domain"], "encoding": "raw"})
    out.append(p)
    return out


def gen_tiff(d):
    rng = np.random.default_rng(9)
    out = []
    p = d / "gen_u16.tif"
    tifffile.imwrite(str(p), rng.integers(0, 65535, size=(4, 6, 5), dtype="uint16"), photometric="minisblack")
    out.append(p)
    p = d / "gen_u8_lzw.tif"
    tifffile.imwrite(str(p), rng.integers(0, 255, size=(3, 6, 5), dtype="uint8"), compression="zlib",
                     photometric="minisblack")
    out.append(p)
    p = d / "gen_f32.tif"
    tifffile.imwrite(str(p), rng.normal(size=(2, 3, 4)).astype("float32"), photometric="minisblack")
    out.append(p)
    p = d / "gen_rgb.tif"
    tifffile.imwrite(str(p), rng.integers(0, 255, size=(3, 4, 5, 3), dtype="uint8"), photometric="rgb")
    out.append(p)
    folder = d / "gen_tiff_folder"
    folder.mkdir(exist_ok=True)
    for k in range(1, 12):  # img1 ... img11: natural order, not byte order
        tifffile.imwrite(str(folder / f"img{k}.tif"), np.full((3, 4), k * 20 + np.arange(4), dtype="uint16"),
                         photometric="minisblack")
    out.append(folder)
    p = d / "gen_imagej.tif"
    tifffile.imwrite(str(p), rng.integers(0, 255, size=(5, 4, 3), dtype="uint8"), imagej=True,
                     resolution=(1 / 0.5, 1 / 0.5), metadata={"spacing": 2.0, "unit": "um"})
    out.append(p)
    return out


def dicom_file(path, arr, pos, iop, ps, uid, series, instance, ts=ExplicitVRLittleEndian, signed=False,
               rescale=None, frames=None, bits=16, rgb=False, legacy_frames=None):
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.4"
    meta.MediaStorageSOPInstanceUID = uid
    meta.TransferSyntaxUID = ts
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = uid
    ds.PatientName = "Crosscheck^Generated"
    ds.PatientID = "GEN-0001"
    ds.Modality = "CT" if signed else "MR"
    ds.SeriesInstanceUID = series
    ds.StudyInstanceUID = generate_uid()
    ds.InstanceNumber = instance
    if rgb:
        ds.Rows, ds.Columns = arr.shape[-3], arr.shape[-2]
        ds.SamplesPerPixel = 3
        ds.PhotometricInterpretation = "RGB"
        ds.PlanarConfiguration = 0
    else:
        ds.Rows, ds.Columns = arr.shape[-2], arr.shape[-1]
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = bits
    ds.BitsStored = 8 if bits == 8 else (12 if not signed else 16)
    ds.HighBit = ds.BitsStored - 1
    ds.PixelRepresentation = 1 if signed else 0
    if legacy_frames is not None:
        # legacy multi-frame: no functional groups, frames along the normal
        ds.NumberOfFrames = legacy_frames
        ds.ImagePositionPatient = list(pos)
        ds.ImageOrientationPatient = list(iop)
        ds.PixelSpacing = list(ps)
        ds.SliceThickness = 1.0
        ds.SpacingBetweenSlices = 1.75
    elif frames is None:
        ds.ImagePositionPatient = list(pos)
        ds.ImageOrientationPatient = list(iop)
        ds.PixelSpacing = list(ps)
        ds.SliceThickness = 2.0
    else:
        ds.NumberOfFrames = len(frames)
        shared = Dataset()
        po = Dataset()
        po.ImageOrientationPatient = list(iop)
        pm = Dataset()
        pm.PixelSpacing = list(ps)
        pm.SliceThickness = 2.0
        shared.PlaneOrientationSequence = [po]
        shared.PixelMeasuresSequence = [pm]
        ds.SharedFunctionalGroupsSequence = [shared]
        per = []
        for fpos in frames:
            f = Dataset()
            pp = Dataset()
            pp.ImagePositionPatient = list(fpos)
            f.PlanePositionSequence = [pp]
            per.append(f)
        ds.PerFrameFunctionalGroupsSequence = per
    if rescale:
        ds.RescaleSlope, ds.RescaleIntercept = rescale
    dtype = ("<i1" if signed else "<u1") if bits == 8 else ("<i2" if signed else "<u2")
    ds.PixelData = arr.astype(dtype).tobytes()
    if bits == 8:
        ds["PixelData"].VR = "OB"
    if ts in COMPRESSED:
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.compress(ts)
    elif ts == ExplicitVRBigEndian:
        ds.PixelData = arr.astype(">i2" if signed else ">u2").tobytes()
        ds["PixelData"].VR = "OW"
    ds.save_as(str(path), enforce_file_format=True, little_endian=ts != ExplicitVRBigEndian,
               implicit_vr=ts == ImplicitVRLittleEndian)


def gen_dicom(d):
    rng = np.random.default_rng(11)
    out = []
    iop = [0.0, 1.0, 0.0, 0.0, 0.0, -1.0]  # sagittal
    for name, ts, signed, rescale in [
        ("gen_dicom_explicit", ExplicitVRLittleEndian, False, None),
        ("gen_dicom_rle", RLELossless, False, None),
        ("gen_dicom_bigendian", ExplicitVRBigEndian, False, None),
        ("gen_dicom_ct", ExplicitVRLittleEndian, True, (1.0, -1024.0)),
        ("gen_dicom_j2k", JPEG2000Lossless, False, None),
        ("gen_dicom_jpegls", JPEGLSLossless, False, None),
        ("gen_dicom_implicit", ImplicitVRLittleEndian, False, None),
        ("gen_dicom_deflated", DeflatedExplicitVRLittleEndian, True, (2.0, -10.0)),
    ]:
        if ts in COMPRESSED and not get_encoder(ts).is_available:
            print(f"note: no {ts.name} encoder (pylibjpeg-openjpeg, pyjpegls): {name} skipped")
            continue
        folder = d / name
        folder.mkdir(exist_ok=True)
        series = generate_uid()
        for k in range(5):
            if signed:
                arr = rng.integers(-2000, 3000, size=(40, 50))
            else:
                arr = rng.integers(0, 4095, size=(40, 50))
            # files written in an order that is not the slice order
            z = [3, 0, 4, 1, 2][k]
            dicom_file(folder / f"img{k:03d}.dcm", arr, [12.5 - 1.5 * z, -4.0, 7.0], iop, [0.8, 0.6],
                       generate_uid(), series, k + 1, ts=ts, signed=signed, rescale=rescale)
        out.append(folder)
    # enhanced multi-frame
    p = d / "gen_multiframe.dcm"
    frames = [[0.0, 0.0, 2.0 * k] for k in [2, 0, 1, 3]]
    arr = rng.integers(0, 4095, size=(4, 5, 6))
    dicom_file(p, arr, None, [1, 0, 0, 0, 1, 0], [0.5, 0.4], generate_uid(), generate_uid(), 1,
               frames=frames)
    # 8-bit grey and 8-bit RGB series
    for name, rgb in [("gen_dicom_u8", False), ("gen_dicom_rgb", True)]:
        folder = d / name
        folder.mkdir(exist_ok=True)
        series = generate_uid()
        for k in range(3):
            shape = (6, 7, 3) if rgb else (6, 7)
            arr = rng.integers(0, 255, size=shape)
            dicom_file(folder / f"img{k}.dcm", arr, [1.0, 2.0, 3.0 + 1.25 * [2, 0, 1][k]], [1, 0, 0, 0, 1, 0],
                       [0.7, 0.9], generate_uid(), series, k + 1, bits=8, rgb=rgb)
        out.append(folder)
    legacy = d / "gen_legacy_multiframe.dcm"
    arr = rng.integers(0, 4095, size=(3, 5, 6))
    dicom_file(legacy, arr, [5.0, -3.0, 1.0], [0.0, 1.0, 0.0, 0.0, 0.0, -1.0], [0.5, 0.4], generate_uid(),
               generate_uid(), 1, legacy_frames=3)
    return out, p, legacy


def legacy_multiframe_source(path):
    """A legacy multi-frame file: frame k at ImagePositionPatient + k x
    SpacingBetweenSlices along the normal."""
    d = pydicom.dcmread(str(path))
    arr = d.pixel_array  # (frames, rows, columns)
    iop = np.array(d.ImageOrientationPatient, dtype=float)
    normal = np.cross(iop[:3], iop[3:])
    ps = [float(v) for v in d.PixelSpacing]
    step = float(d.SpacingBetweenSlices)
    lps = np.eye(4)
    lps[:3, 0] = iop[:3] * ps[1]
    lps[:3, 1] = iop[3:] * ps[0]
    lps[:3, 2] = normal * step
    lps[:3, 3] = np.array(d.ImagePositionPatient, dtype=float)
    return arr.transpose(2, 1, 0), [ps[1], ps[0], step], np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps


# --- formats without a reference library: raw, PNG folders, VOL ----------

def png_bytes(arr):
    """A PNG (grey 8/16-bit, RGB 8-bit) written with zlib, independently of
    volstream's reader."""
    import struct
    import zlib

    def chunk(kind, data):
        c = kind + data
        return struct.pack(">I", len(data)) + c + struct.pack(">I", zlib.crc32(c) & 0xFFFFFFFF)

    h, w = arr.shape[:2]
    color = 2 if arr.ndim == 3 else 0
    depth = 16 if arr.dtype.itemsize == 2 else 8
    rows = arr.astype(">u2" if depth == 16 else "u1").reshape(h, -1)
    raw = b"".join(b"\0" + r.tobytes() for r in rows)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def gen_png(d):
    """Folders of numbered PNGs (img1 ... img11: natural order); returns
    (folder, expected [x, y, z(, c)] array, rgb)."""
    rng = np.random.default_rng(13)
    out = []
    for name, dtype, shape in [("gen_png_u8", "uint8", (4, 5)), ("gen_png_u16", "uint16", (3, 4)),
                               ("gen_png_rgb", "uint8", (3, 4, 3))]:
        folder = d / name
        folder.mkdir(exist_ok=True)
        planes = []
        for k in range(1, 12):
            a = rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)
            (folder / f"img{k}.png").write_bytes(png_bytes(a))
            planes.append(a)
        vol = np.stack(planes, axis=2)  # [row, column, z(, c)]
        out.append((folder, vol.swapaxes(0, 1), len(shape) == 3))
    return out


def gen_raw(d):
    """Headerless raw files; returns (file, convert arguments, expected array)."""
    rng = np.random.default_rng(17)
    out = []
    for name, dtype, vtype, endian, offset in [
        ("gen_raw_u8.raw", "u1", "u8", "little", 0),
        ("gen_raw_i16_be.raw", ">i2", "i16", "big", 7),
        ("gen_raw_u16_le.raw", "<u2", "u16", "little", 100),
        ("gen_raw_f32_be.raw", ">f4", "f32", "big", 3),
        ("gen_raw_f64.raw", "<f8", "f64", "little", 0),
        ("gen_raw_i32_be.raw", ">i4", "i32", "big", 1),
    ]:
        dims = (5, 4, 3)
        if dtype[-2] in "fF" or dtype.endswith(("f4", "f8")):
            a = rng.normal(size=dims).astype(dtype)
        else:
            info_ = np.iinfo(np.dtype(dtype))
            a = rng.integers(info_.min, info_.max, size=dims, endpoint=True).astype(dtype)
        p = d / name
        p.write_bytes(bytes(range(offset)) + a.tobytes(order="F"))
        args = ["--dims", ",".join(map(str, dims)), "--type", vtype, "--endian", endian, "--offset", str(offset)]
        out.append((p, args, a.astype(a.dtype.newbyteorder("=")), False))
    rgba = rng.integers(0, 255, size=(3, 2, 4, 4), dtype="uint8")
    p = d / "gen_raw_rgba8.raw"
    p.write_bytes(np.moveaxis(rgba, -1, 0).tobytes(order="F"))
    out.append((p, ["--dims", "3,2,4", "--type", "rgba8"], rgba, True))
    return out


def vol_v1(magic, arr):
    """A VOL V1 file (docs/formats/vol.md): X slowest, Z fastest."""
    import struct
    x, y, z = arr.shape[:3]
    return magic + struct.pack(">iii", x, y, z) + np.ascontiguousarray(arr).tobytes()


def read_vol_v1(path):
    import struct
    b = Path(path).read_bytes()
    magic = b[:5]
    x, y, z = struct.unpack(">iii", b[5:17])
    comps = 4 if magic == b"VOLB\n" else 1
    a = np.frombuffer(b[17:], dtype="u1").reshape((x, y, z, comps) if comps > 1 else (x, y, z))
    return magic, a


def check_vol(binary, gen, work):
    """VOL has no reference library: files written here by the spec are
    read by volstream, and volstream's VOL exports (V1, V2 chunked) are read
    back here (V1) or through NIfTI (V2), all voxel for voxel."""
    rng = np.random.default_rng(19)
    grey = rng.integers(0, 255, size=(6, 5, 4), dtype="uint8")
    rgba = rng.integers(0, 255, size=(4, 3, 5, 4), dtype="uint8")
    p = gen / "gen_v1.vols"
    p.write_bytes(vol_v1(b"VOLS\n", grey))
    compare("gen_v1.vols", binary, p, grey, [1.0, 1.0, 1.0], None, None, work)
    p = gen / "gen_v1.volb"
    p.write_bytes(vol_v1(b"VOLB\n", rgba))
    compare("gen_v1.volb", binary, p, rgba, None, None, None, work, rgb=True)
    # exports: V1 read here, V2 (chunked, edge chunks padded) back through NIfTI
    src = gen / "gen_uint8.nii.gz"
    want = np.asanyarray(nib.load(str(src)).dataobj)
    for out, extra in [("exp_v1.vols", []), ("exp_v2.vols", ["--chunk", "2"])]:
        o = Path(work) / out
        try:
            run(binary, "convert", src, o, *extra)
            if not extra:
                magic, got = read_vol_v1(o)
                check(f"{out}: VOL V1 voxels", magic == b"VOLS\n" and np.array_equal(got, want), f"{magic}")
            back = Path(work) / (out + ".nii")
            run(binary, "convert", o, back)
            got = np.asanyarray(nib.load(str(back)).dataobj)
            check(f"{out}: round trip voxels", np.array_equal(got, want), f"shape {got.shape}")
        except RuntimeError as e:
            check(out, False, str(e))
    p = Path(work) / "exp.volb"
    try:
        run(binary, "convert", gen / "gen_v1.volb", p)
        magic, got = read_vol_v1(p)
        check("exp.volb: VOL V1 voxels", magic == b"VOLB\n" and np.array_equal(got, rgba), f"{magic}")
    except RuntimeError as e:
        check("exp.volb", False, str(e))


def main():
    if len(sys.argv) < 2:
        print(__doc__)
        sys.exit(2)
    binary = sys.argv[1]
    work = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(tempfile.mkdtemp(prefix="volstream-crosscheck-"))
    work.mkdir(parents=True, exist_ok=True)
    repo = Path(__file__).resolve().parents[2]
    shared = Path(os.environ.get("VOLSTREAM_SHARED_DATA", repo.parent / "shared" / "data"))
    sources = []
    if shared.is_dir():
        sources = sorted(shared.iterdir())
    else:
        print(f"note: no shared data at {shared}: only generated inputs are checked")
    gen = work / "generated"
    gen.mkdir(exist_ok=True)
    sources += gen_nifti(gen) + gen_nrrd(gen) + gen_tiff(gen)
    folders, multiframe, legacy = gen_dicom(gen)
    sources += folders
    for src in sources:
        name = src.name
        try:
            if name.endswith((".nii", ".nii.gz")):
                data, zooms, affine, slope, rgb = nifti_source(src)
                compare(name, binary, src, data, zooms, affine, slope, work, rgb=rgb)
            elif name.endswith((".nrrd", ".nhdr")):
                data, spacing, affine, rgb = nrrd_source(src)
                compare(name, binary, src, data, spacing, affine, None, work, rgb=rgb)
            elif name.endswith((".tif", ".tiff")):
                data, rgb = tiff_source(src)
                compare(name, binary, src, data, None, None, None, work, rgb=rgb)
            elif src.is_dir() and any(src.glob("*.tif")):
                files = sorted(src.glob("*.tif"), key=lambda f: int(f.stem[3:]))
                data = np.stack([tifffile.imread(str(f)) for f in files], axis=-1).transpose(1, 0, 2)
                compare(name, binary, src, data, None, None, None, work)
            elif src.is_dir() and src.name == "gen_dicom_jpegls" and os.environ.get("VOLSTREAM_NO_JPEG_LS"):
                # A build without the jpeg-ls feature (CharLS): a clean refusal.
                p = subprocess.run([binary, "info", src], capture_output=True, text=True)
                check(f"{name}: refused cleanly", p.returncode == 2 and "JPEG-LS" in p.stderr
                      and len(p.stderr.strip().splitlines()) == 1, p.stderr)
            elif src.is_dir() and any(src.glob("*.dcm")):
                files = sorted(src.glob("*.dcm"))
                vol, spacing, ras, slope, rgb = dicom_source(files)
                compare(name, binary, src, vol, spacing, ras, slope, work, rgb=rgb)
        except Exception as e:  # a crash of the reference side is a failure too
            check(name, False, f"{type(e).__name__}: {e}")
    vol, spacing = multiframe_source(multiframe)
    compare(multiframe.name, binary, multiframe, vol, spacing, None, None, work)
    vol, spacing, ras = legacy_multiframe_source(legacy)
    compare(legacy.name, binary, legacy, vol, spacing, ras, None, work)
    for folder, want, rgb in gen_png(gen):
        compare(folder.name, binary, folder, want, None, None, None, work, rgb=rgb)
    for path, args, want, rgb in gen_raw(gen):
        compare(path.name, binary, path, want, [1.0, 1.0, 1.0], None, None, work, rgb=rgb, extra=args)
    check_vol(binary, gen, work)
    # ImageJ spacing in mm
    try:
        i = info(binary, gen / "gen_imagej.tif")
        check("gen_imagej.tif: spacing", np.allclose(i["spacing"], [0.0005, 0.0005, 0.002]), str(i["spacing"]))
    except RuntimeError as e:
        check("gen_imagej.tif: spacing", False, str(e))
    print(f"crosscheck: {results['passed']} passed, {results['failed']} failed")
    sys.exit(1 if results["failed"] else 0)


if __name__ == "__main__":
    main()
