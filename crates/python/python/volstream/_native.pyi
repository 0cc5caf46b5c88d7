"""Type stubs of the native module (crates/python/src/lib.rs); the documented
API is volstream/__init__.py."""

from os import PathLike
from typing import Any, Callable, Optional, Sequence, Tuple, Union

import numpy as np

__version__: str

Vec3 = Tuple[float, float, float]
_Path = Union[str, PathLike[str]]

class VolstreamError(Exception): ...

def read(path: _Path) -> Tuple[np.ndarray, Optional[Vec3], Optional[Vec3], str]: ...
def write(
    path: _Path, array: np.ndarray, spacing: Optional[Vec3] = ..., origin: Optional[Vec3] = ...
) -> None: ...
def encode(
    source: Union[_Path, np.ndarray],
    store: _Path,
    codec: str = ...,
    levels: Optional[int] = ...,
    brick: int = ...,
    fit_model: bool = ...,
    spacing: Optional[Vec3] = ...,
    origin: Optional[Vec3] = ...,
    zstd_level: int = ...,
) -> Store: ...
def fetch(
    url: str,
    dataset: str,
    roi: Optional[Sequence[int]] = ...,
    level: int = ...,
    context: Optional[int] = ...,
    progress: Optional[Callable[[dict], Any]] = ...,
    token: Optional[str] = ...,
) -> Tuple[np.ndarray, Optional[Vec3], Optional[Vec3], str]: ...

class Store:
    def __init__(self, path: _Path) -> None: ...
    @property
    def dims(self) -> Tuple[int, int, int]: ...
    @property
    def voxel(self) -> str: ...
    @property
    def levels(self) -> int: ...
    @property
    def spacing(self) -> Optional[Vec3]: ...
    @property
    def origin(self) -> Optional[Vec3]: ...
    @property
    def manifest(self) -> dict: ...
    def decode(self, level: int = ..., roi: Optional[Sequence[int]] = ...) -> np.ndarray: ...
    def slice(self, axis: str, index: int, level: int = ...) -> np.ndarray: ...
    def oblique(
        self,
        origin: Sequence[float],
        u: Sequence[float],
        v: Sequence[float],
        size: Tuple[int, int],
        level: int = ...,
        interp: str = ...,
    ) -> np.ndarray: ...
    def verify(self) -> Tuple[int, int]: ...
