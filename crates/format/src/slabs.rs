//! Writing a volume slab by slab along z, so that a volume larger than
//! memory can be written from a source that produces it in parts (a store
//! decoded slab by slab).
//!
//! The header comes from the first slab (voxel type, spacing, origin,
//! orientation, scaling: a slab's placement is its first plane's) with the
//! whole volume's extents; the voxels of each slab follow in order. The
//! file is written like every output here: a temporary file in the same
//! folder, fsync, rename, and nothing left behind when the writer is
//! dropped unfinished or fails.
//!
//! Raw, NIfTI (`.nii`, `.nii.gz`) and NRRD (`.nrrd`, `.nhdr` + `.raw`)
//! stream. VOL files narrow to their format's voxel type, and colour
//! voxels in NIfTI and NRRD are written as RGB only when every alpha is
//! opaque: both need the whole volume first, so [`SlabWriter::create`]
//! says so and the caller writes the whole volume.

use crate::error::{FormatError, Result};
use crate::nrrd::Encoding;
use crate::OutputFormat;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use volstream_volume::{Dims, Volume, VoxelType};

/// Where the bytes go.
enum Out {
    Plain(BufWriter<File>),
    Gzip(flate2::write::GzEncoder<BufWriter<File>>),
}

impl Out {
    fn writer(&mut self) -> &mut dyn Write {
        match self {
            Out::Plain(w) => w,
            Out::Gzip(w) => w,
        }
    }
}

/// A volume file written slab by slab; see the module docs.
pub struct SlabWriter {
    path: PathBuf,
    format: OutputFormat,
    dims: Dims,
    voxel: VoxelType,
    /// The temporary file (the data file of a detached NRRD).
    tmp: tempfile::NamedTempFile,
    out: Option<Out>,
    /// Planes written so far.
    planes: usize,
    /// The detached NRRD header, known from the first slab.
    nhdr: Option<String>,
}

impl SlabWriter {
    /// A writer of a `dims` volume of `voxel` voxels to `path`, in the
    /// format its extension names; `None` where that format needs the
    /// whole volume first (see the module docs). The temporary file is
    /// made here, beside the output.
    ///
    /// # Errors
    /// [`FormatError::Usage`] for an extension no format has.
    pub fn create(path: &Path, dims: Dims, voxel: VoxelType) -> Result<Option<SlabWriter>> {
        let format = OutputFormat::for_path(path)?;
        let streams = match format {
            OutputFormat::Vol(_) => false,
            OutputFormat::Raw => true,
            OutputFormat::Nifti { .. } | OutputFormat::Nrrd { .. } => {
                !matches!(voxel, VoxelType::Rgba8 | VoxelType::Rgbab64)
            }
        };
        if !streams {
            return Ok(None);
        }
        let target = match format {
            OutputFormat::Nrrd { detached: true } => crate::nrrd::detached_data_file(path)?.0,
            _ => path.to_path_buf(),
        };
        Ok(Some(SlabWriter {
            path: path.to_path_buf(),
            format,
            dims,
            tmp: crate::vol::temp_beside(&target)?,
            voxel,
            out: None,
            planes: 0,
            nhdr: None,
        }))
    }

    /// Appends the next slab: its x and y extents and voxel type must be
    /// the volume's, and it must not run past the volume's last plane.
    ///
    /// # Errors
    /// [`FormatError::Usage`] for a slab that does not fit; I/O errors.
    pub fn write_slab(&mut self, slab: &Volume) -> Result<()> {
        let d = slab.dims();
        if d.x != self.dims.x || d.y != self.dims.y || self.planes + d.z > self.dims.z {
            return Err(FormatError::Usage(format!(
                "{}: a slab of {d} does not fit at plane {} of a {} volume",
                self.path.display(),
                self.planes,
                self.dims
            )));
        }
        if slab.voxel() != self.voxel {
            return Err(FormatError::Usage(format!(
                "{}: a slab of {} voxels in a {} volume",
                self.path.display(),
                slab.voxel(),
                self.voxel
            )));
        }
        if self.out.is_none() {
            self.out = Some(self.start(slab)?);
        }
        if let Some(out) = self.out.as_mut() {
            out.writer().write_all(slab.data())?;
        }
        self.planes += d.z;
        Ok(())
    }

    /// The header from the first slab, and the stream that follows it.
    fn start(&mut self, first: &Volume) -> Result<Out> {
        let file = BufWriter::new(self.tmp.as_file().try_clone()?);
        let gzip = |w| flate2::write::GzEncoder::new(w, flate2::Compression::new(6));
        Ok(match self.format {
            OutputFormat::Raw | OutputFormat::Vol(_) => Out::Plain(file),
            OutputFormat::Nifti { gz } => {
                let header = crate::nifti::header_for(first, self.dims)?;
                let mut out = if gz {
                    Out::Gzip(gzip(file))
                } else {
                    Out::Plain(file)
                };
                out.writer().write_all(&header)?;
                out
            }
            OutputFormat::Nrrd { detached: false } => {
                let header = crate::nrrd::header_text_for(first, self.dims, Encoding::Gzip, None)?;
                let mut file = file;
                file.write_all(header.as_bytes())?;
                file.write_all(b"\n")?;
                Out::Gzip(gzip(file))
            }
            OutputFormat::Nrrd { detached: true } => {
                let (_, name) = crate::nrrd::detached_data_file(&self.path)?;
                self.nhdr = Some(crate::nrrd::header_text_for(
                    first,
                    self.dims,
                    Encoding::Raw,
                    Some(&name),
                )?);
                Out::Plain(file)
            }
        })
    }

    /// Finishes the file once every plane is written: flush, fsync, rename
    /// (a detached NRRD: its data file, then its header).
    ///
    /// # Errors
    /// [`FormatError::Usage`] when planes are missing; I/O errors.
    pub fn finish(mut self) -> Result<()> {
        if self.planes != self.dims.z {
            return Err(FormatError::Usage(format!(
                "{}: {} of {} planes written",
                self.path.display(),
                self.planes,
                self.dims.z
            )));
        }
        let file = match self.out.take() {
            Some(Out::Plain(w)) => w
                .into_inner()
                .map_err(|e| FormatError::Io(e.into_error()))?,
            Some(Out::Gzip(w)) => w
                .finish()?
                .into_inner()
                .map_err(|e| FormatError::Io(e.into_error()))?,
            None => self.tmp.as_file().try_clone()?,
        };
        file.sync_all()?;
        match self.nhdr.take() {
            Some(header) => {
                let (data_path, _) = crate::nrrd::detached_data_file(&self.path)?;
                self.tmp
                    .persist(&data_path)
                    .map_err(|e| FormatError::Io(e.error))?;
                crate::vol::write_atomic(&self.path, header.as_bytes())
            }
            None => {
                self.tmp
                    .persist(&self.path)
                    .map_err(|e| FormatError::Io(e.error))?;
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use volstream_volume::{Orientation, Space};

    fn volume(dims: Dims, voxel: VoxelType) -> Volume {
        let n = dims.byte_len(voxel).unwrap();
        let data: Vec<u8> = (0..n).map(|i| (i * 7 % 253) as u8).collect();
        let mut v = Volume::new(dims, voxel, data)
            .unwrap()
            .with_spacing(Some([0.7, 0.8, 2.5]))
            .with_origin(Some([-10.0, 4.0, 31.0]));
        v.metadata_mut().orientation = Some(Orientation::identity(Space::Lps));
        v
    }

    /// Slab `z0..z1` of `v` as its own volume, placed as a decoded slab is.
    fn slab(v: &Volume, z0: usize, z1: usize) -> Volume {
        let d = v.dims();
        let plane = d.x * d.y * v.voxel().bytes_per_voxel();
        let mut s = Volume::new(
            Dims::new(d.x, d.y, z1 - z0),
            v.voxel(),
            v.data()[z0 * plane..z1 * plane].to_vec(),
        )
        .unwrap()
        .with_spacing(v.spacing());
        *s.metadata_mut() = *v.metadata();
        // Only the first slab's placement is read; it is the volume's.
        s.with_origin(if z0 == 0 { v.origin() } else { None })
    }

    fn gunzip(b: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        std::io::Read::read_to_end(&mut flate2::read::MultiGzDecoder::new(b), &mut out).unwrap();
        out
    }

    /// Every streaming format writes, slab by slab, the file the
    /// whole-volume writer writes (gzip compared decompressed).
    #[test]
    fn slabs_write_what_the_whole_volume_writes() {
        let tmp = tempfile::tempdir().unwrap();
        for voxel in [
            VoxelType::U8,
            VoxelType::I16,
            VoxelType::F32,
            VoxelType::U32,
        ] {
            let v = volume(Dims::new(7, 5, 11), voxel);
            for name in ["a.raw", "a.nii", "a.nii.gz", "a.nrrd", "a.nhdr"] {
                let whole = tmp.path().join(format!("whole-{name}"));
                crate::write_path(&v, &whole, None).unwrap();
                for planes in [1, 4, 11] {
                    let part = tmp.path().join(format!("part-{planes}-{name}"));
                    let mut w = SlabWriter::create(&part, v.dims(), voxel).unwrap().unwrap();
                    let mut z = 0;
                    while z < 11 {
                        let z1 = (z + planes).min(11);
                        w.write_slab(&slab(&v, z, z1)).unwrap();
                        z = z1;
                    }
                    w.finish().unwrap();
                    let (a, b) = (
                        std::fs::read(&whole).unwrap(),
                        std::fs::read(&part).unwrap(),
                    );
                    if name == "a.nii.gz" {
                        assert_eq!(gunzip(&a), gunzip(&b), "{voxel:?} {name} {planes}");
                    } else if name == "a.nrrd" {
                        let cut = |x: &[u8]| x.windows(2).position(|w| w == b"\n\n").unwrap() + 2;
                        assert_eq!(a[..cut(&a)], b[..cut(&b)], "{voxel:?} {name} header");
                        assert_eq!(gunzip(&a[cut(&a)..]), gunzip(&b[cut(&b)..]));
                    } else if name == "a.nhdr" {
                        // The same header but for the data file's name.
                        let b = String::from_utf8(b).unwrap();
                        let b = b.replace(&format!("part-{planes}-a.raw"), "whole-a.raw");
                        assert_eq!(a, b.as_bytes(), "{voxel:?} {name} {planes}");
                    } else {
                        assert_eq!(a, b, "{voxel:?} {name} {planes}");
                    }
                    if name == "a.nhdr" {
                        let data = |p: &Path| std::fs::read(p.with_extension("raw")).unwrap();
                        assert_eq!(data(&whole), data(&part), "{voxel:?} nhdr data");
                    }
                }
            }
        }
        // Only the finished files are there: no temporary file is left.
        let stray = std::fs::read_dir(tmp.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .count();
        assert_eq!(stray, 0);
    }

    #[test]
    fn unfinished_or_misfit_slabs_leave_nothing() {
        let tmp = tempfile::tempdir().unwrap();
        let v = volume(Dims::new(4, 3, 6), VoxelType::U16);
        let path = tmp.path().join("out.nii");
        let mut w = SlabWriter::create(&path, v.dims(), VoxelType::U16)
            .unwrap()
            .unwrap();
        w.write_slab(&slab(&v, 0, 4)).unwrap();
        let err = w.write_slab(&slab(&v, 0, 4)).unwrap_err().to_string();
        assert!(err.contains("does not fit at plane 4"), "{err}");
        let as_i16 = Volume::new(Dims::new(4, 3, 1), VoxelType::I16, vec![0; 24]).unwrap();
        let err = w.write_slab(&as_i16).unwrap_err().to_string();
        assert!(
            err.contains("a slab of i16 voxels in a u16 volume"),
            "{err}"
        );
        let err = w.finish().unwrap_err().to_string();
        assert!(err.contains("4 of 6 planes written"), "{err}");
        let mut w = SlabWriter::create(&path, v.dims(), VoxelType::U16)
            .unwrap()
            .unwrap();
        w.write_slab(&slab(&v, 0, 2)).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
        // Formats that need the whole volume say so.
        for (name, voxel) in [("a.vols", VoxelType::U8), ("a.nii", VoxelType::Rgba8)] {
            let p = tmp.path().join(name);
            assert!(SlabWriter::create(&p, v.dims(), voxel).unwrap().is_none());
        }
    }
}
