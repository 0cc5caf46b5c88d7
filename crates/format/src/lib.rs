//! File formats of volstream.
//!
//! Every reader yields a [`volstream_volume::Volume`] in the canonical layout
//! and every writer takes one, so `info`, `convert`, `slice`, `extract` and
//! `encode` treat all formats alike:
//!
//! | format | read | write | module |
//! | --- | --- | --- | --- |
//! | VOL V1 (`VOLS`, `VOLB`, `VOLC`, `#VOLC`) | yes | yes | [`vol`] |
//! | VOL V2 (adopted chunked layout) | yes, chunk by chunk | yes | [`vol`] |
//! | NIfTI-1 `.nii`, `.nii.gz` | yes | yes | [`nifti`] |
//! | raw (explicit dims, type, byte order, offset) | yes | yes | [`raw`] |
//! | PNG cross-sections | no | yes | [`png_out`] |
//!
//! The output format follows the file extension ([`OutputFormat::for_path`]).
//! Writes are atomic: temporary file, fsync, rename.

mod error;
pub mod nifti;
pub mod png_out;
pub mod raw;
pub mod vol;

pub use error::{FormatError, Result};
pub use raw::{Endian, RawSpec};
pub use vol::{V2Reader, VolFlavor, VolHeader};

use std::io::Read;
use std::path::Path;
use volstream_volume::{Dims, Volume, VoxelSource, VoxelType};

/// The file formats volstream reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FileFormat {
    /// SDSC VisTools VOL.
    Vol,
    /// NIfTI-1.
    Nifti,
    /// Headerless raw voxels.
    Raw,
}

impl FileFormat {
    /// The name used in `info --json`.
    pub const fn name(self) -> &'static str {
        match self {
            FileFormat::Vol => "vol",
            FileFormat::Nifti => "nifti",
            FileFormat::Raw => "raw",
        }
    }
}

/// What a file's header says, without reading the voxels.
#[derive(Clone, Debug, PartialEq)]
pub struct FileInfo {
    /// The format.
    pub format: FileFormat,
    /// `"v1"` or `"v2"` for VOL.
    pub variant: Option<&'static str>,
    /// The VOL flavor.
    pub flavor: Option<VolFlavor>,
    /// Dimensions.
    pub dims: Dims,
    /// Voxel type.
    pub voxel: VoxelType,
    /// Spacing, where the file knows it.
    pub spacing: Option<[f64; 3]>,
    /// Origin, where the file knows it.
    pub origin: Option<[f64; 3]>,
    /// Chunk extent for VOL V2.
    pub chunk: Option<[usize; 3]>,
    /// NIfTI `scl_slope`, `scl_inter` when they define a scaling.
    pub scaling: Option<(f64, f64)>,
    /// Size of the file in bytes.
    pub file_bytes: u64,
}

fn sniff(path: &Path) -> Result<[u8; 6]> {
    let mut f = std::fs::File::open(path)?;
    let mut b = [0u8; 6];
    let mut n = 0;
    while n < 6 {
        let k = f.read(&mut b[n..])?;
        if k == 0 {
            break;
        }
        n += k;
    }
    Ok(b)
}

fn detect(path: &Path, raw: Option<&RawSpec>) -> Result<FileFormat> {
    if raw.is_some() {
        return Ok(FileFormat::Raw);
    }
    let meta = std::fs::metadata(path)?;
    if meta.is_dir() {
        return Err(FormatError::Usage("is a folder, not a volume file".into()));
    }
    let magic = sniff(path)?;
    let name = path.to_string_lossy().to_ascii_lowercase();
    if magic.starts_with(b"VOL") || magic.starts_with(b"#VOLC") {
        return Ok(FileFormat::Vol);
    }
    if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        return Ok(FileFormat::Nifti);
    }
    if magic[..4] == 348i32.to_le_bytes() || magic[..4] == 348i32.to_be_bytes() {
        return Ok(FileFormat::Nifti);
    }
    if name.ends_with(".raw") {
        return Err(FormatError::Usage(
            "a raw file needs --dims X,Y,Z and --type T (and optionally --endian, --offset)".into(),
        ));
    }
    if [".vol", ".vols", ".volb", ".volc"]
        .iter()
        .any(|e| name.ends_with(e))
    {
        return vol::parse_header(&magic, meta.len()).map(|_| FileFormat::Vol);
    }
    Err(FormatError::Invalid(
        "unrecognised format: not VOL (no VOLS/VOLB/VOLC magic) and not NIfTI (.nii, .nii.gz)"
            .into(),
    ))
}

/// Reads only the header of a file and describes it.
///
/// # Errors
/// I/O errors or a header that does not parse.
pub fn probe_path(path: &Path, raw: Option<&RawSpec>) -> Result<FileInfo> {
    let file_bytes = std::fs::metadata(path)?.len();
    let format = detect(path, raw)?;
    Ok(match format {
        FileFormat::Vol => {
            let h = vol::probe(path)?;
            let (variant, chunk) = match &h {
                VolHeader::V1 { .. } => ("v1", None),
                VolHeader::V2(v2) => ("v2", Some(v2.chunk)),
            };
            FileInfo {
                format,
                variant: Some(variant),
                flavor: Some(h.flavor()),
                dims: h.dims(),
                voxel: h.flavor().voxel(),
                spacing: None,
                origin: None,
                chunk,
                scaling: None,
                file_bytes,
            }
        }
        FileFormat::Nifti => {
            let h = nifti::probe(path)?;
            FileInfo {
                format,
                variant: None,
                flavor: None,
                dims: h.dims,
                voxel: h.voxel,
                spacing: h.spacing,
                origin: h.origin,
                chunk: None,
                scaling: h.scaling,
                file_bytes,
            }
        }
        FileFormat::Raw => {
            let spec = raw.ok_or_else(|| FormatError::Usage("raw needs a spec".into()))?;
            FileInfo {
                format,
                variant: None,
                flavor: None,
                dims: spec.dims,
                voxel: spec.voxel,
                spacing: None,
                origin: None,
                chunk: None,
                scaling: None,
                file_bytes,
            }
        }
    })
}

/// Reads a whole volume of any supported format, detected from its content
/// and extension.
///
/// # Errors
/// I/O errors or an invalid file.
pub fn read_path(path: &Path) -> Result<Volume> {
    read_path_with(path, None)
}

/// Reads a whole volume; `raw` gives the layout of a headerless file.
///
/// # Errors
/// I/O errors or an invalid file.
pub fn read_path_with(path: &Path, raw: Option<&RawSpec>) -> Result<Volume> {
    match detect(path, raw)? {
        FileFormat::Vol => vol::read(path),
        FileFormat::Nifti => Ok(nifti::read(path)?.0),
        FileFormat::Raw => raw::read(path, raw.expect("detect returns Raw only with a spec")),
    }
}

/// Opens a volume for box-by-box reading: VOL V2 files are read chunk by
/// chunk with positioned reads; other formats are read into memory.
///
/// # Errors
/// I/O errors or an invalid file.
pub fn open_source(path: &Path, raw: Option<&RawSpec>) -> Result<Box<dyn VoxelSource + Send>> {
    if detect(path, raw)? == FileFormat::Vol {
        if let VolHeader::V2(_) = vol::probe(path)? {
            return Ok(Box::new(V2Reader::open(path)?));
        }
    }
    Ok(Box::new(read_path_with(path, raw)?))
}

/// Where a volume can be written, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum OutputFormat {
    /// `.vols`, `.volb`, `.volc`.
    Vol(VolFlavor),
    /// `.nii` (false) or `.nii.gz` (true).
    Nifti {
        /// gzip-compressed.
        gz: bool,
    },
    /// `.raw`.
    Raw,
}

impl OutputFormat {
    /// The output format named by a path's extension.
    ///
    /// # Errors
    /// [`FormatError::Usage`] for an extension volstream does not write.
    pub fn for_path(path: &Path) -> Result<Self> {
        let name = path.to_string_lossy().to_ascii_lowercase();
        if name.ends_with(".nii.gz") {
            return Ok(OutputFormat::Nifti { gz: true });
        }
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "nii" => Ok(OutputFormat::Nifti { gz: false }),
            "raw" => Ok(OutputFormat::Raw),
            e => VolFlavor::from_extension(e).map(OutputFormat::Vol).ok_or_else(|| {
                FormatError::Usage(format!(
                    "cannot tell the output format from {:?}: use .vols, .volb, .volc, .nii, .nii.gz or .raw",
                    path.file_name().unwrap_or_default()
                ))
            }),
        }
    }

    /// The voxel types this format holds exactly.
    pub fn holds(self, voxel: VoxelType) -> bool {
        match self {
            OutputFormat::Vol(f) => f.voxel() == voxel,
            OutputFormat::Nifti { .. } | OutputFormat::Raw => true,
        }
    }
}

/// Writes a volume to `path` in the format its extension names, atomically.
/// `chunk` selects VOL V2 with that chunk size (VOL outputs only).
///
/// # Errors
/// [`FormatError::IncompatibleVoxel`] when the format cannot hold the voxels
/// exactly, [`FormatError::Usage`] for a bad extension or option, I/O errors.
pub fn write_path(vol: &Volume, path: &Path, chunk: Option<usize>) -> Result<()> {
    let format = OutputFormat::for_path(path)?;
    if chunk.is_some() && !matches!(format, OutputFormat::Vol(_)) {
        return Err(FormatError::Usage(
            "--chunk applies only to VOL outputs (.vols, .volb, .volc)".into(),
        ));
    }
    match format {
        OutputFormat::Vol(flavor) => {
            let mut bytes = Vec::new();
            vol::encode(vol, flavor, chunk, &mut bytes)?;
            vol::write_atomic(path, &bytes)
        }
        OutputFormat::Nifti { .. } => nifti::write(vol, path),
        OutputFormat::Raw => raw::write(vol, path),
    }
}
