"""volstream: large biomedical volumes as numpy arrays.

Read and write the volume files people have (VOL V1/V2, NIfTI-1/-2, NRRD,
DICOM series, TIFF stacks, folders of numbered images, raw), encode them into
lossless multi-resolution volstream stores (a 3-D integer Haar wavelet and
context-modelled packets, as `volstream encode` makes them), and decode any
level, region, slice or oblique plane of a store from only the packets it
needs, exactly.

Arrays are indexed ``[z, y, x]`` (x fastest in memory, as the files lay their
voxels out); colour volumes have a last axis of 4 components (``rgba8`` as
uint8, ``rgbab64`` as uint16). Spacing and origin are ``(x, y, z)``. Errors are
:class:`VolstreamError` with a one-line message naming the file and what is
wrong. Every call releases the GIL while it reads, decodes or encodes.

>>> import volstream
>>> image = volstream.read("head.nii.gz")
>>> image.array.shape, image.spacing
((93, 64, 64), (3.2, 3.2, 1.5))
>>> store = volstream.encode("head.nii.gz", "head.store")
>>> (store.decode() == image.array).all()
True
>>> coarse = store.decode(level=1)              # half resolution
>>> roi = store.decode(roi=(10, 10, 20, 40, 40, 60))
>>> axial = store.slice("z", 46)
>>> tilted = store.oblique(origin=(0, 0, 46), u=(1, 0, 0.2), v=(0, 1, 0), size=(64, 64))
>>> remote = volstream.fetch("http://127.0.0.1:8080", "head", roi=(16, 16, 20, 48, 48, 60))
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Optional, Sequence, Tuple, Union

import numpy as np

from ._native import Store, VolstreamError, __version__
from ._native import encode as _encode
from ._native import fetch as _fetch
from ._native import read as _read
from ._native import write as _write

__all__ = ["Image", "Store", "VolstreamError", "encode", "fetch", "read", "write", "__version__"]

Vec3 = Tuple[float, float, float]
PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Image:
    """A volume read from a file: its voxels and geometry."""

    #: The voxels, ``[z, y, x]`` (plus components for colour).
    array: np.ndarray
    #: Voxel spacing ``(x, y, z)``, where the file says.
    spacing: Optional[Vec3]
    #: Position of voxel ``(0, 0, 0)``, where the file says.
    origin: Optional[Vec3]
    #: The voxel type's name (``u8``, ``i16``, ``f32``, ``rgba8`` ...).
    voxel: str


def read(path: PathLike) -> Image:
    """Reads a whole volume file of any format volstream reads (the format
    from the extension and content; a DICOM series as its folder)."""
    array, spacing, origin, voxel = _read(os.fspath(path))
    return Image(array, _vec(spacing), _vec(origin), voxel)


def write(
    path: PathLike,
    array: np.ndarray,
    spacing: Optional[Sequence[float]] = None,
    origin: Optional[Sequence[float]] = None,
) -> None:
    """Writes ``array`` (``[z, y, x]``, or ``[z, y, x, 4]`` of uint8 or uint16
    colour) to ``path`` in the format its extension names (``.nii``,
    ``.nii.gz``, ``.nrrd``, ``.nhdr``, ``.vols`` ..., ``.raw``), atomically."""
    _write(os.fspath(path), array, _triple(spacing), _triple(origin))


def encode(
    source: Union[PathLike, np.ndarray],
    store: PathLike,
    *,
    codec: str = "smallest",
    levels: Optional[int] = None,
    brick: int = 32,
    fit_model: bool = True,
    spacing: Optional[Sequence[float]] = None,
    origin: Optional[Sequence[float]] = None,
    zstd_level: int = 19,
) -> Store:
    """Encodes a volume file (a path, read in bounded memory) or an array into
    the store folder ``store`` and returns it opened. ``codec`` is
    ``"smallest"`` (per packet the smaller of codecs 1 and 2), ``"context"``,
    ``"fast"`` (the fast tier: codecs 3 and 1) or ``"zstd"`` (codec 1
    alone); ``levels``, ``brick`` and ``zstd_level`` (1-22: lower encodes
    faster into a larger store) as for ``volstream encode``; ``spacing`` and
    ``origin`` go with an array."""
    if not isinstance(source, np.ndarray):
        source = os.fspath(source)
    return _encode(
        source,
        os.fspath(store),
        codec,
        levels,
        brick,
        fit_model,
        _triple(spacing),
        _triple(origin),
        zstd_level,
    )


def fetch(
    url: str,
    dataset: str,
    *,
    roi: Optional[Sequence[int]] = None,
    level: int = 0,
    context: Optional[int] = None,
    progress: Optional[Callable[[dict], None]] = None,
    token: Optional[str] = None,
) -> Image:
    """Fetches ``dataset`` from the volstream server at ``url`` through its
    progressive stream: the ROI ``(x0, y0, z0, x1, y1, z1)`` (level-0 voxels,
    end exclusive; the whole volume by default) at ``level``, exactly, with
    only the packets it needs (``context``: a coarser whole-volume level sent
    first). ``progress`` is called with a dict (``level``, ``kind``,
    ``bytes``, ``total``, ``seconds``) as each level completes. ``token``
    is the dataset's access token where the server asks for one
    (``volstream serve --tokens``)."""
    box = None if roi is None else tuple(int(v) for v in roi)
    if box is not None and len(box) != 6:
        raise VolstreamError(f"roi: expected (x0, y0, z0, x1, y1, z1), got {len(box)} numbers")
    array, spacing, origin, voxel = _fetch(url, dataset, box, level, context, progress, token)
    return Image(array, _vec(spacing), _vec(origin), voxel)


def _vec(v: Optional[Sequence[float]]) -> Optional[Vec3]:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


def _triple(v: Optional[Sequence[float]]) -> Optional[Vec3]:
    if v is None:
        return None
    if len(v) != 3:
        raise VolstreamError(f"expected three numbers (x, y, z), got {len(v)}")
    return _vec(v)
