//! Builders of test inputs: DICOM files (dicom-object writes them), the
//! shared data folder.
#![allow(dead_code, missing_docs)]

use dicom_core::value::{DataSetSequence, PixelFragmentSequence, Value};
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::tags;
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};
use std::path::PathBuf;

pub const EXPLICIT_LE: &str = "1.2.840.10008.1.2.1";
pub const IMPLICIT_LE: &str = "1.2.840.10008.1.2";
pub const EXPLICIT_BE: &str = "1.2.840.10008.1.2.2";
pub const DEFLATED: &str = "1.2.840.10008.1.2.1.99";
pub const RLE: &str = "1.2.840.10008.1.2.5";

/// The patient-identifying values the generated files carry (and that must
/// never come out of volstream).
pub const PATIENT_NAME: &str = "Testperson^Identifiable";
pub const PATIENT_ID: &str = "PID-99887766";
pub const INSTITUTION: &str = "Hospital Of Secret Names";

/// One DICOM image (or multi-frame file) to write.
#[derive(Clone, Debug)]
pub struct Slice {
    pub rows: u16,
    pub columns: u16,
    pub bits_allocated: u16,
    pub bits_stored: u16,
    pub signed: bool,
    pub samples: u16,
    pub position: Option<[f64; 3]>,
    pub orientation: Option<[f64; 6]>,
    pub spacing: Option<[f64; 2]>,
    pub thickness: Option<f64>,
    pub series: String,
    pub instance: i32,
    pub rescale: Option<(f64, f64)>,
    pub ts: &'static str,
    /// Samples, little-endian, all frames.
    pub pixels: Vec<u8>,
    /// Enhanced multi-frame: one position per frame.
    pub frames: Option<Vec<[f64; 3]>>,
    /// Legacy multi-frame: the frame count (positions from thickness).
    pub legacy_frames: Option<u32>,
    pub modality: &'static str,
}

impl Slice {
    /// A 3x2 u16 (12 bits stored) axial slice at z.
    pub fn new(series: &str, z: f64, seed: u16) -> Self {
        let pixels = (0..6u16)
            .flat_map(|i| ((seed * 37 + i * 101) % 4096).to_le_bytes())
            .collect();
        Slice {
            rows: 2,
            columns: 3,
            bits_allocated: 16,
            bits_stored: 12,
            signed: false,
            samples: 1,
            position: Some([-20.0, 10.0, z]),
            orientation: Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            spacing: Some([0.8, 0.6]),
            thickness: Some(2.5),
            series: series.into(),
            instance: seed as i32,
            rescale: None,
            ts: EXPLICIT_LE,
            pixels,
            frames: None,
            legacy_frames: None,
            modality: "MR",
        }
    }

    pub fn bytes(&self) -> Vec<u8> {
        let mut o = InMemDicomObject::new_empty();
        let ds = |v: &[f64]| {
            PrimitiveValue::from(
                v.iter()
                    .map(|x| format!("{x}"))
                    .collect::<Vec<_>>()
                    .join("\\"),
            )
        };
        let uid = format!("2.25.{}{}", self.instance, self.series.len() * 7 + 1000);
        o.put(DataElement::new(
            tags::SOP_CLASS_UID,
            VR::UI,
            PrimitiveValue::from("1.2.840.10008.5.1.4.1.1.4"),
        ));
        o.put(DataElement::new(
            tags::SOP_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(uid.as_str()),
        ));
        o.put(DataElement::new(
            tags::STUDY_DATE,
            VR::DA,
            PrimitiveValue::from("19700101"),
        ));
        o.put(DataElement::new(
            tags::MODALITY,
            VR::CS,
            PrimitiveValue::from(self.modality),
        ));
        o.put(DataElement::new(
            tags::INSTITUTION_NAME,
            VR::LO,
            PrimitiveValue::from(INSTITUTION),
        ));
        o.put(DataElement::new(
            tags::PATIENT_NAME,
            VR::PN,
            PrimitiveValue::from(PATIENT_NAME),
        ));
        o.put(DataElement::new(
            tags::PATIENT_ID,
            VR::LO,
            PrimitiveValue::from(PATIENT_ID),
        ));
        o.put(DataElement::new(
            tags::PATIENT_BIRTH_DATE,
            VR::DA,
            PrimitiveValue::from("19450317"),
        ));
        o.put(DataElement::new(
            tags::STUDY_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from("2.25.4242"),
        ));
        o.put(DataElement::new(
            tags::SERIES_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(self.series.as_str()),
        ));
        o.put(DataElement::new(
            tags::INSTANCE_NUMBER,
            VR::IS,
            PrimitiveValue::from(self.instance.to_string()),
        ));
        if let Some(p) = self.position {
            o.put(DataElement::new(
                tags::IMAGE_POSITION_PATIENT,
                VR::DS,
                ds(&p),
            ));
        }
        if let Some(r) = self.orientation {
            o.put(DataElement::new(
                tags::IMAGE_ORIENTATION_PATIENT,
                VR::DS,
                ds(&r),
            ));
        }
        if let Some(s) = self.spacing {
            o.put(DataElement::new(tags::PIXEL_SPACING, VR::DS, ds(&s)));
        }
        if let Some(t) = self.thickness {
            o.put(DataElement::new(tags::SLICE_THICKNESS, VR::DS, ds(&[t])));
        }
        if let Some((s, i)) = self.rescale {
            o.put(DataElement::new(tags::RESCALE_SLOPE, VR::DS, ds(&[s])));
            o.put(DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, ds(&[i])));
        }
        o.put(DataElement::new(
            tags::SAMPLES_PER_PIXEL,
            VR::US,
            PrimitiveValue::from(self.samples),
        ));
        let pi = if self.samples == 3 {
            "RGB"
        } else {
            "MONOCHROME2"
        };
        o.put(DataElement::new(
            tags::PHOTOMETRIC_INTERPRETATION,
            VR::CS,
            PrimitiveValue::from(pi),
        ));
        if self.samples == 3 {
            o.put(DataElement::new(
                tags::PLANAR_CONFIGURATION,
                VR::US,
                PrimitiveValue::from(0u16),
            ));
        }
        o.put(DataElement::new(
            tags::ROWS,
            VR::US,
            PrimitiveValue::from(self.rows),
        ));
        o.put(DataElement::new(
            tags::COLUMNS,
            VR::US,
            PrimitiveValue::from(self.columns),
        ));
        o.put(DataElement::new(
            tags::BITS_ALLOCATED,
            VR::US,
            PrimitiveValue::from(self.bits_allocated),
        ));
        o.put(DataElement::new(
            tags::BITS_STORED,
            VR::US,
            PrimitiveValue::from(self.bits_stored),
        ));
        o.put(DataElement::new(
            tags::HIGH_BIT,
            VR::US,
            PrimitiveValue::from(self.bits_stored - 1),
        ));
        o.put(DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(u16::from(self.signed)),
        ));
        let nframes = self
            .frames
            .as_ref()
            .map(|f| f.len() as u32)
            .or(self.legacy_frames);
        if let Some(n) = nframes {
            o.put(DataElement::new(
                tags::NUMBER_OF_FRAMES,
                VR::IS,
                PrimitiveValue::from(n.to_string()),
            ));
        }
        if let Some(frames) = &self.frames {
            let mut shared = InMemDicomObject::new_empty();
            let mut po = InMemDicomObject::new_empty();
            po.put(DataElement::new(
                tags::IMAGE_ORIENTATION_PATIENT,
                VR::DS,
                ds(&self.orientation.unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])),
            ));
            let mut pm = InMemDicomObject::new_empty();
            pm.put(DataElement::new(
                tags::PIXEL_SPACING,
                VR::DS,
                ds(&self.spacing.unwrap_or([1.0, 1.0])),
            ));
            shared.put(DataElement::new(
                tags::PLANE_ORIENTATION_SEQUENCE,
                VR::SQ,
                Value::from(DataSetSequence::from(vec![po])),
            ));
            shared.put(DataElement::new(
                tags::PIXEL_MEASURES_SEQUENCE,
                VR::SQ,
                Value::from(DataSetSequence::from(vec![pm])),
            ));
            o.put(DataElement::new(
                tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE,
                VR::SQ,
                Value::from(DataSetSequence::from(vec![shared])),
            ));
            let per: Vec<InMemDicomObject> = frames
                .iter()
                .map(|p| {
                    let mut pp = InMemDicomObject::new_empty();
                    pp.put(DataElement::new(
                        tags::IMAGE_POSITION_PATIENT,
                        VR::DS,
                        ds(p),
                    ));
                    let mut f = InMemDicomObject::new_empty();
                    f.put(DataElement::new(
                        tags::PLANE_POSITION_SEQUENCE,
                        VR::SQ,
                        Value::from(DataSetSequence::from(vec![pp])),
                    ));
                    f
                })
                .collect();
            o.put(DataElement::new(
                tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE,
                VR::SQ,
                Value::from(DataSetSequence::from(per)),
            ));
        }
        if self.ts == RLE {
            let frame = usize::from(self.rows) * usize::from(self.columns);
            let sb = usize::from(self.bits_allocated / 8) * usize::from(self.samples);
            let fragments: Vec<Vec<u8>> = self
                .pixels
                .chunks(frame * sb)
                .map(|f| {
                    rle_frame(
                        f,
                        usize::from(self.bits_allocated / 8),
                        usize::from(self.samples),
                    )
                })
                .collect();
            o.put(DataElement::new(
                tags::PIXEL_DATA,
                VR::OB,
                Value::PixelSequence(PixelFragmentSequence::new(Vec::<u32>::new(), fragments)),
            ));
        } else if self.bits_allocated == 8 {
            o.put(DataElement::new(
                tags::PIXEL_DATA,
                VR::OB,
                PrimitiveValue::from(self.pixels.clone()),
            ));
        } else {
            let words: Vec<u16> = self
                .pixels
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            o.put(DataElement::new(
                tags::PIXEL_DATA,
                VR::OW,
                PrimitiveValue::U16(words.into()),
            ));
        }
        let file = o
            .with_meta(
                FileMetaTableBuilder::new()
                    .transfer_syntax(self.ts)
                    .media_storage_sop_class_uid("1.2.840.10008.5.1.4.1.1.4")
                    .media_storage_sop_instance_uid(uid.as_str()),
            )
            .unwrap();
        let mut out = Vec::new();
        file.write_all(&mut out).unwrap();
        out
    }
}

/// RLE Lossless encoding of one frame (literal runs only): one segment per
/// byte plane, most significant byte first.
fn rle_frame(frame: &[u8], bytes: usize, samples: usize) -> Vec<u8> {
    let planes = bytes * samples;
    let n = frame.len() / planes;
    let mut segments = Vec::new();
    for s in 0..samples {
        for b in (0..bytes).rev() {
            let plane: Vec<u8> = (0..n)
                .map(|i| frame[(i * samples + s) * bytes + b])
                .collect();
            let mut seg = Vec::new();
            for run in plane.chunks(128) {
                seg.push((run.len() - 1) as u8);
                seg.extend_from_slice(run);
            }
            if seg.len() % 2 == 1 {
                seg.push(0x80); // no-op
            }
            segments.push(seg);
        }
    }
    let mut out = vec![0u8; 64];
    out[0..4].copy_from_slice(&(segments.len() as u32).to_le_bytes());
    let mut offset = 64u32;
    for (i, seg) in segments.iter().enumerate() {
        out[4 + 4 * i..8 + 4 * i].copy_from_slice(&offset.to_le_bytes());
        offset += seg.len() as u32;
    }
    for seg in segments {
        out.extend_from_slice(&seg);
    }
    out
}

/// The shared data folder, or `None` (with a note) when it is absent.
pub fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("VOLSTREAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "note: shared data not found at {} (set VOLSTREAM_SHARED_DATA): skipped",
            dir.display()
        );
        None
    }
}
