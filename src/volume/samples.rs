//! Voxel samples on disk and the I/O the loaders share (NIfTI, MetaImage, NRRD): decoding with
//! slope and intercept, bounded decompression, little-endian float32 writing, atomic writes.

use std::io::{self, Read, Write};

use crate::error::{Error, Result};

/// An input error naming the file.
pub(super) fn bad(name: &str, message: impl std::fmt::Display) -> Error {
    Error::input("volume", format!("{name}: {message}"))
}

/// A voxel type on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Sample {
    U8,
    I8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Sample {
    pub(super) fn bytes(self) -> usize {
        match self {
            Sample::U8 | Sample::I8 => 1,
            Sample::I16 | Sample::U16 => 2,
            Sample::I32 | Sample::U32 | Sample::F32 => 4,
            Sample::F64 => 8,
        }
    }
}

/// Decodes `bytes` (a whole number of samples) to `value * slope + inter`, refusing non-finite
/// results.
pub(super) fn decode(bytes: &[u8], ty: Sample, big: bool, slope: f64, inter: f64, name: &str) -> Result<Vec<f32>> {
    fn run<const N: usize>(bytes: &[u8], slope: f64, inter: f64, f: impl Fn([u8; N]) -> f64) -> Vec<f32> {
        let scaled = slope != 1.0 || inter != 0.0;
        bytes
            .chunks_exact(N)
            .map(|c| {
                let v = f(<[u8; N]>::try_from(c).unwrap_or([0; N]));
                (if scaled { v * slope + inter } else { v }) as f32
            })
            .collect()
    }
    if bytes.len() % ty.bytes() != 0 {
        return Err(bad(name, format!("{} data bytes are not a whole number of samples", bytes.len())));
    }
    let (s, i) = (slope, inter);
    let values = match (ty, big) {
        (Sample::U8, _) => run::<1>(bytes, s, i, |b| b[0] as f64),
        (Sample::I8, _) => run::<1>(bytes, s, i, |b| b[0] as i8 as f64),
        (Sample::I16, false) => run(bytes, s, i, |b| i16::from_le_bytes(b) as f64),
        (Sample::I16, true) => run(bytes, s, i, |b| i16::from_be_bytes(b) as f64),
        (Sample::U16, false) => run(bytes, s, i, |b| u16::from_le_bytes(b) as f64),
        (Sample::U16, true) => run(bytes, s, i, |b| u16::from_be_bytes(b) as f64),
        (Sample::I32, false) => run(bytes, s, i, |b| i32::from_le_bytes(b) as f64),
        (Sample::I32, true) => run(bytes, s, i, |b| i32::from_be_bytes(b) as f64),
        (Sample::U32, false) => run(bytes, s, i, |b| u32::from_le_bytes(b) as f64),
        (Sample::U32, true) => run(bytes, s, i, |b| u32::from_be_bytes(b) as f64),
        (Sample::F32, false) => run(bytes, s, i, |b| f32::from_le_bytes(b) as f64),
        (Sample::F32, true) => run(bytes, s, i, |b| f32::from_be_bytes(b) as f64),
        (Sample::F64, false) => run(bytes, s, i, f64::from_le_bytes),
        (Sample::F64, true) => run(bytes, s, i, f64::from_be_bytes),
    };
    if let Some(at) = values.iter().position(|v| !v.is_finite()) {
        return Err(bad(name, format!("voxel {at} is not a finite number (or overflows float32)")));
    }
    Ok(values)
}

/// Reads at most `limit` bytes from a decompressor over in-memory data, so any error is the
/// stream's fault. `packed` (the compressed size) bounds the first allocation. With `whole`, a
/// stream that goes on past `limit` is read on (up to 256 MiB, discarded) so that a corrupt
/// stream is reported as such rather than as too long.
pub(super) fn inflate(
    mut reader: impl Read,
    limit: u64,
    packed: usize,
    whole: bool,
    name: &str,
    what: &str,
) -> Result<Vec<u8>> {
    let corrupt = |e: io::Error| bad(name, format!("{what} stream is corrupt or truncated ({e})"));
    let hint = (packed as u64).saturating_mul(8).saturating_add(4096).min(limit).min(1 << 30);
    let mut out = Vec::with_capacity(hint as usize);
    (&mut reader).take(limit).read_to_end(&mut out).map_err(corrupt)?;
    if whole && out.len() as u64 == limit {
        io::copy(&mut reader.take(1 << 28), &mut io::sink()).map_err(corrupt)?;
    }
    Ok(out)
}

/// Writes `count` float32 values little-endian.
pub(super) fn write_f32_le(w: &mut dyn Write, values: impl Iterator<Item = f32>, count: usize) -> io::Result<()> {
    let mut buf = Vec::with_capacity(count.min(1 << 16) * 4);
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
        if buf.len() >= 1 << 18 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)
}

/// Writes through a temporary file in the same directory, then renames it over `path`, so a
/// reader never sees a partial file.
pub(super) use crate::files::write_atomic_with as write_atomic;
