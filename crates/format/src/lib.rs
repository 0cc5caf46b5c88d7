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
//! | NIfTI-1 and NIfTI-2 `.nii`, `.nii.gz` | yes | yes | [`nifti`] |
//! | NRRD `.nrrd` (attached), `.nhdr` (detached) | yes | yes | [`nrrd`] |
//! | DICOM series (a folder, `FOLDER#N`, one file) | yes | no | [`dicom`] |
//! | TIFF stacks `.tif`, `.tiff` | yes | no | [`tiff`] |
//! | folders of numbered PNG/TIFF images | yes | no | [`folder`] |
//! | raw (explicit dims, type, byte order, offset) | yes | yes | [`raw`] |
//! | PNG cross-sections | no | yes | [`png_out`] |
//!
//! Inputs that are folders (a DICOM series, an image folder) go through the
//! same [`probe_path`], [`read_path`] and [`open_source`] as files. A folder
//! holding several DICOM series is named `FOLDER#N` (1-based index) or
//! `FOLDER#ID` (the opaque id [`dicom::list_series`] reports).
//!
//! The output format follows the file extension ([`OutputFormat::for_path`]).
//! Writes are atomic: temporary file, fsync, rename. Spacing, origin,
//! orientation and value scaling travel with the volume
//! ([`volstream_volume::Metadata`]) into every output that can hold them.

pub mod dicom;
mod error;
pub mod file_source;
pub mod folder;
pub mod nifti;
pub mod nrrd;
pub mod png_out;
pub mod raw;
pub mod slabs;
pub mod tiff;
mod util;
pub mod vol;

pub use error::{FormatError, Result};
pub use file_source::{Decoded, FileSource, Spill, SpillNotice};
pub use raw::{Endian, RawSpec};
pub use slabs::SlabWriter;
pub use util::natural_cmp;
pub use vol::{V2Reader, VolFlavor, VolHeader};

use std::io::Read;
use std::path::{Path, PathBuf};
use volstream_volume::{Dims, Metadata, Volume, VoxelSource, VoxelType};

/// The file formats volstream reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FileFormat {
    /// SDSC VisTools VOL.
    Vol,
    /// NIfTI-1 or NIfTI-2.
    Nifti,
    /// Headerless raw voxels.
    Raw,
    /// NRRD, attached or detached.
    Nrrd,
    /// A DICOM series (a folder or a file).
    Dicom,
    /// A TIFF stack.
    Tiff,
    /// A folder of numbered 2-D images.
    ImageFolder,
}

impl FileFormat {
    /// The name used in `info --json`.
    pub const fn name(self) -> &'static str {
        match self {
            FileFormat::Vol => "vol",
            FileFormat::Nifti => "nifti",
            FileFormat::Raw => "raw",
            FileFormat::Nrrd => "nrrd",
            FileFormat::Dicom => "dicom",
            FileFormat::Tiff => "tiff",
            FileFormat::ImageFolder => "image-folder",
        }
    }
}

/// What a file's header says, without reading the voxels.
#[derive(Clone, Debug, PartialEq)]
pub struct FileInfo {
    /// The format.
    pub format: FileFormat,
    /// `"v1"` or `"v2"` for VOL, `"attached"` or `"detached"` for NRRD,
    /// `"series"` (a folder) or `"file"` for DICOM.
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
    /// The value scaling (NIfTI `scl_slope`, `scl_inter`; DICOM
    /// RescaleSlope, RescaleIntercept; NRRD's volstream keys) when it is not
    /// the identity: kept as metadata, never applied.
    pub scaling: Option<(f64, f64)>,
    /// Size of the file in bytes (of all files, for folders).
    pub file_bytes: u64,
    /// Orientation, scaling and the other metadata the volume will carry.
    pub metadata: Metadata,
    /// For DICOM: the series facts (never a patient attribute or a UID).
    pub dicom: Option<DicomSummary>,
    /// 1 or 2 for NIfTI.
    pub nifti_version: Option<u8>,
}

/// The de-identified facts of a DICOM series in [`FileInfo`].
#[derive(Clone, Debug, PartialEq)]
pub struct DicomSummary {
    /// Series in the folder.
    pub series_count: usize,
    /// The 1-based index of this series.
    pub series_index: usize,
    /// The opaque series id (a hash of the SeriesInstanceUID).
    pub series_id: String,
    /// Modality (`CT`, `MR`, ...).
    pub modality: Option<String>,
    /// Files of the series.
    pub files: usize,
    /// Images (frames) of the series.
    pub images: usize,
    /// Transfer syntaxes, by name.
    pub transfer_syntaxes: Vec<String>,
    /// PhotometricInterpretation.
    pub photometric: String,
    /// True when per-slice rescales were applied to the values.
    pub rescaled: bool,
}

fn sniff(path: &Path) -> Result<[u8; 132]> {
    let mut f = std::fs::File::open(path)?;
    let mut b = [0u8; 132];
    let mut n = 0;
    while n < b.len() {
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
    let (base, selector) = dicom::split_selector(path);
    let meta = std::fs::metadata(&base)?;
    if meta.is_dir() {
        if selector.is_some() || dicom::is_dicom_folder(&base) {
            return Ok(FileFormat::Dicom);
        }
        return Ok(FileFormat::ImageFolder);
    }
    if selector.is_some() {
        return Err(FormatError::Usage(
            "a series selector (#N or #ID) applies to a DICOM folder, not to a file".into(),
        ));
    }
    let magic = sniff(path)?;
    let name = path.to_string_lossy().to_ascii_lowercase();
    if magic.starts_with(b"VOL") || magic.starts_with(b"#VOLC") {
        return Ok(FileFormat::Vol);
    }
    if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        return Ok(FileFormat::Nifti);
    }
    if [348i32, 540]
        .iter()
        .any(|n| magic[..4] == n.to_le_bytes() || magic[..4] == n.to_be_bytes())
    {
        return Ok(FileFormat::Nifti);
    }
    if magic.starts_with(b"NRRD") || name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        return Ok(FileFormat::Nrrd);
    }
    if [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"]
        .iter()
        .any(|m| magic.starts_with(*m))
        || name.ends_with(".tif")
        || name.ends_with(".tiff")
    {
        return Ok(FileFormat::Tiff);
    }
    if &magic[128..132] == b"DICM" || name.ends_with(".dcm") {
        return Ok(FileFormat::Dicom);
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
        "unrecognised format: not VOL, NIfTI, NRRD, TIFF or DICOM (by magic or extension)".into(),
    ))
}

fn folder_bytes(files: &[PathBuf]) -> u64 {
    files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum()
}

fn summary(h: &dicom::DicomHeader) -> DicomSummary {
    DicomSummary {
        series_count: h.series_count,
        series_index: h.series.index,
        series_id: h.series.id.clone(),
        modality: h.series.modality.clone(),
        files: h.series.files,
        images: h.series.images,
        transfer_syntaxes: h.series.transfer_syntaxes.clone(),
        photometric: h.series.photometric.clone(),
        rescaled: h.stack.rescaled,
    }
}

/// Reads only the header of a file and describes it.
///
/// # Errors
/// I/O errors or a header that does not parse.
pub fn probe_path(path: &Path, raw: Option<&RawSpec>) -> Result<FileInfo> {
    let format = detect(path, raw)?;
    let file_bytes = match format {
        FileFormat::Dicom | FileFormat::ImageFolder => 0,
        _ => std::fs::metadata(path)?.len(),
    };
    let info = |dims, voxel, spacing, origin, metadata: Metadata| FileInfo {
        format,
        variant: None,
        flavor: None,
        dims,
        voxel,
        spacing,
        origin,
        chunk: None,
        scaling: metadata.scaling.map(|s| (s.slope, s.inter)),
        file_bytes,
        metadata,
        dicom: None,
        nifti_version: None,
    };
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
                metadata: Metadata::default(),
                dicom: None,
                nifti_version: None,
            }
        }
        FileFormat::Nifti => {
            let h = nifti::probe(path)?;
            FileInfo {
                nifti_version: Some(h.version),
                ..info(h.dims, h.voxel, h.spacing, h.origin, h.metadata)
            }
        }
        FileFormat::Raw => {
            let spec = raw.ok_or_else(|| FormatError::Usage("raw needs a spec".into()))?;
            info(spec.dims, spec.voxel, None, None, Metadata::default())
        }
        FileFormat::Nrrd => {
            let h = nrrd::probe(path)?;
            FileInfo {
                variant: Some(if h.data_file.is_some() {
                    "detached"
                } else {
                    "attached"
                }),
                ..info(h.dims, h.voxel, h.spacing, h.origin, h.metadata)
            }
        }
        FileFormat::Tiff => {
            let h = tiff::probe(path)?;
            let meta = Metadata {
                opaque_rgb: h.rgb,
                ..Metadata::default()
            };
            info(h.dims, h.voxel, h.spacing, None, meta)
        }
        FileFormat::ImageFolder => {
            let h = folder::probe(path)?;
            let meta = Metadata {
                opaque_rgb: h.rgb,
                ..Metadata::default()
            };
            FileInfo {
                file_bytes: folder_bytes(&h.files),
                ..info(h.dims, h.voxel, None, None, meta)
            }
        }
        FileFormat::Dicom => {
            let h = dicom::probe(path)?;
            let s = &h.stack;
            FileInfo {
                variant: Some(if dicom::split_selector(path).0.is_dir() {
                    "series"
                } else {
                    "file"
                }),
                file_bytes: h.series.bytes,
                dicom: Some(summary(&h)),
                ..info(s.dims, s.voxel, Some(s.spacing), s.origin, h.metadata())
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
        FileFormat::Nrrd => Ok(nrrd::read(path)?.0),
        FileFormat::Dicom => Ok(dicom::read(path)?.0),
        FileFormat::Tiff => Ok(tiff::read(path)?.0),
        FileFormat::ImageFolder => Ok(folder::read(path)?.0),
    }
}

/// Opens a volume for box-by-box reading. Files whose voxels lie
/// uncompressed are read a box at a time with positioned reads, never
/// whole: VOL V2 (chunk by chunk), raw files, uncompressed NIfTI (`.nii`),
/// raw-encoded NRRD and uncompressed TIFF stacks ([`FileSource`]).
/// Gzip-compressed NIfTI and NRRD, TIFF stacks of compressed pages and
/// DICOM series are decoded into memory, or, above [`Spill::DEFAULT_ABOVE`]
/// bytes of voxels, into a temporary file read box by box
/// ([`open_source_with`] chooses the threshold and the folder); so are
/// image folders, image by image. The other formats (text NRRD, VOL V1)
/// are read into memory.
///
/// # Errors
/// I/O errors or an invalid file.
pub fn open_source(path: &Path, raw: Option<&RawSpec>) -> Result<Box<dyn VoxelSource + Send>> {
    open_source_with(path, raw, &Spill::default())
}

/// [`open_source`] with the given [`Spill`] policy for volumes that cannot
/// be read in place.
///
/// # Errors
/// As [`open_source`]; also a temporary file that cannot be written.
pub fn open_source_with(
    path: &Path,
    raw: Option<&RawSpec>,
    spill: &Spill,
) -> Result<Box<dyn VoxelSource + Send>> {
    match detect(path, raw)? {
        FileFormat::Vol => {
            if let VolHeader::V2(_) = vol::probe(path)? {
                return Ok(Box::new(V2Reader::open(path)?));
            }
        }
        FileFormat::Raw => {
            let spec = raw.expect("detect returns Raw only with a spec");
            return Ok(Box::new(raw::file_source(path, spec)?));
        }
        FileFormat::Nifti => {
            if let Some(source) = nifti::file_source(path)? {
                return Ok(Box::new(source));
            }
            if let Some(source) = nifti::spilled_source(path, spill)? {
                return Ok(Box::new(source));
            }
        }
        FileFormat::Nrrd => {
            if let Some(source) = nrrd::file_source(path)? {
                return Ok(Box::new(source));
            }
            if let Some(source) = nrrd::spilled_source(path, spill)? {
                return Ok(Box::new(source));
            }
        }
        FileFormat::Tiff => {
            if let Some(source) = tiff::file_source(path)? {
                return Ok(Box::new(source));
            }
            return Ok(tiff::decoded_source(path, spill)?.into_source());
        }
        FileFormat::Dicom => return Ok(dicom::open(path, spill)?.into_source()),
        FileFormat::ImageFolder => return Ok(folder::decoded_source(path, spill)?.into_source()),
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
    /// `.nrrd` (attached, gzip) or `.nhdr` (detached header plus `NAME.raw`).
    Nrrd {
        /// Detached header.
        detached: bool,
    },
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
            "nrrd" => Ok(OutputFormat::Nrrd { detached: false }),
            "nhdr" => Ok(OutputFormat::Nrrd { detached: true }),
            e => VolFlavor::from_extension(e).map(OutputFormat::Vol).ok_or_else(|| {
                FormatError::Usage(format!(
                    "cannot tell the output format from {:?}: use .vols, .volb, .volc, .nii, .nii.gz, .nrrd, .nhdr or .raw",
                    path.file_name().unwrap_or_default()
                ))
            }),
        }
    }

    /// The voxel types this format holds exactly.
    pub fn holds(self, voxel: VoxelType) -> bool {
        match self {
            OutputFormat::Vol(f) => f.voxel() == voxel,
            OutputFormat::Nifti { .. } | OutputFormat::Raw | OutputFormat::Nrrd { .. } => true,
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
        OutputFormat::Nrrd { detached: false } => nrrd::write(vol, path),
        OutputFormat::Nrrd { detached: true } => nrrd::write_detached(vol, path),
    }
}
