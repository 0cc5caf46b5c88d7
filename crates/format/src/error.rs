//! The error type of every reader and writer in this crate.

use volstream_volume::{VolumeError, VoxelType};

/// What went wrong reading or writing a file. Messages are one line and say
/// what was found and what was expected; callers prefix the file name.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormatError {
    /// The operating system failed to read or write.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The file is not what its format says (corrupt, truncated, bad header).
    #[error("{0}")]
    Invalid(String),
    /// A valid file using a feature this reader does not implement.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The file would need more memory than the limits allow.
    #[error("too large: {0}")]
    TooLarge(String),
    /// The caller asked for something impossible (bad extension, lossy conversion).
    #[error("{0}")]
    Usage(String),
    /// A voxel type that the output format cannot hold.
    #[error("{format} cannot hold {voxel} voxels{hint}")]
    IncompatibleVoxel {
        /// The output format.
        format: &'static str,
        /// The voxel type.
        voxel: VoxelType,
        /// What to do instead.
        hint: String,
    },
    /// A volume-model error (ROI, slice index, lengths).
    #[error(transparent)]
    Volume(#[from] VolumeError),
}

impl FormatError {
    /// True for errors caused by the input file or the request rather than
    /// the system (the CLI exits 2 for these, 1 for I/O failures).
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, FormatError::Io(e) if e.kind() != std::io::ErrorKind::NotFound && e.kind() != std::io::ErrorKind::UnexpectedEof)
    }
}

pub(crate) fn invalid(msg: impl Into<String>) -> FormatError {
    FormatError::Invalid(msg.into())
}

/// Result alias of this crate.
pub type Result<T, E = FormatError> = std::result::Result<T, E>;
