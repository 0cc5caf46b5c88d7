//! The native half of the `volstream` Python package (`volstream._native`):
//! volume files and stores as numpy arrays. The Python half
//! (`python/volstream/__init__.py`) documents the API and wraps these
//! functions; `tests/test_volstream.py` tests both.
//!
//! Arrays are indexed `[z, y, x]` (x fastest in memory, as the files and
//! stores lay voxels out), with a last axis of 4 components for colour
//! volumes (`rgba8` as `uint8`, `rgbab64` as `uint16`). Every call that
//! reads, decodes or encodes releases the GIL while it works.

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use std::path::PathBuf;
use volstream_store::{CodecPolicy, EncodeOptions, Interpolation, Plane};
use volstream_volume::{Axis, Box3, Dims, Volume, VoxelType};

create_exception!(
    _native,
    VolstreamError,
    PyException,
    "A volume file, store or request volstream cannot use; the message says which and why."
);

fn error(e: impl std::fmt::Display) -> PyErr {
    VolstreamError::new_err(e.to_string())
}

/// Little-endian components of `data` as numbers of type `T`.
fn components<T, const N: usize>(data: &[u8], from: fn([u8; N]) -> T) -> Vec<T> {
    data.chunks_exact(N)
        .map(|c| from(c.try_into().expect("chunks of N bytes")))
        .collect()
}

/// `data` (voxels of `voxel`, canonical encoding) as a numpy array of
/// `shape` (plus the component axis of colour voxels).
fn to_array<'py>(
    py: Python<'py>,
    data: &[u8],
    voxel: VoxelType,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let mut shape = shape.to_vec();
    if voxel.components() > 1 {
        shape.push(voxel.components());
    }
    fn shaped<'py, T: numpy::Element>(
        py: Python<'py>,
        v: Vec<T>,
        shape: &[usize],
    ) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyArray1::from_vec(py, v).reshape(shape)?.into_any())
    }
    match voxel {
        VoxelType::U8 | VoxelType::Rgba8 => shaped(py, data.to_vec(), &shape),
        VoxelType::I8 => shaped(py, data.iter().map(|&b| b as i8).collect(), &shape),
        VoxelType::U16 | VoxelType::Rgbab64 => {
            shaped(py, components(data, u16::from_le_bytes), &shape)
        }
        VoxelType::I16 => shaped(py, components(data, i16::from_le_bytes), &shape),
        VoxelType::U32 => shaped(py, components(data, u32::from_le_bytes), &shape),
        VoxelType::I32 => shaped(py, components(data, i32::from_le_bytes), &shape),
        VoxelType::F32 => shaped(py, components(data, f32::from_le_bytes), &shape),
        VoxelType::F64 => shaped(py, components(data, f64::from_le_bytes), &shape),
        other => Err(error(format!("{other} voxels have no numpy type here"))),
    }
}

/// A volume as an array `[z, y, x]` (and components).
fn volume_array<'py>(py: Python<'py>, vol: &Volume) -> PyResult<Bound<'py, PyAny>> {
    let d = vol.dims();
    to_array(py, vol.data(), vol.voxel(), &[d.z, d.y, d.x])
}

/// The voxels of a numpy array `[z, y, x]` (or `[z, y, x, 4]` of colour):
/// its voxel type, dimensions and bytes in the canonical encoding.
fn from_array(array: &Bound<'_, PyAny>) -> PyResult<(VoxelType, Dims, Vec<u8>)> {
    fn take<T: numpy::Element + Copy, const N: usize>(
        a: &Bound<'_, PyArrayDyn<T>>,
        to: fn(T) -> [u8; N],
    ) -> Vec<u8> {
        a.readonly()
            .as_array()
            .iter()
            .flat_map(|&v| to(v))
            .collect()
    }
    macro_rules! typed {
        ($($t:ty => $voxel:expr, $colour:expr, $to:expr;)*) => {$(
            if let Ok(a) = array.cast::<PyArrayDyn<$t>>() {
                let shape = a.shape().to_vec();
                let colour: Option<VoxelType> = $colour;
                let voxel = match (shape.len(), colour) {
                    (3, _) => $voxel,
                    (4, Some(c)) if shape[3] == 4 => c,
                    _ => {
                        return Err(error(format!(
                            "an array of shape {shape:?}: expected [z, y, x]{}",
                            if colour.is_some() { " or [z, y, x, 4] (colour)" } else { "" }
                        )))
                    }
                };
                let dims = Dims::new(shape[2], shape[1], shape[0]);
                if !dims.is_valid() {
                    return Err(error(format!("an array of shape {shape:?}: every axis needs a voxel")));
                }
                return Ok((voxel, dims, take(&a, $to)));
            }
        )*};
    }
    typed! {
        u8 => VoxelType::U8, Some(VoxelType::Rgba8), |v: u8| [v];
        i8 => VoxelType::I8, None, |v: i8| [v as u8];
        u16 => VoxelType::U16, Some(VoxelType::Rgbab64), u16::to_le_bytes;
        i16 => VoxelType::I16, None, i16::to_le_bytes;
        u32 => VoxelType::U32, None, u32::to_le_bytes;
        i32 => VoxelType::I32, None, i32::to_le_bytes;
        f32 => VoxelType::F32, None, f32::to_le_bytes;
        f64 => VoxelType::F64, None, f64::to_le_bytes;
    }
    let kind = array
        .getattr("dtype")
        .map(|d| d.to_string())
        .unwrap_or_else(|_| array.get_type().to_string());
    Err(error(format!(
        "cannot take an array of {kind}: expected a numpy array of uint8, int8, uint16, int16, uint32, int32, float32 or float64"
    )))
}

/// A volume from an array and its geometry.
fn volume_of(
    array: &Bound<'_, PyAny>,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
) -> PyResult<Volume> {
    let (voxel, dims, data) = from_array(array)?;
    if let Some(s) = spacing {
        if !s.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(error(format!(
                "spacing {s:?}: expected three positive numbers"
            )));
        }
    }
    if let Some(o) = origin {
        if !o.iter().all(|v| v.is_finite()) {
            return Err(error(format!("origin {o:?}: expected three numbers")));
        }
    }
    Ok(Volume::new(dims, voxel, data)
        .map_err(error)?
        .with_spacing(spacing)
        .with_origin(origin))
}

/// What `read` and `fetch` return: the voxels, spacing, origin and voxel
/// type name.
type ImageTuple<'py> = (
    Bound<'py, PyAny>,
    Option<[f64; 3]>,
    Option<[f64; 3]>,
    &'static str,
);

fn image_tuple<'py>(py: Python<'py>, vol: &Volume) -> PyResult<ImageTuple<'py>> {
    Ok((
        volume_array(py, vol)?,
        vol.spacing(),
        vol.origin(),
        vol.voxel().name(),
    ))
}

/// `read(path)`: the voxels, spacing, origin and voxel type name of a
/// volume file (any format volstream reads).
#[pyfunction]
fn read(py: Python<'_>, path: PathBuf) -> PyResult<ImageTuple<'_>> {
    let vol = py
        .detach(|| volstream_format::read_path(&path))
        .map_err(|e| error(format!("{}: {e}", path.display())))?;
    image_tuple(py, &vol)
}

/// `write(path, array, spacing, origin)`: a volume file in the format the
/// extension names, written atomically.
#[pyfunction]
#[pyo3(signature = (path, array, spacing=None, origin=None))]
fn write(
    py: Python<'_>,
    path: PathBuf,
    array: &Bound<'_, PyAny>,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
) -> PyResult<()> {
    let vol = volume_of(array, spacing, origin)?;
    py.detach(|| volstream_format::write_path(&vol, &path, None))
        .map_err(|e| error(format!("{}: {e}", path.display())))
}

/// `encode(source, store, ...)`: a store made from a volume file (a path)
/// or an array; returns it opened.
#[pyfunction]
#[pyo3(signature = (source, store, codec="smallest", levels=None, brick=32, fit_model=true, spacing=None, origin=None, zstd_level=volstream_codec::DEFAULT_ZSTD_LEVEL))]
#[allow(clippy::too_many_arguments)]
fn encode(
    py: Python<'_>,
    source: &Bound<'_, PyAny>,
    store: PathBuf,
    codec: &str,
    levels: Option<u32>,
    brick: u32,
    fit_model: bool,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    zstd_level: i32,
) -> PyResult<Store> {
    let zstd_levels = volstream_codec::ZSTD_LEVELS;
    if !zstd_levels.contains(&zstd_level) {
        return Err(error(format!(
            "{}: zstd_level {zstd_level}: expected {} to {}",
            store.display(),
            zstd_levels.start(),
            zstd_levels.end()
        )));
    }
    let codec = match codec {
        "smallest" => CodecPolicy::Smallest,
        "context" => CodecPolicy::Context,
        "zstd" => CodecPolicy::Zstd,
        "fast" => CodecPolicy::Fast,
        other => {
            return Err(error(format!(
                "codec {other:?}: expected smallest, context, fast or zstd"
            )))
        }
    };
    let options = EncodeOptions {
        codec,
        levels,
        brick,
        fit_model,
        zstd_level,
        ..EncodeOptions::default()
    };
    let progress = |_: u64, _: u64| {};
    let named = |e: volstream_store::StoreError| error(format!("{}: {e}", store.display()));
    if let Ok(path) = source.extract::<PathBuf>() {
        if spacing.is_some() || origin.is_some() {
            return Err(error(
                "spacing and origin go with an array; a file brings its own",
            ));
        }
        py.detach(|| {
            let src = volstream_format::open_source(&path, None)
                .map_err(|e| error(format!("{}: {e}", path.display())))?;
            volstream_store::encode_to_store(src.as_ref(), &store, &options, &progress)
                .map_err(named)
        })?;
    } else {
        let vol = volume_of(source, spacing, origin)?;
        py.detach(|| volstream_store::encode_to_store(&vol, &store, &options, &progress))
            .map_err(named)?;
    }
    Store::open(py, store)
}

/// `fetch(url, dataset, roi, level, context, progress)`: the ROI of a
/// dataset on a volstream server at `level`, through its progressive
/// stream, exactly; `progress`, where given, is called with a dict for each
/// level as it completes (`level`, `kind`, `bytes`, `total`, `seconds`).
/// Returns the voxels, spacing, origin and voxel type name.
#[pyfunction]
#[pyo3(signature = (url, dataset, roi=None, level=0, context=None, progress=None, token=None))]
#[allow(clippy::too_many_arguments)]
fn fetch<'py>(
    py: Python<'py>,
    url: &str,
    dataset: &str,
    roi: Option<[usize; 6]>,
    level: u32,
    context: Option<u32>,
    progress: Option<Py<PyAny>>,
    token: Option<&str>,
) -> PyResult<ImageTuple<'py>> {
    let req = volstream_client::Request {
        url,
        dataset,
        roi: roi.map(|r| Box3::new([r[0], r[1], r[2]], [r[3], r[4], r[5]])),
        level,
        context,
        token,
    };
    // The first error the callback raises, raised once the fetch is done.
    let mut raised: Option<PyErr> = None;
    let vol = py
        .detach(|| {
            volstream_client::fetch(
                &req,
                |_| {},
                |l| {
                    let Some(cb) = &progress else { return };
                    if raised.is_some() {
                        return;
                    }
                    Python::attach(|py| {
                        let d = pyo3::types::PyDict::new(py);
                        let r = d
                            .set_item("level", l.level)
                            .and_then(|_| d.set_item("kind", l.kind))
                            .and_then(|_| d.set_item("bytes", l.bytes))
                            .and_then(|_| d.set_item("total", l.total))
                            .and_then(|_| d.set_item("seconds", l.seconds))
                            .and_then(|_| cb.call1(py, (d,)).map(|_| ()));
                        if let Err(e) = r {
                            raised = Some(e);
                        }
                    });
                },
            )
        })
        .map_err(error)?;
    if let Some(e) = raised {
        return Err(e);
    }
    image_tuple(py, &vol)
}

/// A volstream store: its manifest, and any level, region, slice or
/// oblique plane of its volume decoded from only the packets it needs.
#[pyclass(frozen, module = "volstream._native")]
struct Store {
    inner: volstream_store::Store,
    path: PathBuf,
}

#[pymethods]
impl Store {
    /// `Store(path)`: opens a store folder (its manifest and index are
    /// checked; packets are read as they are needed).
    #[new]
    fn open(py: Python<'_>, path: PathBuf) -> PyResult<Store> {
        let inner = py
            .detach(|| volstream_store::Store::open(&path))
            .map_err(|e| error(format!("{}: {e}", path.display())))?;
        Ok(Store { inner, path })
    }

    /// Level-0 dimensions `(x, y, z)`.
    #[getter]
    fn dims(&self) -> (usize, usize, usize) {
        let d = self.inner.manifest().dims;
        (d.x, d.y, d.z)
    }

    /// The voxel type's name (`u8`, `i16`, `f32`, `rgba8` ...).
    #[getter]
    fn voxel(&self) -> &'static str {
        self.inner.manifest().voxel.name()
    }

    /// Number of levels below full resolution (level `levels` is the
    /// coarse band).
    #[getter]
    fn levels(&self) -> u32 {
        self.inner.manifest().levels
    }

    /// Voxel spacing `(x, y, z)` where known.
    #[getter]
    fn spacing(&self) -> Option<[f64; 3]> {
        self.inner.manifest().spacing
    }

    /// Position of voxel `(0, 0, 0)` where known.
    #[getter]
    fn origin(&self) -> Option<[f64; 3]> {
        self.inner.manifest().origin
    }

    /// The manifest (docs/codec.md section 6) as a dict, as JSON reads it.
    #[getter]
    fn manifest<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(self.inner.manifest()).map_err(error)?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// `decode(level, roi)`: the volume at `level` (0: the original voxels)
    /// on `roi` (`(x0, y0, z0, x1, y1, z1)` in level-0 voxels, end
    /// exclusive; the whole volume by default), as an array `[z, y, x]`.
    #[pyo3(signature = (level=0, roi=None))]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        level: u32,
        roi: Option<[usize; 6]>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let roi = roi.map(|r| Box3::new([r[0], r[1], r[2]], [r[3], r[4], r[5]]));
        let vol = py
            .detach(|| self.inner.decode(level, roi))
            .map_err(|e| self.failed(e))?;
        volume_array(py, &vol)
    }

    /// `slice(axis, index, level)`: the plane `index` (level-0 voxels)
    /// across `axis` (`"x"`, `"y"` or `"z"`) at `level`, as a 2-D array
    /// (`[y, x]` across z, `[z, x]` across y, `[z, y]` across x).
    #[pyo3(signature = (axis, index, level=0))]
    fn slice<'py>(
        &self,
        py: Python<'py>,
        axis: &str,
        index: usize,
        level: u32,
    ) -> PyResult<Bound<'py, PyAny>> {
        let axis: Axis = axis.parse().map_err(error)?;
        let dims = self.inner.manifest().dims;
        let plane = dims.plane_box(axis, index).ok_or_else(|| {
            error(format!(
                "index {index} is beyond the extent {} along {axis}",
                dims.get(axis)
            ))
        })?;
        let image = py
            .detach(|| {
                let vol = self.inner.decode(level, Some(plane))?;
                Ok::<_, volstream_store::StoreError>(vol.slice(axis, 0))
            })
            .map_err(|e| self.failed(e))?
            .map_err(error)?;
        to_array(py, &image.data, image.voxel, &[image.height, image.width])
    }

    /// `oblique(origin, u, v, size, level, interp)`: the plane whose pixel
    /// `(i, j)` samples level-0 voxel coordinates `origin + i·u + j·v`,
    /// `size = (width, height)`, as a 2-D array `[j, i]`; `interp` is
    /// `"linear"` (trilinear) or `"nearest"`; 0 outside the volume.
    #[pyo3(signature = (origin, u, v, size, level=0, interp="linear"))]
    #[allow(clippy::too_many_arguments)]
    fn oblique<'py>(
        &self,
        py: Python<'py>,
        origin: [f64; 3],
        u: [f64; 3],
        v: [f64; 3],
        size: (usize, usize),
        level: u32,
        interp: &str,
    ) -> PyResult<Bound<'py, PyAny>> {
        let interpolation: Interpolation = interp.parse().map_err(error)?;
        let plane = Plane {
            origin,
            u,
            v,
            width: size.0,
            height: size.1,
        };
        let image = py
            .detach(|| self.inner.oblique(&plane, level, interpolation))
            .map_err(|e| self.failed(e))?;
        to_array(py, &image.data, image.voxel, &[image.height, image.width])
    }

    /// `verify()`: reads every packet and checks its CRC and the index;
    /// raises `VolstreamError` naming the first damaged packet.
    fn verify(&self, py: Python<'_>) -> PyResult<(usize, u64)> {
        let report = py
            .detach(|| self.inner.verify())
            .map_err(|e| self.failed(e))?;
        if let Some(d) = report.first_damaged() {
            return Err(error(format!(
                "{}: packet {} ({}) at offset {} is damaged: {} ({} damaged packets in all)",
                self.path.display(),
                d.index,
                d.key,
                d.offset,
                d.error,
                report.damaged.len()
            )));
        }
        Ok((report.packets, report.bytes))
    }

    fn __repr__(&self) -> String {
        let (x, y, z) = self.dims();
        format!(
            "Store({:?}: {x}x{y}x{z} {}, {} levels)",
            self.path.display().to_string(),
            self.voxel(),
            self.levels()
        )
    }
}

impl Store {
    fn failed(&self, e: volstream_store::StoreError) -> PyErr {
        error(format!("{}: {e}", self.path.display()))
    }
}

/// The native module `volstream._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read, m)?)?;
    m.add_function(wrap_pyfunction!(write, m)?)?;
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add_function(wrap_pyfunction!(fetch, m)?)?;
    m.add_class::<Store>()?;
    m.add("VolstreamError", m.py().get_type::<VolstreamError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
