//! DICOM series: a folder (or a list of files) of one series becomes one
//! volume, with dicom-rs (`dicom-object`, `dicom-pixeldata`) doing the
//! parsing and the decompression.
//!
//! * Images are grouped by SeriesInstanceUID; each series is named by an
//!   **opaque id** (`s` and 12 hex digits of a SHA-256 of the UID, never the
//!   UID itself) and by its index (1-based, in the natural order of the
//!   series' first file name). [`list_series`] lists a folder; a path
//!   `FOLDER#N` or `FOLDER#ID` picks one series ([`split_selector`]). A
//!   folder with several series and no selector is refused with the list.
//! * Slices are sorted by ImagePositionPatient along the slice normal
//!   (ImageOrientationPatient row × column). Rows, columns, pixel format,
//!   pixel spacing and orientation must agree; duplicated positions, gaps
//!   (missing slices) and uneven steps are errors that name the two files
//!   around the problem. The z spacing is the step between slice origins,
//!   the z direction the line through them (so a CT gantry tilt gives
//!   non-orthogonal directions rather than a wrong volume).
//! * Multi-frame files: per-frame positions from the enhanced functional
//!   groups (PerFrame/Shared: PlanePosition, PlaneOrientation,
//!   PixelMeasures, PixelValueTransformation); a legacy multi-frame file
//!   stacks its frames along the normal by SpacingBetweenSlices (else
//!   SliceThickness).
//! * Values are the stored values (masked to BitsStored, sign-extended for
//!   PixelRepresentation 1). RescaleSlope/RescaleIntercept common to all
//!   slices become the volume's [`Scaling`] metadata; when they differ per
//!   slice, they are applied: exactly into `i32` when every slope and
//!   intercept is an integer and the values fit, else into `f64`.
//! * De-identification: only geometry and pixel attributes are read out of
//!   a file (the list is in `docs/formats/dicom.md`); names, IDs, dates,
//!   institutions, accession numbers and UIDs never leave this module.
//!
//! Before dicom-object sees a file, [`walk`] checks its element stream:
//! every length must fit its container, so no buffer is sized by a header
//! field beyond the bytes present; [`codestream`] checks the JPEG, JPEG-LS
//! and JPEG 2000 image headers inside compressed pixel data against the
//! DICOM header before a decoder allocates by them.

mod codestream;
mod walk;

use crate::error::{invalid, FormatError, Result};
use crate::util::{check_limit, natural_cmp};
use dicom_core::Tag;
use dicom_dictionary_std::tags;
use dicom_encoding::transfer_syntax::TransferSyntaxIndex;
use dicom_object::file::ReadPreamble;
use dicom_object::{InMemDicomObject, OpenFileOptions};
use dicom_pixeldata::PixelDecoder;
use dicom_transfer_syntax_registry::TransferSyntaxRegistry;
use sha2::Digest;
use std::io::Read;
use std::path::{Path, PathBuf};
use volstream_volume::vec3::{cross, dot, length};
use volstream_volume::{Dims, Metadata, Orientation, Scaling, Space, Volume, VoxelType};

/// Bytes of a file read for its header before falling back to all of it.
const HEADER_PREFIX: u64 = 256 << 10;
/// Largest decoded size of compressed pixel data, per byte of it.
const MAX_RATIO: u64 = 4096;
/// Decoded bytes always allowed for compressed pixel data.
const RATIO_SLACK: u64 = 16 << 20;

/// Sample layout of an image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelFormat {
    /// SamplesPerPixel (1 or 3).
    pub samples: u16,
    /// BitsAllocated (8, 16 or 32).
    pub bits_allocated: u16,
    /// BitsStored.
    pub bits_stored: u16,
    /// PixelRepresentation 1.
    pub signed: bool,
}

impl PixelFormat {
    /// The voxel type of the stored samples.
    ///
    /// # Errors
    /// [`FormatError::Unsupported`] for layouts volstream does not hold.
    pub fn voxel(&self) -> Result<VoxelType> {
        Ok(match (self.samples, self.bits_allocated, self.signed) {
            (1, 8, false) => VoxelType::U8,
            (1, 8, true) => VoxelType::I8,
            (1, 16, false) => VoxelType::U16,
            (1, 16, true) => VoxelType::I16,
            (1, 32, false) => VoxelType::U32,
            (1, 32, true) => VoxelType::I32,
            (3, 8, false) => VoxelType::Rgba8,
            (s, b, _) => {
                return Err(FormatError::Unsupported(format!(
                    "DICOM images of {s} samples of {b} bits allocated are not read: supported are 1 sample of 8, 16 or 32 bits, and 3 samples of 8 bits"
                )))
            }
        })
    }

    fn sample_bytes(&self) -> usize {
        usize::from(self.bits_allocated / 8)
    }
}

/// The geometry and pixel facts of one image (one frame of a file): all
/// that volstream keeps of a DICOM file.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// The file name (and frame), for messages.
    pub label: String,
    /// Index of the file in the series.
    pub file: usize,
    /// Frame within the file (0-based).
    pub frame: u32,
    /// Rows (y extent).
    pub rows: u16,
    /// Columns (x extent).
    pub columns: u16,
    /// Sample layout.
    pub format: PixelFormat,
    /// PixelSpacing: between rows, between columns (mm).
    pub pixel_spacing: Option<[f64; 2]>,
    /// ImageOrientationPatient: row direction, then column direction (LPS).
    pub orientation: Option<[f64; 6]>,
    /// ImagePositionPatient of the first voxel (LPS, mm).
    pub position: Option<[f64; 3]>,
    /// RescaleSlope, RescaleIntercept.
    pub rescale: Option<(f64, f64)>,
    /// InstanceNumber.
    pub instance: Option<i64>,
    /// SpacingBetweenSlices, else SliceThickness.
    pub slice_step: Option<f64>,
}

/// How a series' images stack into a volume (the result of [`assemble`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Stack {
    /// Indices of the images, z ascending.
    pub order: Vec<usize>,
    /// Dimensions.
    pub dims: Dims,
    /// The stored sample type.
    pub stored: VoxelType,
    /// The voxel type of the volume (differs from `stored` when a per-slice
    /// rescale is applied).
    pub voxel: VoxelType,
    /// Spacing x (between columns), y (between rows), z (between slices).
    pub spacing: [f64; 3],
    /// Position of the first voxel (LPS), when the images give it.
    pub origin: Option<[f64; 3]>,
    /// Axis directions (LPS).
    pub orientation: Orientation,
    /// The common rescale, when not the identity.
    pub scaling: Option<Scaling>,
    /// True when per-slice rescales were applied to the values.
    pub rescaled: bool,
}

/// One series of a folder, as listed by [`list_series`].
#[derive(Clone, Debug, PartialEq)]
pub struct SeriesInfo {
    /// 1-based index (selector `FOLDER#INDEX`).
    pub index: usize,
    /// Opaque id (selector `FOLDER#ID`): `s` and 12 hex digits of a SHA-256
    /// of the SeriesInstanceUID.
    pub id: String,
    /// Modality (a DICOM code string such as `CT` or `MR`).
    pub modality: Option<String>,
    /// Files of the series.
    pub files: usize,
    /// Images (frames) of the series.
    pub images: usize,
    /// The stack, when the images assemble into one.
    pub stack: Option<Stack>,
    /// Why they do not, when they do not.
    pub problem: Option<String>,
    /// Transfer syntaxes used, by name.
    pub transfer_syntaxes: Vec<String>,
    /// PhotometricInterpretation of the first image.
    pub photometric: String,
    /// Bytes of the series' files.
    pub bytes: u64,
}

/// What [`probe`] and [`read`] report.
#[derive(Clone, Debug, PartialEq)]
pub struct DicomHeader {
    /// The series read.
    pub series: SeriesInfo,
    /// Series in the folder (1 for a file list).
    pub series_count: usize,
    /// The stack (as `series.stack`, always present here).
    pub stack: Stack,
}

impl DicomHeader {
    /// The volume metadata of the stack.
    pub fn metadata(&self) -> Metadata {
        Metadata {
            orientation: Some(self.stack.orientation),
            scaling: self.stack.scaling,
            nifti: None,
            opaque_rgb: self.stack.voxel == VoxelType::Rgba8,
        }
    }
}

/// The opaque id of a series: `s` and the first 12 hex digits of
/// SHA-256("volstream series\0" + SeriesInstanceUID).
pub fn series_id(uid: &str) -> String {
    let mut h = sha2::Sha256::new();
    h.update(b"volstream series\0");
    h.update(uid.trim_end_matches(['\0', ' ']).as_bytes());
    let d = h.finalize();
    let mut s = String::from("s");
    for b in &d[..6] {
        s += &format!("{b:02x}");
    }
    s
}

/// True when a file starts with a DICOM preamble and `DICM`.
pub fn is_dicom_file(path: &Path) -> bool {
    let mut b = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok()
        && &b[128..] == b"DICM"
}

/// A path `FOLDER#SELECTOR` split into the folder and the selector. A
/// path that exists as written has no selector.
pub fn split_selector(path: &Path) -> (PathBuf, Option<String>) {
    if path.exists() {
        return (path.to_path_buf(), None);
    }
    let text = path.to_string_lossy();
    match text.rfind('#') {
        Some(i) if i > 0 && Path::new(&text[..i]).exists() => {
            (PathBuf::from(&text[..i]), Some(text[i + 1..].to_owned()))
        }
        _ => (path.to_path_buf(), None),
    }
}

/// The facts of one file, and of nothing else.
#[derive(Clone, Debug)]
struct FileHeader {
    source: Source,
    name: String,
    series: String,
    modality: Option<String>,
    transfer_syntax: String,
    photometric: String,
    bytes: u64,
    images: Vec<Image>,
}

fn code_string(obj: &InMemDicomObject, tag: Tag) -> Option<String> {
    let s = obj.get(tag)?.to_str().ok()?;
    let s: String = s
        .trim()
        .chars()
        .filter(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || matches!(c, '_' | ' '))
        .take(16)
        .collect();
    (!s.is_empty()).then_some(s)
}

fn floats(obj: &InMemDicomObject, tag: Tag) -> Option<Vec<f64>> {
    let v = obj.get(tag)?.to_multi_float64().ok()?;
    v.iter().all(|x| x.is_finite()).then_some(v)
}

fn float(obj: &InMemDicomObject, tag: Tag) -> Option<f64> {
    floats(obj, tag)?.first().copied()
}

fn uint(obj: &InMemDicomObject, tag: Tag) -> Option<u32> {
    obj.get(tag)?.to_int::<u32>().ok()
}

fn item(obj: &InMemDicomObject, tag: Tag) -> Option<&InMemDicomObject> {
    obj.get(tag)?.items()?.first()
}

/// Looks `tag` up in the functional-group macro `group` of the per-frame
/// item, then of the shared item, then at the top level.
fn group_value<T>(
    top: &InMemDicomObject,
    frame: Option<&InMemDicomObject>,
    shared: Option<&InMemDicomObject>,
    group: Tag,
    get: impl Fn(&InMemDicomObject) -> Option<T>,
) -> Option<T> {
    frame
        .and_then(|f| item(f, group))
        .and_then(&get)
        .or_else(|| shared.and_then(|s| item(s, group)).and_then(&get))
        .or_else(|| get(top))
}

fn name_of(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

const RLE_LOSSLESS: &str = "1.2.840.10008.1.2.5";

/// Checks the header of every RLE fragment before dicom-rs's RLE decoder
/// sizes a buffer by its segment count: at least the 64-byte header, at
/// most 15 segments (PS3.5 G.3.1), offsets inside the fragment.
fn check_rle(obj: &dicom_object::DefaultDicomObject, name: &str) -> Result<()> {
    let bad = |why: &str| invalid(format!("{name}: malformed RLE Lossless fragment: {why}"));
    let Some(fragments) = obj.get(tags::PIXEL_DATA).and_then(|e| e.fragments()) else {
        return Err(bad("no fragments"));
    };
    for frag in fragments {
        if frag.len() < 64 {
            return Err(bad("shorter than its 64-byte header"));
        }
        let n = u32::from_le_bytes([frag[0], frag[1], frag[2], frag[3]]);
        if n > 15 {
            return Err(bad(&format!("{n} segments, at most 15")));
        }
        for k in 0..n as usize {
            let at = 4 + 4 * k;
            let off = u32::from_le_bytes([frag[at], frag[at + 1], frag[at + 2], frag[at + 3]]);
            if off as usize > frag.len() {
                return Err(bad(&format!("segment {k} starts beyond the fragment")));
            }
        }
    }
    Ok(())
}

/// Runs a dependency's parser or decoder, turning a panic on malformed
/// input (an out-of-bounds index in a decoder, say) into an error.
fn guarded<T>(name: &str, what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(invalid(format!(
            "{name}: the {what} failed on this file (malformed data)"
        )))
    })
}

fn dicom_error(name: &str, e: impl std::fmt::Display) -> FormatError {
    invalid(format!("{name}: cannot read DICOM: {e}"))
}

/// The bytes of a file up to and including its pixel data element header,
/// checked by [`walk::check`].
fn header_bytes(path: &Path) -> Result<(Vec<u8>, walk::Found)> {
    let mut f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let mut bytes = crate::util::read_up_to(&mut f, HEADER_PREFIX)?;
    let first = walk::check(&bytes, true);
    let reached = matches!(&first, Ok(found) if found.pixel_data.is_some());
    if reached || len <= HEADER_PREFIX {
        return first.map(|found| (bytes, found));
    }
    // The header is longer than the prefix: read the rest.
    f.read_to_end(&mut bytes)?;
    let found = walk::check(&bytes, true)?;
    Ok((bytes, found))
}

/// Where a file's bytes are.
#[derive(Clone, Debug)]
enum Source {
    File(PathBuf),
    Memory(std::sync::Arc<[u8]>),
}

impl Source {
    fn bytes(&self) -> Result<Vec<u8>> {
        match self {
            Source::File(p) => {
                let mut bytes = Vec::new();
                std::fs::File::open(p)?.read_to_end(&mut bytes)?;
                Ok(bytes)
            }
            Source::Memory(b) => Ok(b.to_vec()),
        }
    }
}

/// Reads the facts of one file; `Ok(None)` for files that are not DICOM
/// images (no `DICM`, no pixel data: DICOMDIR, reports).
fn read_header(path: &Path, file: usize) -> Result<Option<FileHeader>> {
    if !is_dicom_file(path) {
        return Ok(None);
    }
    let name = name_of(path);
    let (bytes, found) = header_bytes(path).map_err(|e| prefix_error(&name, e))?;
    let file_len = std::fs::metadata(path)?.len();
    header_from(
        &bytes,
        found,
        name,
        file_len,
        file,
        Source::File(path.to_path_buf()),
    )
}

/// The facts of a file held in memory.
fn memory_header(name: &str, bytes: &[u8], file: usize) -> Result<Option<FileHeader>> {
    if bytes.len() < 132 || &bytes[128..132] != b"DICM" {
        return Ok(None);
    }
    let found = walk::check(bytes, true).map_err(|e| prefix_error(name, e))?;
    let source = Source::Memory(bytes.into());
    header_from(
        bytes,
        found,
        name.to_owned(),
        bytes.len() as u64,
        file,
        source,
    )
}

fn header_from(
    bytes: &[u8],
    found: walk::Found,
    name: String,
    file_len: u64,
    file: usize,
    source: Source,
) -> Result<Option<FileHeader>> {
    if found.float_pixels {
        return Err(FormatError::Unsupported(format!(
            "{name}: DICOM float pixel data is not read"
        )));
    }
    let Some(pixel_len) = found.pixel_data else {
        return Ok(None);
    };
    let obj = guarded(&name, "DICOM parser", || {
        OpenFileOptions::new()
            .read_preamble(ReadPreamble::Always)
            .read_until(tags::PIXEL_DATA)
            .from_reader(bytes)
            .map_err(|e| dicom_error(&name, e))
    })?;
    let ts = obj
        .meta()
        .transfer_syntax()
        .trim_end_matches(|c: char| c.is_whitespace() || c == '\0')
        .to_owned();
    let need = |tag: Tag, what: &str| {
        uint(&obj, tag)
            .ok_or_else(|| invalid(format!("{name}: DICOM {what} is missing or not a number")))
    };
    let rows = need(tags::ROWS, "Rows")?;
    let columns = need(tags::COLUMNS, "Columns")?;
    let samples = uint(&obj, tags::SAMPLES_PER_PIXEL).unwrap_or(1);
    let bits_allocated = need(tags::BITS_ALLOCATED, "BitsAllocated")?;
    let bits_stored = uint(&obj, tags::BITS_STORED).unwrap_or(bits_allocated);
    let signed = uint(&obj, tags::PIXEL_REPRESENTATION).unwrap_or(0) == 1;
    let frames = match obj.get(tags::NUMBER_OF_FRAMES) {
        None => 1,
        Some(e) => e.to_int::<u32>().ok().filter(|&n| n >= 1).ok_or_else(|| {
            invalid(format!(
                "{name}: DICOM NumberOfFrames is not a positive number"
            ))
        })?,
    };
    let small = |v: u32, what: &str, max: u32| {
        u16::try_from(v)
            .ok()
            .filter(|&v| v >= 1 && u32::from(v) <= max)
            .ok_or_else(|| invalid(format!("{name}: DICOM {what} is {v}")))
    };
    let rows = small(rows, "Rows", 65535)?;
    let columns = small(columns, "Columns", 65535)?;
    let samples = small(samples, "SamplesPerPixel", 4)?;
    let bits_allocated = small(bits_allocated, "BitsAllocated", 64)?;
    let bits_stored = small(bits_stored, "BitsStored", u32::from(bits_allocated))?;
    if !matches!(bits_allocated, 8 | 16 | 32) {
        return Err(FormatError::Unsupported(format!(
            "{name}: DICOM BitsAllocated {bits_allocated} is not read: supported are 8, 16 and 32"
        )));
    }
    if let Some(h) = uint(&obj, tags::HIGH_BIT) {
        if h + 1 != u32::from(bits_stored) {
            return Err(FormatError::Unsupported(format!(
                "{name}: DICOM HighBit {h} with BitsStored {bits_stored} is not read (HighBit must be BitsStored - 1)"
            )));
        }
    }
    let format = PixelFormat {
        samples,
        bits_allocated,
        bits_stored,
        signed,
    };
    format.voxel().map_err(|e| prefix_error(&name, e))?;
    let photometric =
        code_string(&obj, tags::PHOTOMETRIC_INTERPRETATION).unwrap_or_else(|| "MONOCHROME2".into());
    let encapsulated = pixel_len.is_none();
    match (samples, photometric.as_str()) {
        (1, "MONOCHROME1" | "MONOCHROME2") | (3, "RGB") => {}
        (3, p) if encapsulated && p.starts_with("YBR") => {}
        (_, p) => {
            return Err(FormatError::Unsupported(format!(
                "{name}: DICOM PhotometricInterpretation {p} with {samples} samples is not read"
            )))
        }
    }
    // The pixel data must hold what the header describes.
    let frame_bytes =
        u64::from(rows) * u64::from(columns) * u64::from(samples) * u64::from(bits_allocated / 8);
    if let Some(end) = found.pixel_end {
        if end > file_len {
            return Err(invalid(format!(
                "{name}: DICOM pixel data ends at byte {end}, the file has {file_len}"
            )));
        }
    }
    match pixel_len {
        Some(len) => {
            if u64::from(frames) * frame_bytes > u64::from(len) {
                return Err(invalid(format!(
                    "{name}: DICOM pixel data is {len} bytes, {frames} frame(s) of {columns}x{rows}x{samples} samples of {bits_allocated} bits need {}",
                    u64::from(frames) * frame_bytes
                )));
            }
        }
        None => {
            if u64::from(frames) > file_len / 8 {
                return Err(invalid(format!(
                    "{name}: DICOM NumberOfFrames {frames} exceeds what the file can hold"
                )));
            }
        }
    }
    let registry = TransferSyntaxRegistry.get(&ts);
    match registry {
        Some(t) if t.can_decode_all() => {}
        Some(t) => {
            return Err(FormatError::Unsupported(format!(
                "{name}: DICOM transfer syntax {} ({ts}) cannot be decoded by this build",
                t.name()
            )))
        }
        None => {
            return Err(FormatError::Unsupported(format!(
                "{name}: unknown DICOM transfer syntax {ts}"
            )))
        }
    }
    let uid = obj
        .get(tags::SERIES_INSTANCE_UID)
        .and_then(|e| e.to_str().ok().map(|s| s.into_owned()))
        .unwrap_or_default();
    let series = series_id(&uid);
    drop(uid);
    let modality = code_string(&obj, tags::MODALITY);
    let instance = obj
        .get(tags::INSTANCE_NUMBER)
        .and_then(|e| e.to_int::<i64>().ok());
    let shared = item(&obj, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame = obj
        .get(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE)
        .and_then(|e| e.items());
    if let Some(p) = per_frame {
        if p.len() != frames as usize {
            return Err(invalid(format!(
                "{name}: DICOM PerFrameFunctionalGroupsSequence has {} items for {frames} frames",
                p.len()
            )));
        }
    }
    if frames > 1 << 20 {
        return Err(FormatError::Unsupported(format!(
            "{name}: DICOM NumberOfFrames {frames} is beyond the reader's limit of {}",
            1 << 20
        )));
    }
    let mut images = Vec::with_capacity(frames.min(4096) as usize);
    for f in 0..frames {
        let fi = per_frame.and_then(|p| p.get(f as usize));
        let pos = group_value(&obj, fi, shared, tags::PLANE_POSITION_SEQUENCE, |o| {
            floats(o, tags::IMAGE_POSITION_PATIENT)
        });
        let iop = group_value(&obj, fi, shared, tags::PLANE_ORIENTATION_SEQUENCE, |o| {
            floats(o, tags::IMAGE_ORIENTATION_PATIENT)
        });
        let ps = group_value(&obj, fi, shared, tags::PIXEL_MEASURES_SEQUENCE, |o| {
            floats(o, tags::PIXEL_SPACING).or_else(|| floats(o, tags::IMAGER_PIXEL_SPACING))
        });
        let step = group_value(&obj, fi, shared, tags::PIXEL_MEASURES_SEQUENCE, |o| {
            float(o, tags::SPACING_BETWEEN_SLICES).or_else(|| float(o, tags::SLICE_THICKNESS))
        })
        .filter(|s| *s > 0.0);
        let rescale = group_value(
            &obj,
            fi,
            shared,
            tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE,
            |o| {
                let slope = float(o, tags::RESCALE_SLOPE);
                let inter = float(o, tags::RESCALE_INTERCEPT);
                (slope.is_some() || inter.is_some())
                    .then(|| (slope.unwrap_or(1.0), inter.unwrap_or(0.0)))
            },
        );
        let vec3 = |v: Option<Vec<f64>>, what: &str| -> Result<Option<[f64; 3]>> {
            match v {
                None => Ok(None),
                Some(v) if v.len() == 3 => Ok(Some([v[0], v[1], v[2]])),
                Some(v) => Err(invalid(format!(
                    "{name}: DICOM {what} has {} values, expected 3",
                    v.len()
                ))),
            }
        };
        let mut position = vec3(pos, "ImagePositionPatient")?;
        let orientation = match iop {
            None => None,
            Some(v) if v.len() == 6 => Some([v[0], v[1], v[2], v[3], v[4], v[5]]),
            Some(v) => {
                return Err(invalid(format!(
                    "{name}: DICOM ImageOrientationPatient has {} values, expected 6",
                    v.len()
                )))
            }
        };
        let pixel_spacing = match ps {
            None => None,
            Some(v) if v.len() == 2 && v[0] > 0.0 && v[1] > 0.0 => Some([v[0], v[1]]),
            Some(_) => {
                return Err(invalid(format!(
                    "{name}: DICOM PixelSpacing is not two positive numbers"
                )))
            }
        };
        if per_frame.is_none() && frames > 1 && step.is_none() {
            // Legacy multi-frame without a step: stacked in frame order.
            position = None;
        } else if per_frame.is_none() && f > 0 {
            // Legacy multi-frame: frames stacked along the normal.
            position = match (images.first().and_then(|i: &Image| i.position), step) {
                (Some(p0), Some(s)) => {
                    let o = orientation.unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
                    let n = cross([o[0], o[1], o[2]], [o[3], o[4], o[5]]);
                    Some(std::array::from_fn(|k| p0[k] + n[k] * s * f64::from(f)))
                }
                _ => None,
            };
        }
        let label = if frames > 1 {
            format!("{name} frame {}", f + 1)
        } else {
            name.clone()
        };
        images.push(Image {
            label,
            file,
            frame: f,
            rows,
            columns,
            format,
            pixel_spacing,
            orientation,
            position,
            rescale,
            instance: if frames > 1 {
                Some(i64::from(f))
            } else {
                instance
            },
            slice_step: step,
        });
    }
    Ok(Some(FileHeader {
        source,
        name,
        series,
        modality,
        transfer_syntax: ts,
        photometric,
        bytes: file_len,
        images,
    }))
}

fn prefix_error(name: &str, e: FormatError) -> FormatError {
    match e {
        FormatError::Invalid(m) if !m.starts_with(name) => invalid(format!("{name}: {m}")),
        FormatError::Unsupported(m) if !m.starts_with(name) => {
            FormatError::Unsupported(format!("{name}: {m}"))
        }
        other => other,
    }
}

fn fmt3(p: [f64; 3]) -> String {
    format!("({:.4}, {:.4}, {:.4})", p[0], p[1], p[2])
}

/// Sorts and checks the images of one series and says how they stack.
///
/// # Errors
/// [`FormatError::Invalid`] naming the images that disagree (rows and
/// columns, pixel format, spacing, orientation), that share a position,
/// or between which slices are missing.
pub fn assemble(images: &[Image]) -> Result<Stack> {
    let Some(first) = images.first() else {
        return Err(invalid("DICOM series has no images"));
    };
    let stored = first.format.voxel()?;
    for im in images {
        if (im.rows, im.columns) != (first.rows, first.columns) {
            return Err(invalid(format!(
                "inconsistent DICOM series: {} is {}x{} (columns x rows), {} is {}x{}",
                im.label, im.columns, im.rows, first.label, first.columns, first.rows
            )));
        }
        if im.format != first.format {
            return Err(invalid(format!(
                "inconsistent DICOM series: {} has {} samples of {} bits ({} stored, {}), {} has {} of {} bits ({} stored, {})",
                im.label, im.format.samples, im.format.bits_allocated, im.format.bits_stored,
                if im.format.signed { "signed" } else { "unsigned" },
                first.label, first.format.samples, first.format.bits_allocated, first.format.bits_stored,
                if first.format.signed { "signed" } else { "unsigned" },
            )));
        }
        let ps_differ = match (im.pixel_spacing, first.pixel_spacing) {
            (Some(a), Some(b)) => (0..2).any(|k| (a[k] - b[k]).abs() > 1e-4 * b[k].max(1.0)),
            (None, None) => false,
            _ => true,
        };
        if ps_differ {
            return Err(invalid(format!(
                "inconsistent DICOM series: PixelSpacing of {} is {:?}, of {} {:?}",
                im.label, im.pixel_spacing, first.label, first.pixel_spacing
            )));
        }
        let o_differ = match (im.orientation, first.orientation) {
            (Some(a), Some(b)) => (0..6).any(|k| (a[k] - b[k]).abs() > 1e-4),
            (None, None) => false,
            _ => true,
        };
        if o_differ {
            return Err(invalid(format!(
                "inconsistent DICOM series: ImageOrientationPatient of {} is {:?}, of {} {:?}",
                im.label, im.orientation, first.label, first.orientation
            )));
        }
    }
    let iop = first.orientation.unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let (r, c) = ([iop[0], iop[1], iop[2]], [iop[3], iop[4], iop[5]]);
    if (length(r) - 1.0).abs() > 1e-3 || (length(c) - 1.0).abs() > 1e-3 || dot(r, c).abs() > 1e-3 {
        return Err(invalid(format!(
            "DICOM ImageOrientationPatient of {} is {iop:?}: not two orthogonal unit vectors",
            first.label
        )));
    }
    let (r, c) = (r.map(|v| v / length(r)), c.map(|v| v / length(c)));
    let n = cross(r, c);
    let with_pos = images.iter().filter(|i| i.position.is_some()).count();
    if with_pos != 0 && with_pos != images.len() {
        let missing = images
            .iter()
            .find(|i| i.position.is_none())
            .map_or("", |i| &i.label);
        return Err(invalid(format!(
            "inconsistent DICOM series: {missing} has no ImagePositionPatient while others do"
        )));
    }
    let mut order: Vec<usize> = (0..images.len()).collect();
    let proj = |i: usize| images[i].position.map_or(0.0, |p| dot(p, n));
    let tie = |a: usize, b: usize| {
        images[a]
            .instance
            .cmp(&images[b].instance)
            .then_with(|| natural_cmp(&images[a].label, &images[b].label))
    };
    if with_pos > 0 {
        order.sort_by(|&a, &b| proj(a).total_cmp(&proj(b)).then_with(|| tie(a, b)));
    } else {
        order.sort_by(|&a, &b| tie(a, b));
        for w in order.windows(2) {
            let (a, b) = (&images[w[0]], &images[w[1]]);
            if a.instance.is_some() && a.instance == b.instance {
                return Err(invalid(format!(
                    "duplicated DICOM slice: {} and {} have no position and the same InstanceNumber",
                    a.label, b.label
                )));
            }
        }
    }
    let nz = images.len();
    let (zdir, zstep) = if nz > 1 && with_pos > 0 {
        let p: Vec<f64> = order.iter().map(|&i| proj(i)).collect();
        let deltas: Vec<f64> = p.windows(2).map(|w| w[1] - w[0]).collect();
        for (k, d) in deltas.iter().enumerate() {
            if *d < 1e-3 {
                let (a, b) = (&images[order[k]], &images[order[k + 1]]);
                return Err(invalid(format!(
                    "duplicated DICOM slice position {:.4} mm along the normal: {} and {}",
                    p[k], a.label, b.label
                )));
            }
        }
        let mut sorted = deltas.clone();
        sorted.sort_by(f64::total_cmp);
        let step = sorted[(sorted.len() - 1) / 2];
        let tol = (0.02 * step).max(1e-3);
        for (k, d) in deltas.iter().enumerate() {
            if (d - step).abs() <= tol {
                continue;
            }
            let (a, b) = (&images[order[k]], &images[order[k + 1]]);
            let m = (d / step).round();
            if m >= 2.0 && (d - m * step).abs() <= tol * m {
                return Err(invalid(format!(
                    "DICOM series has a gap: {} slice(s) missing between {} (at {:.4} mm) and {} (at {:.4} mm): they are {:.4} mm apart, the slice step is {:.4} mm",
                    m as u64 - 1, a.label, p[k], b.label, p[k + 1], d, step
                )));
            }
            return Err(invalid(format!(
                "DICOM series has uneven slice spacing: {} (at {:.4} mm) and {} (at {:.4} mm) are {:.4} mm apart, the slice step is {:.4} mm",
                a.label, p[k], b.label, p[k + 1], d, step
            )));
        }
        let p0 = images[order[0]].position.unwrap_or_default();
        let pl = images[order[nz - 1]].position.unwrap_or_default();
        let v: [f64; 3] = std::array::from_fn(|k| (pl[k] - p0[k]) / (nz - 1) as f64);
        for (z, &i) in order.iter().enumerate() {
            let p = images[i].position.unwrap_or_default();
            let want: [f64; 3] = std::array::from_fn(|k| p0[k] + v[k] * z as f64);
            let off = length(std::array::from_fn(|k| p[k] - want[k]));
            if off > tol.max(1e-2) {
                return Err(invalid(format!(
                    "DICOM slice positions do not lie on one line: {} is at {}, {:.4} mm off the line through {} and {}",
                    images[i].label,
                    fmt3(p),
                    off,
                    images[order[0]].label,
                    images[order[nz - 1]].label
                )));
            }
        }
        let len = length(v);
        (v.map(|x| x / len), len)
    } else {
        (n, first.slice_step.unwrap_or(1.0))
    };
    let ps = first.pixel_spacing.unwrap_or([1.0, 1.0]);
    let spacing = [ps[1], ps[0], zstep];
    let origin = images[order[0]].position;

    // Rescale: common metadata or applied per slice.
    let rescales: Vec<(f64, f64)> = order
        .iter()
        .map(|&i| images[i].rescale.unwrap_or((1.0, 0.0)))
        .collect();
    let common = rescales.iter().all(|r| *r == rescales[0]);
    let (voxel, scaling, rescaled) = if stored == VoxelType::Rgba8 || common {
        let (slope, inter) = rescales[0];
        let scaling = (stored != VoxelType::Rgba8 && slope != 0.0 && (slope, inter) != (1.0, 0.0))
            .then_some(Scaling { slope, inter });
        (stored, scaling, false)
    } else {
        let (lo, hi) = stored_range(first.format);
        let integral = rescales
            .iter()
            .all(|(s, i)| s.fract() == 0.0 && i.fract() == 0.0);
        let fits = rescales.iter().all(|(s, i)| {
            let (a, b) = (s * lo + i, s * hi + i);
            a.min(b) >= f64::from(i32::MIN) && a.max(b) <= f64::from(i32::MAX)
        });
        (
            if integral && fits {
                VoxelType::I32
            } else {
                VoxelType::F64
            },
            None,
            true,
        )
    };
    Ok(Stack {
        dims: Dims::new(usize::from(first.columns), usize::from(first.rows), nz),
        order,
        stored,
        voxel,
        spacing,
        origin,
        orientation: Orientation {
            space: Space::Lps,
            directions: [r, c, zdir],
        },
        scaling,
        rescaled,
    })
}

fn stored_range(f: PixelFormat) -> (f64, f64) {
    let bits = i32::from(f.bits_stored);
    if f.signed {
        (-(2f64.powi(bits - 1)), 2f64.powi(bits - 1) - 1.0)
    } else {
        (0.0, 2f64.powi(bits) - 1.0)
    }
}

/// The DICOM files of a folder (not its subfolders), natural order.
fn folder_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') || !entry.file_type()?.is_file() {
            continue;
        }
        files.push((name, entry.path()));
    }
    files.sort_by(|a, b| natural_cmp(&a.0, &b.0));
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// True when a folder holds at least one DICOM file (by its `DICM` magic).
pub fn is_dicom_folder(dir: &Path) -> bool {
    folder_files(dir).is_ok_and(|f| f.iter().any(|p| is_dicom_file(p)))
}

fn headers_of(files: &[PathBuf]) -> Result<Vec<FileHeader>> {
    let mut out = Vec::new();
    for p in files {
        if let Some(h) = read_header(p, out.len())? {
            out.push(h);
        }
    }
    non_empty(out)
}

fn non_empty(headers: Vec<FileHeader>) -> Result<Vec<FileHeader>> {
    if headers.is_empty() {
        return Err(invalid(
            "no DICOM images found (no file with DICM magic and pixel data)",
        ));
    }
    Ok(headers)
}

/// Files grouped by series, series in the order of their first file.
fn group_series(headers: Vec<FileHeader>) -> Vec<Vec<FileHeader>> {
    let mut groups: Vec<Vec<FileHeader>> = Vec::new();
    for h in headers {
        match groups.iter_mut().find(|g| g[0].series == h.series) {
            Some(g) => g.push(h),
            None => groups.push(vec![h]),
        }
    }
    for g in &mut groups {
        for (i, h) in g.iter_mut().enumerate() {
            for im in &mut h.images {
                im.file = i;
            }
        }
    }
    groups
}

fn ts_name(uid: &str) -> String {
    TransferSyntaxRegistry
        .get(uid)
        .map_or_else(|| uid.to_owned(), |t| t.name().to_owned())
}

fn describe(index: usize, files: &[FileHeader]) -> SeriesInfo {
    let images: Vec<Image> = files
        .iter()
        .flat_map(|f| f.images.iter().cloned())
        .collect();
    let (stack, problem) = match assemble(&images) {
        Ok(s) => (Some(s), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let mut transfer_syntaxes: Vec<String> = Vec::new();
    for f in files {
        let n = ts_name(&f.transfer_syntax);
        if !transfer_syntaxes.contains(&n) {
            transfer_syntaxes.push(n);
        }
    }
    SeriesInfo {
        index,
        id: files[0].series.clone(),
        modality: files[0].modality.clone(),
        files: files.len(),
        images: images.len(),
        stack,
        problem,
        transfer_syntaxes,
        photometric: files[0].photometric.clone(),
        bytes: files.iter().map(|f| f.bytes).sum(),
    }
}

/// Lists the series of a folder of DICOM files (subfolders are not
/// searched), each with its index, opaque id and, where its images
/// assemble, its stack.
///
/// # Errors
/// I/O errors, a DICOM file whose header is malformed, or a folder without
/// DICOM images.
pub fn list_series(dir: &Path) -> Result<Vec<SeriesInfo>> {
    let groups = group_series(headers_of(&folder_files(dir)?)?);
    Ok(groups
        .iter()
        .enumerate()
        .map(|(i, g)| describe(i + 1, g))
        .collect())
}

fn listing(series: &[SeriesInfo]) -> String {
    series
        .iter()
        .map(|s| {
            format!(
                "#{} = {} ({}, {} images)",
                s.index,
                s.id,
                s.modality.as_deref().unwrap_or("?"),
                s.images
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Picks the series of `groups` named by `selector`.
fn pick(
    groups: Vec<Vec<FileHeader>>,
    selector: Option<&str>,
) -> Result<(Vec<FileHeader>, SeriesInfo, usize)> {
    let count = groups.len();
    let infos: Vec<SeriesInfo> = groups
        .iter()
        .enumerate()
        .map(|(i, g)| describe(i + 1, g))
        .collect();
    let index = match selector {
        None if count == 1 => 0,
        None => {
            return Err(FormatError::Usage(format!(
                "the folder holds {count} DICOM series: pick one as FOLDER#N or FOLDER#ID: {}",
                listing(&infos)
            )))
        }
        Some(sel) => {
            let by_index = sel
                .parse::<usize>()
                .ok()
                .filter(|&n| (1..=count).contains(&n))
                .map(|n| n - 1);
            by_index
                .or_else(|| infos.iter().position(|s| s.id == sel))
                .ok_or_else(|| {
                    FormatError::Usage(format!(
                        "no DICOM series {sel:?} here: the folder holds {}",
                        listing(&infos)
                    ))
                })?
        }
    };
    let info = infos[index].clone();
    let files = groups.into_iter().nth(index).unwrap_or_default();
    Ok((files, info, count))
}

fn header_of(info: SeriesInfo, count: usize) -> Result<DicomHeader> {
    match (&info.stack, &info.problem) {
        (Some(stack), _) => Ok(DicomHeader {
            stack: stack.clone(),
            series: info,
            series_count: count,
        }),
        (None, Some(p)) => Err(invalid(p.clone())),
        (None, None) => Err(invalid("DICOM series does not assemble")),
    }
}

fn select(path: &Path) -> Result<(Vec<FileHeader>, SeriesInfo, usize)> {
    let (path, selector) = split_selector(path);
    if path.is_dir() {
        let groups = group_series(headers_of(&folder_files(&path)?)?);
        pick(groups, selector.as_deref())
    } else {
        if selector.is_some() {
            return Err(FormatError::Usage(
                "a series selector (#N or #ID) applies to a folder, not to a file".into(),
            ));
        }
        select_files(&[path])
    }
}

fn select_files(files: &[PathBuf]) -> Result<(Vec<FileHeader>, SeriesInfo, usize)> {
    one_series(headers_of(files)?)
}

/// The only series of a list of files.
fn one_series(headers: Vec<FileHeader>) -> Result<(Vec<FileHeader>, SeriesInfo, usize)> {
    let groups = group_series(headers);
    if groups.len() > 1 {
        return Err(invalid(format!(
            "the files belong to {} DICOM series, expected one: {}",
            groups.len(),
            listing(
                &groups
                    .iter()
                    .enumerate()
                    .map(|(i, g)| describe(i + 1, g))
                    .collect::<Vec<_>>()
            )
        )));
    }
    pick(groups, None)
}

/// Reads the headers of a DICOM series: a folder (`FOLDER#N` or
/// `FOLDER#ID` picks one of several series) or a single file.
///
/// # Errors
/// As [`list_series`] and [`assemble`]; [`FormatError::Usage`] when a
/// folder holds several series and the path picks none.
pub fn probe(path: &Path) -> Result<DicomHeader> {
    let (_, info, count) = select(path)?;
    header_of(info, count)
}

/// Reads a DICOM series (see [`probe`] for the paths it takes).
///
/// # Errors
/// As [`probe`], plus pixel data that does not decode.
pub fn read(path: &Path) -> Result<(Volume, DicomHeader)> {
    let (files, info, count) = select(path)?;
    let header = header_of(info, count)?;
    let vol = decode(&files, &header)?;
    Ok((vol, header))
}

/// Reads the files of one series, given as a list.
///
/// # Errors
/// As [`read`]; files of more than one series are refused.
pub fn read_files(files: &[PathBuf]) -> Result<(Volume, DicomHeader)> {
    let (files, info, count) = select_files(files)?;
    let header = header_of(info, count)?;
    let vol = decode(&files, &header)?;
    Ok((vol, header))
}

/// Reads a series from files held in memory (name, bytes): the entry point
/// of the fuzz target and of tests that build series without a folder.
///
/// # Errors
/// As [`read_files`].
pub fn read_memory(files: &[(String, Vec<u8>)]) -> Result<(Volume, DicomHeader)> {
    let (files, header) = memory_series(files)?;
    let vol = decode(&files, &header)?;
    Ok((vol, header))
}

/// [`open`] for files held in memory (the fuzz target's entry point to
/// spilling); errors and the source name the first file.
///
/// # Errors
/// As [`read_memory`]; also a temporary file that cannot be written.
pub fn open_memory(
    files: &[(String, Vec<u8>)],
    spill: &crate::file_source::Spill,
) -> Result<crate::file_source::Decoded> {
    let (headers, header) = memory_series(files)?;
    let name = files.first().map_or("", |(n, _)| n.as_str());
    decode_spilling(Path::new(name), &headers, &header, spill)
}

fn memory_series(files: &[(String, Vec<u8>)]) -> Result<(Vec<FileHeader>, DicomHeader)> {
    let mut headers = Vec::new();
    for (name, bytes) in files {
        if let Some(h) = memory_header(name, bytes, headers.len())? {
            headers.push(h);
        }
    }
    let (files, info, count) = one_series(non_empty(headers)?)?;
    Ok((files, header_of(info, count)?))
}

/// The bytes of a series' voxels, checked against the reader limit.
fn series_bytes(header: &DicomHeader) -> Result<usize> {
    let stack = &header.stack;
    let dims = stack.dims;
    check_limit(
        (dims.x as u128)
            * (dims.y as u128)
            * (dims.z as u128)
            * (stack.voxel.bytes_per_voxel() as u128),
        "DICOM series",
    )
}

/// Where decoded slices go: the volume's bytes in memory, or a spill file
/// (written slice by slice at each slice's place, through one slice of
/// memory), made once the first image has decoded, so that a series whose
/// first file is damaged never starts one.
enum SliceOut<'a> {
    Memory(Vec<u8>),
    File {
        spill: &'a crate::file_source::Spill,
        path: &'a Path,
        total: u64,
        file: Option<std::fs::File>,
        slice: Vec<u8>,
    },
}

fn decode(files: &[FileHeader], header: &DicomHeader) -> Result<Volume> {
    let out = SliceOut::Memory(vec![0u8; series_bytes(header)?]);
    let SliceOut::Memory(out) = decode_into(files, header, out)? else {
        unreachable!("decode_into returns the output it is given")
    };
    let stack = &header.stack;
    Ok(Volume::new(stack.dims, stack.voxel, out)?
        .with_spacing(Some(stack.spacing))
        .with_origin(stack.origin)
        .with_metadata(header.metadata()))
}

/// Decodes every image of the series into its z slot of `out`.
fn decode_into<'a>(
    files: &[FileHeader],
    header: &DicomHeader,
    mut out: SliceOut<'a>,
) -> Result<SliceOut<'a>> {
    let stack = &header.stack;
    let images: Vec<&Image> = files.iter().flat_map(|f| f.images.iter()).collect();
    let dims = stack.dims;
    let plane = dims.x * dims.y;
    let bpv = stack.voxel.bytes_per_voxel();
    // z slot of every image
    let mut slot = vec![0usize; images.len()];
    for (z, &i) in stack.order.iter().enumerate() {
        slot[i] = z;
    }
    let mut next = 0usize;
    for f in files {
        let first = next;
        next += f.images.len();
        let bytes = f.source.bytes()?;
        let found = walk::check(&bytes, false).map_err(|e| prefix_error(&f.name, e))?;
        let format = f.images[0].format;
        let frame_bytes = plane * usize::from(format.samples) * format.sample_bytes();
        let frames = f.images.len();
        match found.pixel_data {
            Some(Some(len)) if (len as usize) < frames * frame_bytes => {
                return Err(invalid(format!(
                    "{}: DICOM pixel data is {len} bytes, {frames} frame(s) need {}",
                    f.name,
                    frames * frame_bytes
                )))
            }
            Some(Some(_)) => {}
            Some(None) => {
                let allowed = found
                    .fragment_bytes
                    .saturating_mul(MAX_RATIO)
                    .saturating_add(RATIO_SLACK);
                if found.fragments < frames as u64 && found.fragments != 0
                    || (frames * frame_bytes) as u64 > allowed
                {
                    return Err(invalid(format!(
                        "{}: DICOM compressed pixel data ({} fragments, {} bytes) cannot hold {frames} frame(s) of {} bytes",
                        f.name, found.fragments, found.fragment_bytes, frame_bytes
                    )));
                }
            }
            None => return Err(invalid(format!("{}: DICOM pixel data is missing", f.name))),
        }
        let obj = guarded(&f.name, "DICOM parser", || {
            OpenFileOptions::new()
                .read_preamble(ReadPreamble::Always)
                .from_reader(&bytes[..])
                .map_err(|e| dicom_error(&f.name, e))
        })?;
        drop(bytes);
        if f.transfer_syntax == RLE_LOSSLESS {
            check_rle(&obj, &f.name)?;
        }
        if let Some(family) = codestream::Family::of(&f.transfer_syntax) {
            let fragments = obj
                .get(tags::PIXEL_DATA)
                .and_then(|e| e.fragments())
                .unwrap_or_default();
            let expect = codestream::Expect {
                columns: dims.x as u32,
                rows: dims.y as u32,
                samples: u32::from(format.samples),
            };
            codestream::check(family, fragments, expect, &f.name)?;
        }
        let px = guarded(&f.name, "pixel data decoder", || {
            obj.decode_pixel_data()
                .map_err(|e| invalid(format!("{}: cannot decode DICOM pixel data: {e}", f.name)))
        })?;
        if px.rows() as usize != dims.y
            || px.columns() as usize != dims.x
            || (px.number_of_frames() as usize) < frames
        {
            return Err(invalid(format!(
                "{}: decoded DICOM pixel data is {}x{}x{} frames, the header says {}x{}x{frames}",
                f.name,
                px.columns(),
                px.rows(),
                px.number_of_frames(),
                dims.x,
                dims.y
            )));
        }
        let data = px.data();
        if data.len() < frames * frame_bytes {
            return Err(invalid(format!(
                "{}: decoded DICOM pixel data is {} bytes, {frames} frame(s) need {}",
                f.name,
                data.len(),
                frames * frame_bytes
            )));
        }
        let planar = px.planar_configuration() == dicom_pixeldata::PlanarConfiguration::PixelFirst;
        for (k, im) in f.images.iter().enumerate() {
            let src = &data[im.frame as usize * frame_bytes..(im.frame as usize + 1) * frame_bytes];
            let z = slot[first + k];
            let rescale = im.rescale.unwrap_or((1.0, 0.0));
            let at = z * plane * bpv;
            match &mut out {
                SliceOut::Memory(v) => {
                    let dst = &mut v[at..at + plane * bpv];
                    convert_frame(src, format, planar, stack, rescale, dst);
                }
                SliceOut::File {
                    spill,
                    path,
                    total,
                    file,
                    slice,
                } => {
                    convert_frame(src, format, planar, stack, rescale, slice);
                    let file = match file {
                        Some(f) => f,
                        None => {
                            let f = spill.file(path, Some(*total))?;
                            f.set_len(*total)
                                .map_err(crate::file_source::spill_write_error)?;
                            file.insert(f)
                        }
                    };
                    crate::util::write_all_at(file, slice, at as u64)
                        .map_err(crate::file_source::spill_write_error)?;
                }
            }
        }
    }
    Ok(out)
}

/// Opens a DICOM series (see [`probe`] for the paths it takes) for
/// box-by-box reading: decoded into memory, or, when its voxels are more
/// than `spill.above` bytes, decoded once, image by image, into a
/// temporary file read box by box (see [`crate::file_source::Spill`]), so
/// that memory stays bounded by one file's pixel data.
///
/// # Errors
/// As [`read`]; also a temporary file that cannot be written.
pub fn open(path: &Path, spill: &crate::file_source::Spill) -> Result<crate::file_source::Decoded> {
    let (files, info, count) = select(path)?;
    let header = header_of(info, count)?;
    decode_spilling(path, &files, &header, spill)
}

/// The series in memory, or spilled above the threshold (see [`open`]).
fn decode_spilling(
    path: &Path,
    files: &[FileHeader],
    header: &DicomHeader,
    spill: &crate::file_source::Spill,
) -> Result<crate::file_source::Decoded> {
    use crate::file_source::Decoded;
    let total = series_bytes(header)?;
    if !spill.wants(total as u64) {
        return Ok(Decoded::Memory(decode(files, header)?));
    }
    let stack = &header.stack;
    let out = SliceOut::File {
        spill,
        path,
        total: total as u64,
        file: None,
        slice: vec![0u8; stack.dims.x * stack.dims.y * stack.voxel.bytes_per_voxel()],
    };
    let SliceOut::File { file, .. } = decode_into(files, header, out)? else {
        unreachable!("decode_into returns the output it is given")
    };
    let file =
        file.ok_or_else(|| invalid(format!("{}: no DICOM image decoded", path.display())))?;
    let stored = crate::file_source::Stored::Little;
    let source = crate::FileSource::spilled(path, file, stack.dims, stack.voxel, stored)?;
    Ok(Decoded::Spilled(source.with_geometry(
        Some(stack.spacing),
        stack.origin,
        header.metadata(),
    )))
}

/// Stored samples of one frame to canonical voxels.
fn convert_frame(
    src: &[u8],
    format: PixelFormat,
    planar: bool,
    stack: &Stack,
    (slope, inter): (f64, f64),
    dst: &mut [u8],
) {
    if format.samples == 3 {
        let n = src.len() / 3;
        for i in 0..n {
            let (r, g, b) = if planar {
                (src[i], src[n + i], src[2 * n + i])
            } else {
                (src[3 * i], src[3 * i + 1], src[3 * i + 2])
            };
            dst[4 * i..4 * i + 4].copy_from_slice(&[r, g, b, 255]);
        }
        return;
    }
    let sb = format.sample_bytes();
    let bits = u32::from(format.bits_stored);
    let mask: u32 = if bits >= 32 {
        u32::MAX
    } else {
        (1u32 << bits) - 1
    };
    let value = |c: &[u8]| -> i64 {
        let raw = match sb {
            1 => u32::from(c[0]),
            2 => u32::from(u16::from_le_bytes([c[0], c[1]])),
            _ => u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
        };
        let v = raw & mask;
        if format.signed && bits < 64 && v & (1 << (bits - 1)) != 0 {
            i64::from(v) - (1i64 << bits)
        } else {
            i64::from(v)
        }
    };
    let obpv = stack.voxel.bytes_per_voxel();
    for (c, o) in src.chunks_exact(sb).zip(dst.chunks_exact_mut(obpv)) {
        let v = value(c);
        if stack.rescaled {
            let r = v as f64 * slope + inter;
            match stack.voxel {
                VoxelType::I32 => o.copy_from_slice(&(r as i32).to_le_bytes()),
                _ => o.copy_from_slice(&r.to_le_bytes()),
            }
        } else {
            match obpv {
                1 => o[0] = v as u8,
                2 => o.copy_from_slice(&(v as u16).to_le_bytes()),
                _ => o.copy_from_slice(&(v as u32).to_le_bytes()),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(z: f64, label: &str) -> Image {
        Image {
            label: label.into(),
            file: 0,
            frame: 0,
            rows: 4,
            columns: 3,
            format: PixelFormat {
                samples: 1,
                bits_allocated: 16,
                bits_stored: 12,
                signed: false,
            },
            pixel_spacing: Some([0.5, 0.25]),
            orientation: Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            position: Some([-10.0, 5.0, z]),
            rescale: None,
            instance: None,
            slice_step: Some(2.5),
        }
    }

    #[test]
    fn sorts_along_the_normal_and_measures() {
        let ims = vec![image(5.0, "c"), image(0.0, "a"), image(2.5, "b")];
        let s = assemble(&ims).unwrap();
        assert_eq!(s.order, [1, 2, 0]);
        assert_eq!(s.dims, Dims::new(3, 4, 3));
        assert_eq!(s.spacing, [0.25, 0.5, 2.5]);
        assert_eq!(s.origin, Some([-10.0, 5.0, 0.0]));
        assert_eq!(s.voxel, VoxelType::U16);
        // Reversed normal (feet first): z still ascends along the normal.
        let mut flipped: Vec<Image> = ims.clone();
        for im in &mut flipped {
            im.orientation = Some([1.0, 0.0, 0.0, 0.0, -1.0, 0.0]);
        }
        let s = assemble(&flipped).unwrap();
        assert_eq!(s.order, [0, 2, 1]);
        assert_eq!(s.orientation.directions[2], [0.0, 0.0, -1.0]);
    }

    #[test]
    fn gaps_duplicates_and_inconsistencies_are_named() {
        let e = assemble(&[
            image(0.0, "a"),
            image(2.5, "b"),
            image(7.5, "c"),
            image(10.0, "d"),
        ])
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("gap") && e.contains("1 slice(s) missing between b") && e.contains("and c"),
            "{e}"
        );
        let e = assemble(&[image(0.0, "a"), image(2.5, "b"), image(2.5, "b2")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("duplicated") && e.contains("b and b2"), "{e}");
        let e = assemble(&[image(0.0, "a"), image(2.5, "b"), image(4.0, "c")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("uneven"), "{e}");
        let mut odd = image(2.5, "b");
        odd.rows = 5;
        let e = assemble(&[image(0.0, "a"), odd]).unwrap_err().to_string();
        assert!(e.contains("b is 3x5 (columns x rows), a is 3x4"), "{e}");
        let mut odd = image(2.5, "b");
        odd.pixel_spacing = Some([0.5, 0.3]);
        assert!(assemble(&[image(0.0, "a"), odd])
            .unwrap_err()
            .to_string()
            .contains("PixelSpacing"));
        let mut odd = image(2.5, "b");
        odd.orientation = Some([0.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
        assert!(assemble(&[image(0.0, "a"), odd])
            .unwrap_err()
            .to_string()
            .contains("Orientation"));
        let mut odd = image(2.5, "b");
        odd.position = Some([-9.0, 5.0, 2.5]);
        let e = assemble(&[image(0.0, "a"), odd, image(5.0, "c")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("one line"), "{e}");
    }

    #[test]
    fn tilt_gives_sheared_directions_and_rescale_is_kept_or_applied() {
        let mut ims: Vec<Image> = (0..3)
            .map(|k| image(2.0 * k as f64, &format!("i{k}")))
            .collect();
        for (k, im) in ims.iter_mut().enumerate() {
            im.position = Some([-10.0, 5.0 + 0.5 * k as f64, 2.0 * k as f64]);
            im.rescale = Some((1.0, -1024.0));
        }
        let s = assemble(&ims).unwrap();
        let d = s.orientation.directions[2];
        assert!(d[1] > 0.2 && d[2] > 0.9);
        assert!((s.spacing[2] - (4.25f64).sqrt()).abs() < 1e-12);
        assert_eq!(
            s.scaling,
            Some(Scaling {
                slope: 1.0,
                inter: -1024.0
            })
        );
        ims[1].rescale = Some((2.0, -1000.0));
        let s = assemble(&ims).unwrap();
        assert!(s.rescaled && s.voxel == VoxelType::I32 && s.scaling.is_none());
        ims[1].rescale = Some((0.5, 0.0));
        assert_eq!(assemble(&ims).unwrap().voxel, VoxelType::F64);
    }

    #[test]
    fn series_ids_are_opaque_and_stable() {
        let id = series_id("1.2.826.0.1.3680043.2.1125.1.123");
        assert_eq!(id.len(), 13);
        assert!(id.starts_with('s') && !id.contains("1.2.826"));
        assert_eq!(id, series_id("1.2.826.0.1.3680043.2.1125.1.123\0"));
        assert_ne!(id, series_id("1.2.826.0.1.3680043.2.1125.1.124"));
    }

    #[test]
    fn stored_bits_are_masked_and_sign_extended() {
        let stack = assemble(&[image(0.0, "a")]).unwrap();
        let f = PixelFormat {
            samples: 1,
            bits_allocated: 16,
            bits_stored: 12,
            signed: true,
        };
        let src: Vec<u8> = [0xF800u16, 0x07FF, 0x0FFF, 0xF001]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let mut dst = vec![0u8; 8];
        let s = Stack {
            stored: VoxelType::I16,
            voxel: VoxelType::I16,
            ..stack
        };
        convert_frame(&src, f, false, &s, (1.0, 0.0), &mut dst);
        let v: Vec<i16> = dst
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(v, [-2048, 2047, -1, 1]);
    }
}
