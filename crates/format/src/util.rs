//! Small helpers the readers share.

use crate::error::Result;
use std::cmp::Ordering;
use std::io::Read;

/// Reads up to `n` bytes; the buffer grows with the data actually present,
/// never sized by `n` alone.
pub(crate) fn read_up_to(r: &mut dyn Read, n: u64) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    r.take(n).read_to_end(&mut out)?;
    Ok(out)
}

/// Reverses the bytes of every `cb`-byte component (big- to little-endian).
pub(crate) fn swap_components(data: &mut [u8], cb: usize) {
    if cb > 1 {
        for c in data.chunks_exact_mut(cb) {
            c.reverse();
        }
    }
}

/// Reads `buf.len()` bytes at `offset` without moving a shared cursor, so
/// that threads can read one file at once.
#[cfg(unix)]
pub(crate) fn read_exact_at(
    file: &std::fs::File,
    buf: &mut [u8],
    offset: u64,
) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

/// Reads `buf.len()` bytes at `offset` (elsewhere: a seek, then a read).
#[cfg(not(unix))]
pub(crate) fn read_exact_at(
    file: &std::fs::File,
    buf: &mut [u8],
    offset: u64,
) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = file;
    f.seek(SeekFrom::Start(offset))?;
    f.read_exact(buf)
}

/// Writes all of `buf` at `offset` without moving a shared cursor.
#[cfg(unix)]
pub(crate) fn write_all_at(file: &std::fs::File, buf: &[u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::write_all_at(file, buf, offset)
}

/// Writes all of `buf` at `offset` (elsewhere: a seek, then a write).
#[cfg(not(unix))]
pub(crate) fn write_all_at(file: &std::fs::File, buf: &[u8], offset: u64) -> std::io::Result<()> {
    use std::io::{Seek, SeekFrom, Write};
    let mut f = file;
    f.seek(SeekFrom::Start(offset))?;
    f.write_all(buf)
}

/// Natural order of file names: runs of digits compare as numbers
/// (`img2` before `img10`), everything else byte by byte, ties broken by
/// the plain byte order.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(p), Some(q)) if p.is_ascii_digit() && q.is_ascii_digit() => {
                let dx = x.iter().take_while(|c| c.is_ascii_digit()).count();
                let dy = y.iter().take_while(|c| c.is_ascii_digit()).count();
                let (nx, ny) = (trim_zeros(&x[..dx]), trim_zeros(&y[..dy]));
                let ord = nx.len().cmp(&ny.len()).then_with(|| nx.cmp(ny));
                if ord != Ordering::Equal {
                    return ord;
                }
                x = &x[dx..];
                y = &y[dy..];
            }
            (Some(p), Some(q)) => {
                if p != q {
                    return p.cmp(q);
                }
                x = &x[1..];
                y = &y[1..];
            }
        }
    }
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let k = d.iter().take_while(|&&c| c == b'0').count();
    &d[k.min(d.len().saturating_sub(1))..]
}

/// The last run of digits in a file stem, as a number.
pub(crate) fn last_number(stem: &str) -> Option<u64> {
    let b = stem.as_bytes();
    let end = b.iter().rposition(u8::is_ascii_digit)? + 1;
    let start = b[..end]
        .iter()
        .rposition(|c| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// Checks that a decoded size stays under the reader limit.
pub(crate) fn check_limit(bytes: u128, what: &str) -> Result<usize> {
    const LIMIT: u128 = 1 << 40;
    if bytes > LIMIT || bytes > isize::MAX as u128 {
        return Err(crate::FormatError::TooLarge(format!(
            "{what}: {bytes} bytes of voxels exceed the reader limit of {LIMIT}"
        )));
    }
    Ok(bytes as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["img10.png", "img2.png", "img1.png", "img02b.png", "a"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["a", "img1.png", "img2.png", "img02b.png", "img10.png"]);
        assert_eq!(natural_cmp("x007", "x7"), "x007".cmp("x7"));
        assert_eq!(last_number("slice_0042_t1"), Some(1));
        assert_eq!(last_number("slice_0042"), Some(42));
        assert_eq!(last_number("none"), None);
    }
}
