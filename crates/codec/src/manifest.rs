//! The manifest: everything a reader needs besides the packet bytes.
//!
//! Serde types; `volstream-store` writes them as `manifest.json`.
//! [`Manifest::from_json`] reads one (version and checksum first) and
//! [`Manifest::validate`] checks that a manifest (perhaps from a damaged
//! or foreign file) is self-consistent before anything trusts it.

use crate::ctx::{CtxModel, MAG_MAX, MODEL_EXT_WEIGHTS, MODEL_MAG_WEIGHTS, MODEL_WEIGHTS};
use crate::geometry::{Geometry, PacketKey, PacketKind};
use crate::packet::{Codec, HEADER_LEN, TRAILER_LEN};
use volstream_volume::{Dims, VoxelType};

/// The value of [`Manifest::format`].
pub const FORMAT_NAME: &str = "volstream";
/// The manifest version this crate writes and reads: 2 since the packet
/// index became `packet_lengths` (version 1 listed full entries).
pub const MANIFEST_VERSION: u32 = 2;
/// Histogram bins.
pub const HISTOGRAM_BINS: usize = 256;

/// What the histogram counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HistogramSource {
    /// The voxel value (scalar types).
    Value,
    /// BT.601 luma of R, G, B (colour types; see
    /// [`crate::voxels::histogram_value`]).
    Luma,
}

/// A 256-bin histogram for transfer-function editing.
///
/// Bin of a value `v`: `floor((v - min) * 256 / (max - min + 1))`, so an
/// 8-bit volume spanning 0..=255 has one bin per value.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Histogram {
    /// What is counted.
    pub source: HistogramSource,
    /// Smallest counted value.
    pub min: f64,
    /// Largest counted value.
    pub max: f64,
    /// 256 counts; they add up to the voxel count.
    pub counts: Vec<u64>,
}

impl Histogram {
    /// The bin of value `v` (clamped to the range).
    pub fn bin(&self, v: f64) -> usize {
        let width = self.max - self.min + 1.0;
        (((v - self.min) * HISTOGRAM_BINS as f64 / width)
            .floor()
            .max(0.0) as usize)
            .min(HISTOGRAM_BINS - 1)
    }

    /// Rebins a table of counts indexed by `(value - offset) >> shift`
    /// (entry `i` counts the values `offset + (i << shift) ..
    /// offset + ((i + 1) << shift)`; the range covers whole entries).
    #[cfg(feature = "encode")]
    pub(crate) fn from_table(
        source: HistogramSource,
        table: &[u64],
        offset: i64,
        shift: u32,
    ) -> Histogram {
        let first = table.iter().position(|&c| c > 0);
        let last = table.iter().rposition(|&c| c > 0);
        let (Some(lo), Some(hi)) = (first, last) else {
            return Histogram {
                source,
                min: 0.0,
                max: 0.0,
                counts: vec![0; HISTOGRAM_BINS],
            };
        };
        let width = (hi - lo + 1) as u64;
        let mut counts = vec![0u64; HISTOGRAM_BINS];
        for (i, &c) in table.iter().enumerate().take(hi + 1).skip(lo) {
            counts[((i - lo) as u64 * HISTOGRAM_BINS as u64 / width) as usize] += c;
        }
        Histogram {
            source,
            min: ((lo as i64) << shift) as f64 + offset as f64,
            max: ((((hi as i64) + 1) << shift) - 1) as f64 + offset as f64,
            counts,
        }
    }
}

/// One packet of the index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PacketEntry {
    /// Level (`L` for coarse packets).
    pub level: u32,
    /// Coarse or detail.
    pub kind: PacketKind,
    /// Brick coordinates.
    pub brick: [u32; 3],
    /// Byte offset in `packets.bin`.
    pub offset: u64,
    /// Byte length (header, payload and CRC).
    pub length: u32,
}

impl PacketEntry {
    /// Its key.
    pub fn key(&self) -> PacketKey {
        PacketKey {
            kind: self.kind,
            level: self.level,
            brick: self.brick,
        }
    }
}

/// Codec 2's per-volume model ([`crate::ctx::CtxModel::from_flat`]).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CodecModel {
    /// The prediction weights, units of 1/256, class by class, subband by
    /// subband, feature by feature ([`MODEL_WEIGHTS`] numbers).
    pub pred: Vec<i16>,
    /// The magnitude-estimate weights, subband by subband
    /// ([`MODEL_MAG_WEIGHTS`] numbers, each at most [`MAG_MAX`]).
    pub mag: Vec<u32>,
    /// The extended prediction weights of parameter-2 packets, units of
    /// 1/256, class by class, subband by subband ([`MODEL_EXT_WEIGHTS`]
    /// numbers: 14 wide face weights, then 6 intra-cell weights, zero for
    /// subbands coded at or after the one predicted). Absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ext: Option<Vec<i16>>,
}

impl CodecModel {
    /// The manifest form of a model (`None` for the built-in weights,
    /// which need no field).
    pub fn from_model(model: &CtxModel) -> Option<CodecModel> {
        (!model.is_builtin()).then(|| CodecModel {
            pred: model.pred_flat(),
            mag: model.mag_flat(),
            ext: model.has_ext().then(|| model.ext_flat()),
        })
    }
}

/// The manifest of a coded volume (see `docs/codec.md` for every field).
///
/// In JSON the packet index is only the packets' lengths
/// (`packet_lengths`): their keys and offsets follow from the geometry and
/// the canonical order, and [`Manifest::packets`] is rebuilt from them on
/// reading.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "ManifestJson", into = "ManifestJson")]
pub struct Manifest {
    /// Always `"volstream"`.
    pub format: String,
    /// Manifest version, [`MANIFEST_VERSION`].
    pub version: u32,
    /// Level-0 dimensions.
    pub dims: Dims,
    /// Voxel type.
    pub voxel: VoxelType,
    /// Voxel spacing at level 0, where known.
    pub spacing: Option<[f64; 3]>,
    /// Position of voxel (0, 0, 0), where known.
    pub origin: Option<[f64; 3]>,
    /// Directions of the voxel axes in patient space (RAS or LPS), where
    /// the source says; absent otherwise (and in stores written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<volstream_volume::Orientation>,
    /// Number of levels `L`.
    pub levels: u32,
    /// Brick edge `B`.
    pub brick: u32,
    /// True when the coarse band is cut into bricks (more than 64³
    /// positions).
    pub coarse_split: bool,
    /// Codec id of every packet (1).
    pub codec: u8,
    /// Name of that codec.
    pub codec_name: String,
    /// Codec 2's prediction weights fitted to this volume (docs/codec.md
    /// section 5.3); absent when the packets use the built-in ones (and
    /// in stores written before the fit existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub codec_model: Option<CodecModel>,
    /// Smallest and largest component value (all components together).
    pub value_range: [f64; 2],
    /// Histogram of values (scalar) or luma (colour).
    pub histogram: Histogram,
    /// `bytes_per_level[k]`: bytes of the packets that produce level `k`
    /// from level `k + 1` (the detail packets of level `k + 1`), and for
    /// `k = L` the coarse packets. Level `T` in full needs
    /// `sum(bytes_per_level[T..=L])`.
    pub bytes_per_level: Vec<u64>,
    /// Bytes of the voxels in memory (`x * y * z * bytes_per_voxel`).
    pub original_bytes: u64,
    /// Bytes of all packets (the length of `packets.bin`).
    pub compressed_bytes: u64,
    /// Every packet, in the canonical order (coarse, then level `L` down
    /// to 1, bricks in raster order), laid back to back from offset 0.
    pub packets: Vec<PacketEntry>,
    /// CRC32C (8 hex digits) of the compact JSON of this manifest with
    /// this field empty; written and checked by `volstream-store`.
    #[serde(default)]
    pub checksum: String,
}

/// The JSON form of [`Manifest`]: the packet index as lengths only.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestJson {
    /// Always `"volstream"`.
    pub format: String,
    /// Manifest version, [`MANIFEST_VERSION`].
    pub version: u32,
    /// Level-0 dimensions.
    pub dims: Dims,
    /// Voxel type.
    pub voxel: VoxelType,
    /// Voxel spacing at level 0, where known.
    pub spacing: Option<[f64; 3]>,
    /// Position of voxel (0, 0, 0), where known.
    pub origin: Option<[f64; 3]>,
    /// Directions of the voxel axes in patient space (RAS or LPS), where
    /// the source says; absent otherwise (and in stores written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<volstream_volume::Orientation>,
    /// Number of levels `L`.
    pub levels: u32,
    /// Brick edge `B`.
    pub brick: u32,
    /// True when the coarse band is cut into bricks (more than 64³
    /// positions).
    pub coarse_split: bool,
    /// Codec id of every packet (1).
    pub codec: u8,
    /// Name of that codec.
    pub codec_name: String,
    /// Codec 2's prediction weights fitted to this volume (docs/codec.md
    /// section 5.3); absent when the packets use the built-in ones (and
    /// in stores written before the fit existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub codec_model: Option<CodecModel>,
    /// Smallest and largest component value (all components together).
    pub value_range: [f64; 2],
    /// Histogram of values (scalar) or luma (colour).
    pub histogram: Histogram,
    /// `bytes_per_level[k]`: bytes of the packets that produce level `k`
    /// from level `k + 1` (the detail packets of level `k + 1`), and for
    /// `k = L` the coarse packets. Level `T` in full needs
    /// `sum(bytes_per_level[T..=L])`.
    pub bytes_per_level: Vec<u64>,
    /// Bytes of the voxels in memory (`x * y * z * bytes_per_voxel`).
    pub original_bytes: u64,
    /// Bytes of all packets (the length of `packets.bin`).
    pub compressed_bytes: u64,
    /// The length of every packet, in the canonical order.
    pub packet_lengths: Vec<u32>,
    /// CRC32C (8 hex digits) of the compact JSON of this manifest with
    /// this field empty; written and checked by `volstream-store`.
    #[serde(default)]
    pub checksum: String,
}

impl From<Manifest> for ManifestJson {
    fn from(m: Manifest) -> Self {
        ManifestJson {
            format: m.format,
            version: m.version,
            dims: m.dims,
            voxel: m.voxel,
            spacing: m.spacing,
            origin: m.origin,
            orientation: m.orientation,
            levels: m.levels,
            brick: m.brick,
            coarse_split: m.coarse_split,
            codec: m.codec,
            codec_name: m.codec_name,
            codec_model: m.codec_model,
            value_range: m.value_range,
            histogram: m.histogram,
            bytes_per_level: m.bytes_per_level,
            original_bytes: m.original_bytes,
            compressed_bytes: m.compressed_bytes,
            packet_lengths: m.packets.iter().map(|p| p.length).collect(),
            checksum: m.checksum,
        }
    }
}

/// The packet index of geometry `g` whose packets, in the canonical order,
/// have `lengths`: keys from the geometry, offsets back to back from 0.
fn index_from_lengths(g: &Geometry, lengths: &[u32]) -> Vec<PacketEntry> {
    let mut offset = 0u64;
    g.keys()
        .into_iter()
        .zip(lengths)
        .map(|(k, &length)| {
            let e = PacketEntry {
                level: k.level,
                kind: k.kind,
                brick: k.brick,
                offset,
                length,
            };
            offset += u64::from(length);
            e
        })
        .collect()
}

impl TryFrom<ManifestJson> for Manifest {
    type Error = ManifestError;

    /// Rebuilds the packet index from the geometry, after checking that
    /// the geometry is valid and has as many packets as there are lengths
    /// (a hostile geometry may claim more packets than fit in memory).
    fn try_from(j: ManifestJson) -> Result<Self, ManifestError> {
        let g = Geometry::new(j.dims, j.voxel, Some(j.levels), j.brick)?;
        let count = g.packet_count();
        if count != j.packet_lengths.len() {
            return Err(ManifestError::Field {
                field: "packet_lengths",
                detail: format!(
                    "{} entries, the geometry has {count} packets",
                    j.packet_lengths.len()
                ),
            });
        }
        let packets = index_from_lengths(&g, &j.packet_lengths);
        Ok(Manifest {
            format: j.format,
            version: j.version,
            dims: j.dims,
            voxel: j.voxel,
            spacing: j.spacing,
            origin: j.origin,
            orientation: j.orientation,
            levels: j.levels,
            brick: j.brick,
            coarse_split: j.coarse_split,
            codec: j.codec,
            codec_name: j.codec_name,
            codec_model: j.codec_model,
            value_range: j.value_range,
            histogram: j.histogram,
            bytes_per_level: j.bytes_per_level,
            original_bytes: j.original_bytes,
            compressed_bytes: j.compressed_bytes,
            packets,
            checksum: j.checksum,
        })
    }
}

/// Errors of a manifest that does not describe a valid coded volume.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum ManifestError {
    /// Not a volstream manifest or another version.
    #[error(
        "manifest format {format:?} version {version} is not supported (this volstream reads \"volstream\" version {MANIFEST_VERSION}){}",
        version_hint(format, *version)
    )]
    Format {
        /// The format field.
        format: String,
        /// The version field.
        version: u32,
    },
    /// Geometry fields rejected.
    #[error("manifest geometry is invalid: {0}")]
    Geometry(#[from] crate::CodecError),
    /// A field that contradicts the others.
    #[error("manifest field {field} is inconsistent: {detail}")]
    Field {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// Not JSON, or not the fields of this version.
    #[error("manifest JSON is invalid: {0}")]
    Json(String),
    /// The `checksum` field does not match the rest.
    #[error("manifest checksum {stated:?} does not match its content ({computed})")]
    Checksum {
        /// The checksum field.
        stated: String,
        /// The checksum of the content.
        computed: String,
    },
    /// A packet entry that is not where the canonical order puts it.
    #[error("manifest packet {index} at offset {offset} is wrong: {detail}")]
    Packet {
        /// Index in the packet list.
        index: usize,
        /// Its offset.
        offset: u64,
        /// What is wrong.
        detail: String,
    },
}

/// What to do about a volstream manifest of another version.
fn version_hint(format: &str, version: u32) -> &'static str {
    match (format == FORMAT_NAME, version.cmp(&MANIFEST_VERSION)) {
        (true, std::cmp::Ordering::Less) => ": encode the volume again",
        (true, std::cmp::Ordering::Greater) => ": a newer volstream wrote it",
        _ => "",
    }
}

/// The two fields every manifest version has, read before the rest so
/// that another version is named as such (its other fields differ).
#[derive(serde::Deserialize)]
struct VersionFields {
    format: String,
    version: u32,
}

impl Manifest {
    /// Parses manifest JSON: first its format and version (another version
    /// is refused as such, not by the first field it does not know), then
    /// every field, then the checksum. [`Manifest::validate`] still has to
    /// check the fields against each other.
    ///
    /// # Errors
    /// [`ManifestError::Format`], [`ManifestError::Json`],
    /// [`ManifestError::Checksum`], or the packet-index errors of reading.
    pub fn from_json(json: &[u8]) -> Result<Manifest, ManifestError> {
        let head: VersionFields =
            serde_json::from_slice(json).map_err(|e| ManifestError::Json(e.to_string()))?;
        if head.format != FORMAT_NAME || head.version != MANIFEST_VERSION {
            return Err(ManifestError::Format {
                format: head.format,
                version: head.version,
            });
        }
        let m: Manifest =
            serde_json::from_slice(json).map_err(|e| ManifestError::Json(e.to_string()))?;
        let computed = m.checksum_of_content();
        if m.checksum != computed {
            return Err(ManifestError::Checksum {
                stated: m.checksum,
                computed,
            });
        }
        Ok(m)
    }

    /// The compact JSON of the manifest (the form `manifest.json` holds).
    pub fn to_json(&self) -> Vec<u8> {
        // Every field is a plain number, string, list or map with string
        // keys: serialising cannot fail.
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// The CRC32C (8 lowercase hex digits) of the manifest's compact JSON
    /// with its `checksum` field empty: what `checksum` must hold.
    pub fn checksum_of_content(&self) -> String {
        let mut m = self.clone();
        m.checksum.clear();
        format!("{:08x}", crc32c::crc32c(&m.to_json()))
    }

    /// The geometry the manifest describes (without full validation).
    ///
    /// # Errors
    /// [`crate::CodecError`] for impossible fields.
    pub fn geometry(&self) -> Result<Geometry, crate::CodecError> {
        Geometry::new(self.dims, self.voxel, Some(self.levels), self.brick)
    }

    /// Checks every field against the others: format, geometry, codec,
    /// bytes per level, totals, and that the packet index lists exactly
    /// the packets of the geometry in the canonical order, back to back.
    ///
    /// # Errors
    /// The first [`ManifestError`] found.
    pub fn validate(&self) -> Result<Geometry, ManifestError> {
        if self.format != FORMAT_NAME || self.version != MANIFEST_VERSION {
            return Err(ManifestError::Format {
                format: self.format.clone(),
                version: self.version,
            });
        }
        let g = self.geometry()?;
        let field = |field, detail: String| Err(ManifestError::Field { field, detail });
        if self.coarse_split != g.coarse_split() {
            return field(
                "coarse_split",
                format!(
                    "{} for a coarse band of {:?}",
                    self.coarse_split,
                    g.coarse_dims()
                ),
            );
        }
        let Some(codec) = Codec::from_id(self.codec) else {
            return field("codec", format!("unknown codec id {}", self.codec));
        };
        if self.codec_name != codec.name() {
            return field(
                "codec_name",
                format!("{:?} for codec {}", self.codec_name, self.codec),
            );
        }
        if let Some(m) = &self.codec_model {
            if codec != Codec::Context {
                return field(
                    "codec_model",
                    format!("present, but codec {} does not use it", self.codec),
                );
            }
            if m.pred.len() != MODEL_WEIGHTS {
                return field(
                    "codec_model",
                    format!(
                        "{} prediction weights, expected {MODEL_WEIGHTS}",
                        m.pred.len()
                    ),
                );
            }
            if m.mag.len() != MODEL_MAG_WEIGHTS {
                return field(
                    "codec_model",
                    format!(
                        "{} magnitude weights, expected {MODEL_MAG_WEIGHTS}",
                        m.mag.len()
                    ),
                );
            }
            if let Some(w) = m.mag.iter().find(|&&w| w > MAG_MAX) {
                return field(
                    "codec_model",
                    format!("magnitude weight {w} is above {MAG_MAX}"),
                );
            }
            if let Some(x) = &m.ext {
                if x.len() != MODEL_EXT_WEIGHTS {
                    return field(
                        "codec_model",
                        format!(
                            "{} extended prediction weights, expected {MODEL_EXT_WEIGHTS}",
                            x.len()
                        ),
                    );
                }
                if CtxModel::from_flat(&m.pred, &m.mag, Some(x)).is_none() {
                    return field(
                        "codec_model",
                        "an intra-cell weight for a subband not coded before the one it predicts"
                            .to_string(),
                    );
                }
            }
        }
        let expected_bytes = self.dims.byte_len(self.voxel).map(|b| b as u64);
        if expected_bytes != Some(self.original_bytes) {
            return field(
                "original_bytes",
                format!("{} for {} {}", self.original_bytes, self.dims, self.voxel),
            );
        }
        if self.histogram.counts.len() != HISTOGRAM_BINS {
            return field(
                "histogram",
                format!("{} bins, expected 256", self.histogram.counts.len()),
            );
        }
        if self.bytes_per_level.len() != g.levels as usize + 1 {
            return field(
                "bytes_per_level",
                format!(
                    "{} entries for {} levels",
                    self.bytes_per_level.len(),
                    g.levels
                ),
            );
        }
        // Count first: a hostile geometry may claim more packets than fit in
        // memory, and the index (bounded by the JSON) must match it.
        let count = g.packet_count();
        if count != self.packets.len() {
            return field(
                "packets",
                format!(
                    "{} entries, the geometry has {count} packets",
                    self.packets.len()
                ),
            );
        }
        let keys = g.keys();
        let mut offset = 0u64;
        let mut per_level = vec![0u64; g.levels as usize + 1];
        for (index, (e, k)) in self.packets.iter().zip(&keys).enumerate() {
            let bad = |detail: String| {
                Err(ManifestError::Packet {
                    index,
                    offset: e.offset,
                    detail,
                })
            };
            if e.key() != *k {
                return bad(format!("it names the {}, expected the {k}", e.key()));
            }
            if e.offset != offset {
                return bad(format!("expected offset {offset}"));
            }
            if (e.length as usize) < HEADER_LEN + TRAILER_LEN {
                return bad(format!(
                    "length {} is shorter than a packet header",
                    e.length
                ));
            }
            offset += u64::from(e.length);
            let slot = match e.kind {
                PacketKind::Coarse => g.levels,
                PacketKind::Detail => e.level - 1,
            };
            per_level[slot as usize] += u64::from(e.length);
        }
        if offset != self.compressed_bytes {
            return field(
                "compressed_bytes",
                format!(
                    "{} but the packets add up to {offset}",
                    self.compressed_bytes
                ),
            );
        }
        if per_level != self.bytes_per_level {
            return field(
                "bytes_per_level",
                format!(
                    "{:?} but the packets give {per_level:?}",
                    self.bytes_per_level
                ),
            );
        }
        Ok(g)
    }

    /// The prediction weights of the store's codec-2 packets: the
    /// `codec_model` field, or the built-in weights where there is none
    /// (or it is malformed: [`Manifest::validate`] refuses that).
    pub fn ctx_model(&self) -> CtxModel {
        self.codec_model
            .as_ref()
            .and_then(|m| CtxModel::from_flat(&m.pred, &m.mag, m.ext.as_deref()))
            .unwrap_or_default()
    }

    /// Index of the packet `key` (the canonical position; the manifest is
    /// assumed validated).
    pub fn index_of(&self, key: &PacketKey) -> Option<usize> {
        let g = self.geometry().ok()?;
        g.key_index(key)
            .filter(|&i| self.packets.get(i).map(PacketEntry::key) == Some(*key))
    }
}

#[cfg(all(test, feature = "encode"))]
mod tests {
    use super::*;

    #[test]
    fn histogram_bins_follow_the_rule() {
        let mut table = vec![0u64; 256];
        for (i, t) in table.iter_mut().enumerate() {
            *t = i as u64 % 3 + 1;
        }
        let h = Histogram::from_table(HistogramSource::Value, &table, 0, 0);
        assert_eq!((h.min, h.max), (0.0, 255.0));
        assert_eq!(h.counts[..4], [1, 2, 3, 1]);
        assert_eq!(h.bin(17.0), 17);
        let mut wide = vec![0u64; 65536];
        wide[1000] = 5;
        wide[3047] = 7;
        let h = Histogram::from_table(HistogramSource::Value, &wide, -32768, 0);
        assert_eq!((h.min, h.max), (-31768.0, -29721.0));
        assert_eq!((h.counts[0], h.counts[255]), (5, 7));
        assert_eq!(h.counts.iter().sum::<u64>(), 12);
    }

    #[test]
    fn a_hostile_geometry_is_refused_without_allocating() {
        let g = Geometry::with_components(Dims::new(8, 8, 8), 1, Some(1), 8).unwrap();
        let mut m = Manifest {
            format: FORMAT_NAME.into(),
            version: MANIFEST_VERSION,
            dims: Dims::new(1 << 21, 1 << 21, 1 << 20),
            voxel: VoxelType::U8,
            spacing: None,
            origin: None,
            orientation: None,
            levels: 1,
            brick: 4,
            coarse_split: true,
            codec: 1,
            codec_name: "zstd-planes".into(),
            codec_model: None,
            value_range: [0.0, 0.0],
            histogram: Histogram {
                source: HistogramSource::Value,
                min: 0.0,
                max: 0.0,
                counts: vec![0; 256],
            },
            bytes_per_level: vec![0, 0],
            original_bytes: 1 << 62,
            compressed_bytes: 0,
            packets: Vec::new(),
            checksum: String::new(),
        };
        assert!(matches!(
            m.validate(),
            Err(ManifestError::Field {
                field: "packets",
                ..
            })
        ));
        m.dims = g.dims;
        assert!(m.validate().is_err());
    }

    /// A manifest of geometry `g` (u8) whose packets have `lengths`.
    fn manifest_of(g: &Geometry, lengths: &[u32]) -> Manifest {
        let packets = index_from_lengths(g, lengths);
        let compressed_bytes = lengths.iter().map(|&l| u64::from(l)).sum();
        Manifest {
            format: FORMAT_NAME.into(),
            version: MANIFEST_VERSION,
            dims: g.dims,
            voxel: VoxelType::U8,
            spacing: None,
            origin: None,
            orientation: None,
            levels: g.levels,
            brick: g.brick,
            coarse_split: g.coarse_split(),
            codec: 1,
            codec_name: "zstd-planes".into(),
            codec_model: None,
            value_range: [0.0, 0.0],
            histogram: Histogram {
                source: HistogramSource::Value,
                min: 0.0,
                max: 0.0,
                counts: vec![0; 256],
            },
            bytes_per_level: vec![0; g.levels as usize + 1],
            original_bytes: g.dims.voxel_count().unwrap() as u64,
            compressed_bytes,
            packets,
            checksum: String::new(),
        }
    }

    proptest::proptest! {
        /// Any geometry's index survives JSON as lengths, keys and offsets
        /// rebuilt in the canonical order; one length more or fewer is
        /// refused.
        #[test]
        fn any_index_round_trips(
            nx in 1usize..300, ny in 1usize..300, nz in 1usize..200,
            level_pick in 0u32..8, brick in 4u32..40,
            seed in proptest::prelude::any::<u32>(),
        ) {
            let dims = Dims::new(nx, ny, nz);
            let levels = 1 + level_pick % crate::geometry::max_useful_levels(dims);
            let g = Geometry::with_components(dims, 1, Some(levels), brick).unwrap();
            let lengths: Vec<u32> = (0..g.packet_count() as u32)
                .map(|i| 48 + (i.wrapping_mul(2_654_435_761) ^ seed) % 5000)
                .collect();
            let m = manifest_of(&g, &lengths);
            let json = serde_json::to_string(&m).unwrap();
            let back: Manifest = serde_json::from_str(&json).unwrap();
            proptest::prop_assert_eq!(&back, &m);
            let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
            v["packet_lengths"].as_array_mut().unwrap().push(7.into());
            proptest::prop_assert!(serde_json::from_value::<Manifest>(v.clone()).is_err());
            let a = v["packet_lengths"].as_array_mut().unwrap();
            a.pop();
            a.pop();
            proptest::prop_assert!(serde_json::from_value::<Manifest>(v).is_err());
        }
    }

    #[test]
    fn from_json_checks_version_then_fields_then_checksum() {
        let g = Geometry::with_components(Dims::new(20, 9, 9), 1, Some(2), 4).unwrap();
        let mut m = manifest_of(&g, &vec![100; g.packet_count()]);
        m.checksum = m.checksum_of_content();
        let json = String::from_utf8(m.to_json()).unwrap();
        assert_eq!(Manifest::from_json(json.as_bytes()).unwrap(), m);
        let err = |text: &str| Manifest::from_json(text.as_bytes()).unwrap_err();
        assert!(matches!(err("not json"), ManifestError::Json(_)));
        assert!(matches!(err("{}"), ManifestError::Json(_)));
        let v1 = json.replace("\"version\":2", "\"version\":1");
        let e = err(&v1.replace("packet_lengths", "packets"));
        assert!(matches!(e, ManifestError::Format { version: 1, .. }));
        assert!(e.to_string().ends_with(": encode the volume again"), "{e}");
        let foreign = json.replace("\"volstream\"", "\"other\"");
        assert!(!err(&foreign).to_string().contains("again"));
        let stated = m.checksum.clone();
        let tampered = json.replace(&stated, "00000000");
        assert!(matches!(err(&tampered), ManifestError::Checksum { .. }));
        let changed = json.replace("\"brick\":4", "\"brick\":4 ");
        assert_eq!(Manifest::from_json(changed.as_bytes()).unwrap(), m);
    }

    /// The JSON index is lengths only; reading rebuilds keys and offsets,
    /// and a count that does not match the geometry is refused before the
    /// keys are listed (a hostile geometry cannot make it allocate).
    #[test]
    fn the_index_round_trips_as_lengths() {
        let g = Geometry::with_components(Dims::new(20, 9, 9), 1, Some(2), 4).unwrap();
        let m = manifest_of(&g, &vec![100; g.packet_count()]);
        let json = serde_json::to_string(&m).unwrap();
        assert!(json.contains("\"packet_lengths\":[100,100,"), "{json}");
        assert!(!json.contains("\"packets\""));
        let back: Manifest = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
        let hostile = json
            .replace("\"x\":20", "\"x\":2097152")
            .replace("\"y\":9", "\"y\":2097152");
        let err = serde_json::from_str::<Manifest>(&hostile)
            .unwrap_err()
            .to_string();
        assert!(err.contains("packet_lengths"), "{err}");
        let old = json.replace("packet_lengths", "packets");
        assert!(serde_json::from_str::<Manifest>(&old).is_err());
    }
}
