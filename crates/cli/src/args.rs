//! Command-line flags. Names are an interface: later tools and checks rely
//! on them, so they change only with care.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use volstream_format::{Endian, RawSpec};
use volstream_volume::{Axis, Box3, Dims, VoxelType};

/// volstream: progressive, lossless viewing of large biomedical volumes.
#[derive(Parser, Debug)]
#[command(name = "volstream", version, about, max_term_width = 100)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Describe a volume file (or a store) from its header.
    Info {
        /// The file.
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        raw: RawArgs,
    },
    /// Convert between formats; the output format follows OUT's extension
    /// (.vols .volb .volc .nii .nii.gz .nrrd .nhdr .raw). IN may be a DICOM
    /// folder (FOLDER#N picks one of several series) or an image folder.
    Convert {
        /// Input file.
        input: PathBuf,
        /// Output file.
        output: PathBuf,
        /// Write VOL V2 with N^3 chunks.
        #[arg(long, value_name = "N")]
        chunk: Option<usize>,
        /// Rescale linearly from LO..HI to 0..255 (u8).
        #[arg(long, value_name = "LO,HI", value_parser = parse_window)]
        window: Option<(f64, f64)>,
        #[command(flatten)]
        raw: RawArgs,
    },
    /// Write the cross-section perpendicular to an axis as PNG.
    Slice {
        /// The volume.
        file: PathBuf,
        /// x, y or z.
        #[arg(long, value_parser = parse_axis)]
        axis: Axis,
        /// Index along the axis.
        #[arg(long)]
        index: usize,
        /// Output PNG.
        #[arg(short = 'o', long = "output", value_name = "OUT.png")]
        output: PathBuf,
        /// Map LO..HI to 8-bit grey instead of writing the stored values.
        #[arg(long, value_name = "LO,HI", value_parser = parse_window)]
        window: Option<(f64, f64)>,
        #[command(flatten)]
        raw: RawArgs,
    },
    /// Cut the sub-volume inside a half-open box [X0,X1) x [Y0,Y1) x [Z0,Z1).
    Extract {
        /// The volume.
        file: PathBuf,
        /// The box in voxel indices.
        #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", value_parser = parse_roi)]
        roi: Box3,
        /// Output file; format by extension as for convert.
        #[arg(short = 'o', long = "output", value_name = "OUT")]
        output: PathBuf,
        /// Write VOL V2 with N^3 chunks.
        #[arg(long, value_name = "N")]
        chunk: Option<usize>,
        /// Rescale linearly from LO..HI to 0..255 (u8).
        #[arg(long, value_name = "LO,HI", value_parser = parse_window)]
        window: Option<(f64, f64)>,
        #[command(flatten)]
        raw: RawArgs,
    },
    /// Encode a volume into a store (lossless 3-D Haar, packets by level and brick).
    Encode {
        /// Input volume (any format `info` reads).
        input: PathBuf,
        /// The store folder to create.
        #[arg(short = 'o', long = "output", value_name = "STORE")]
        output: PathBuf,
        /// Number of levels (default: every axis of the coarse band at most 64).
        #[arg(long, value_name = "L")]
        levels: Option<u32>,
        /// Brick edge B of the detail packets.
        #[arg(long, value_name = "B", default_value_t = 32)]
        brick: u32,
        /// Packet codec: `smallest` (per packet the smaller of codecs 1
        /// and 2), `context` (codec 2: context model + rANS, smallest
        /// stores), `fast` (the fast tier: codec 3, bit-packed groups, where
        /// it is within 5 % of codec 1's size, else codec 1; fastest
        /// decoding) or `zstd` (codec 1 alone: byte planes + zstd).
        #[arg(long, value_enum, default_value_t = CodecChoice::Smallest)]
        codec: CodecChoice,
        /// Use codec 2's built-in prediction weights instead of fitting
        /// them to the volume (a faster encode, a larger store).
        #[arg(long)]
        fixed_model: bool,
        #[command(flatten)]
        zstd: ZstdLevelArg,
        #[command(flatten)]
        raw: RawArgs,
    },
    /// Decode a store (or a part of it) into a volume file.
    Decode {
        /// The store folder.
        store: PathBuf,
        /// Output file; format by extension as for convert.
        #[arg(short = 'o', long = "output", value_name = "OUT")]
        output: PathBuf,
        /// Level T: output of ceil(n / 2^T) voxels per axis.
        #[arg(long, value_name = "T", default_value_t = 0)]
        level: u32,
        /// Box in level-0 voxels (divided by 2^T: floor start, ceil end).
        #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", value_parser = parse_roi)]
        roi: Option<Box3>,
        /// Rescale linearly from LO..HI to 0..255 (u8).
        #[arg(long, value_name = "LO,HI", value_parser = parse_window)]
        window: Option<(f64, f64)>,
    },
    /// Cut any plane through a store's volume (an oblique cross-section)
    /// into a PNG: pixel (i, j) samples level-0 voxel coordinates
    /// ORIGIN + i·U + j·V, decoded from only the packets it needs.
    Oblique {
        /// The store folder.
        store: PathBuf,
        /// Level-0 voxel coordinates of the top-left pixel.
        #[arg(long, value_name = "X,Y,Z", value_parser = volstream_store::parse_vec3, allow_hyphen_values = true)]
        origin: [f64; 3],
        /// Step from one pixel of a row to the next, in level-0 voxels.
        #[arg(long, value_name = "UX,UY,UZ", value_parser = volstream_store::parse_vec3, allow_hyphen_values = true)]
        u: [f64; 3],
        /// Step from one row to the next (downwards), in level-0 voxels.
        #[arg(long, value_name = "VX,VY,VZ", value_parser = volstream_store::parse_vec3, allow_hyphen_values = true)]
        v: [f64; 3],
        /// Pixels per row and rows.
        #[arg(long, value_name = "W,H", value_parser = volstream_store::parse_size)]
        size: (usize, usize),
        /// Level T to sample.
        #[arg(long, value_name = "T", default_value_t = 0)]
        level: u32,
        /// linear (trilinear) or nearest (the stored values).
        #[arg(long, value_name = "linear|nearest", default_value = "linear")]
        interp: String,
        /// Map LO..HI to 8-bit grey instead of writing the stored values.
        #[arg(long, value_name = "LO,HI", value_parser = parse_window)]
        window: Option<(f64, f64)>,
        /// Output PNG.
        #[arg(short = 'o', long = "output", value_name = "OUT.png")]
        output: PathBuf,
    },
    /// Check every CRC and the index of a store; exit 2 on damage.
    Verify {
        /// The store folder.
        store: PathBuf,
    },
    /// Serve a repository of volumes over HTTP.
    Serve {
        /// The repository folder (subfolders allowed).
        repo: PathBuf,
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: std::net::SocketAddr,
        /// Folder for encoded stores (default REPO/.volstream-cache).
        #[arg(long, value_name = "DIR")]
        cache: Option<PathBuf>,
        /// Pace every stream to this many bytes per second.
        #[arg(long, value_name = "BYTES_PER_S")]
        max_rate: Option<u64>,
        /// The built web client (default: web/dist when present).
        #[arg(long, value_name = "DIR")]
        web: Option<PathBuf>,
        /// Concurrent streams before answering 503.
        #[arg(long, value_name = "N", default_value_t = 64)]
        max_streams: usize,
        /// Largest sub-volume answer before 413, in bytes.
        #[arg(long, value_name = "BYTES", default_value_t = 256 << 20)]
        max_subvolume_bytes: u64,
        /// Memory for decoded packets kept between requests (slices,
        /// sub-volumes), in bytes; 0 keeps none.
        #[arg(long, value_name = "BYTES", default_value_t = 256 << 20)]
        decoded_cache_bytes: usize,
        /// Packet codec of the stores the server encodes, as for `encode
        /// --codec`: `fast` (or `zstd`) serves the fast tier (larger
        /// stores that decode many times faster, for fast links); a store
        /// made with another codec is not reused.
        #[arg(long, value_enum, default_value_t = CodecChoice::Smallest)]
        codec: CodecChoice,
        #[command(flatten)]
        zstd: ZstdLevelArg,
        /// Per-dataset access tokens: one rule per line, a token (16 or more
        /// of A-Z a-z 0-9 . _ ~ -, or `-` for everyone) and the dataset ids
        /// it opens (`*` matches any characters); a dataset no rule opens to
        /// a request is answered as unknown (docs/api.md).
        #[arg(long, value_name = "FILE")]
        tokens: Option<PathBuf>,
    },
    /// Fetch a dataset (or its ROI) from a server through the progressive stream.
    Fetch {
        /// Server URL, e.g. http://127.0.0.1:8080
        url: String,
        /// Dataset id.
        #[arg(long)]
        dataset: String,
        /// Box in level-0 voxels (default: the whole volume).
        #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", value_parser = parse_roi)]
        roi: Option<Box3>,
        /// Level T of the ROI.
        #[arg(long, value_name = "T", default_value_t = 0)]
        level: u32,
        /// Whole-volume context level C (> T).
        #[arg(long, value_name = "C")]
        context: Option<u32>,
        /// Access token of the dataset (sent as `Authorization: Bearer`);
        /// default: the environment variable VOLSTREAM_TOKEN.
        #[arg(
            long,
            value_name = "TOKEN",
            env = "VOLSTREAM_TOKEN",
            hide_env_values = true
        )]
        token: Option<String>,
        /// Output file; format by extension as for convert.
        #[arg(short = 'o', long = "output", value_name = "OUT")]
        output: PathBuf,
    },
}

/// The layout of a headerless raw input.
#[derive(Args, Debug, Clone)]
pub struct RawArgs {
    /// Raw input: dimensions.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_dims)]
    pub dims: Option<Dims>,
    /// Raw input: voxel type (u8, i8, i16, u16, i32, u32, f32, f64, rgba8, rgbab64).
    #[arg(long = "type", value_name = "T")]
    pub voxel: Option<VoxelType>,
    /// Raw input: byte order.
    #[arg(long, value_name = "little|big", value_parser = parse_endian)]
    pub endian: Option<Endian>,
    /// Raw input: bytes to skip.
    #[arg(long, value_name = "N")]
    pub offset: Option<u64>,
}

impl RawArgs {
    /// The raw spec when `--dims` and `--type` are given.
    pub fn spec(&self) -> Result<Option<RawSpec>, String> {
        match (self.dims, self.voxel) {
            (Some(dims), Some(voxel)) => Ok(Some(RawSpec {
                dims,
                voxel,
                endian: self.endian.unwrap_or_default(),
                offset: self.offset.unwrap_or(0),
            })),
            (None, None) if self.endian.is_none() && self.offset.is_none() => Ok(None),
            _ => Err("a raw input needs both --dims X,Y,Z and --type T".into()),
        }
    }
}

fn parse_axis(s: &str) -> Result<Axis, String> {
    s.parse()
}

fn parse_endian(s: &str) -> Result<Endian, String> {
    s.parse()
}

fn parse_roi(s: &str) -> Result<Box3, String> {
    s.parse()
        .map_err(|e: volstream_volume::RoiError| e.to_string())
}

fn parse_dims(s: &str) -> Result<Dims, String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("dimensions {s:?} are malformed: expected X,Y,Z"))?;
    match v.as_slice() {
        [x, y, z] if *x > 0 && *y > 0 && *z > 0 => Ok(Dims::new(*x, *y, *z)),
        [_, _, _] => Err(format!("dimensions {s:?} must each be at least 1")),
        _ => Err(format!("dimensions {s:?} are malformed: expected X,Y,Z")),
    }
}

/// Parses `LO,HI` with LO < HI.
pub fn parse_window(s: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = s.split(',').collect();
    let bad = || format!("window {s:?} is malformed: expected LO,HI with LO < HI");
    let [lo, hi] = parts.as_slice() else {
        return Err(bad());
    };
    let lo: f64 = lo.trim().parse().map_err(|_| bad())?;
    let hi: f64 = hi.trim().parse().map_err(|_| bad())?;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(bad());
    }
    Ok((lo, hi))
}

/// `encode --zstd-level` and `serve --zstd-level`.
#[derive(Args, Debug, Clone, Copy)]
pub struct ZstdLevelArg {
    /// zstd's level (1-22) for codec-1 byte planes and codec-3 widths of
    /// the stores encoded: lower encodes faster into a larger store (with
    /// `--codec fast`, level 1 encodes 13-38 times faster than 19 into a
    /// 2-8 % larger store; docs/codec.md 5.8).
    #[arg(long, value_name = "N", default_value_t = volstream_codec::DEFAULT_ZSTD_LEVEL,
          value_parser = clap::value_parser!(i32).range(
              i64::from(*volstream_codec::ZSTD_LEVELS.start())
                  ..=i64::from(*volstream_codec::ZSTD_LEVELS.end())))]
    pub zstd_level: i32,
}

/// `encode --codec` and `serve --codec`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CodecChoice {
    /// Per packet the smaller of codec 1 and codec 2.
    Smallest,
    /// Codec 2 only (context model + rANS).
    Context,
    /// Codec 1 only (byte planes + zstd).
    Zstd,
    /// The fast tier: codec 3 where within 5 % of codec 1, else codec 1.
    Fast,
}

impl From<CodecChoice> for volstream_store::CodecPolicy {
    fn from(c: CodecChoice) -> Self {
        match c {
            CodecChoice::Smallest => volstream_store::CodecPolicy::Smallest,
            CodecChoice::Context => volstream_store::CodecPolicy::Context,
            CodecChoice::Zstd => volstream_store::CodecPolicy::Zstd,
            CodecChoice::Fast => volstream_store::CodecPolicy::Fast,
        }
    }
}
