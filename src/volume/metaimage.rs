//! MetaImage (ITK MetaIO): `.mha` (header and data in one file, `ElementDataFile = LOCAL`) and
//! `.mhd` (a header naming a data file, relative to the header's directory).
//!
//! The header is `Key = Value` lines (keys case-insensitive, each at most once), ending with
//! `ElementDataFile`. Required: `NDims = 3`, `DimSize`, `ElementType` (MET_UCHAR, MET_CHAR,
//! MET_SHORT, MET_USHORT, MET_INT, MET_UINT, MET_FLOAT, MET_DOUBLE) and `ElementDataFile` (LOCAL
//! or one file name). Optional: `ElementSpacing` (else `ElementSize`, else 1 1 1 mm),
//! `BinaryDataByteOrderMSB` / `ElementByteOrderMSB` (default False), `CompressedData` (zlib, or
//! gzip detected by its magic) with an optional `CompressedDataSize`, `ElementNumberOfChannels`
//! (must be 1), `HeaderSize` (bytes skipped before the data; -1 means the data is the end of the
//! file, uncompressed only), `BinaryData` (must be True), `ObjectType` (must be Image),
//! `Offset` (or `Position`, `Origin`: voxel (0, 0, 0)'s centre, LPS mm) and `TransformMatrix`
//! (or `Rotation`, `Orientation`: nine numbers, the direction of index axis 0, then 1, then 2,
//! as ITK reads them; it must be orthogonal), kept as the volume's frame. Other keys
//! (AnatomicalOrientation, CenterOfRotation, ...) are ignored, as ITK ignores them. Not supported: ASCII data, `LIST` and file-pattern data files, multi-channel
//! and 64-bit integer elements.
//!
//! Uncompressed data must hold exactly the bytes DimSize and ElementType imply; compressed data
//! must inflate to exactly that.
//!
//! Writing produces `ElementDataFile = LOCAL`, uncompressed, little-endian, in the element type
//! asked for (integers rounded and clamped to the type's range), atomically.

use std::path::Path;

use flate2::read::{MultiGzDecoder, ZlibDecoder};
use glam::{DVec3, UVec3};

use super::samples::{bad, decode, inflate, write_atomic, Sample};
use super::{Frame, Volume};
use crate::error::{Error, Result};

/// The element types [`write`] can produce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaType {
    UChar,
    Short,
    UShort,
    Float,
}

const TYPES: [(&str, Sample); 8] = [
    ("MET_UCHAR", Sample::U8),
    ("MET_CHAR", Sample::I8),
    ("MET_SHORT", Sample::I16),
    ("MET_USHORT", Sample::U16),
    ("MET_INT", Sample::I32),
    ("MET_UINT", Sample::U32),
    ("MET_FLOAT", Sample::F32),
    ("MET_DOUBLE", Sample::F64),
];

/// Give up looking for `ElementDataFile` after this many lines.
const MAX_HEADER_LINES: usize = 1000;

pub fn load(path: &Path) -> Result<Volume> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = parse_header(&bytes, &name)?;
    let needed = h.data_bytes();
    let rest = bytes.get(h.end..).unwrap_or(&[]);
    let data = if h.data_file.eq_ignore_ascii_case("LOCAL") {
        payload(rest, &h, needed, &name, "the file holds")?
    } else {
        if let Some(n) = rest.iter().position(|b| !b.is_ascii_whitespace()) {
            let line = h.lines + 1 + rest[..n].iter().filter(|&&b| b == b'\n').count();
            return Err(bad(&name, format!("line {line}: ElementDataFile must be the last header key")));
        }
        let file = path.parent().unwrap_or(Path::new("")).join(&h.data_file);
        let file_name = file.display().to_string();
        let meta = std::fs::metadata(&file).map_err(|e| Error::io(&file, e))?;
        if !meta.is_file() {
            return Err(bad(&name, format!("ElementDataFile {file_name} is not a regular file")));
        }
        if !h.compressed && h.skip == Skip::Bytes(0) && meta.len() != needed {
            return Err(bad(&name, size_mismatch(&h, needed, &format!("{file_name} holds {}", meta.len()))));
        }
        let raw = std::fs::read(&file).map_err(|e| Error::io(&file, e))?;
        payload(&raw, &h, needed, &name, &format!("{file_name} holds"))?
    };
    let values = decode(&data, h.sample, h.big_endian, 1.0, 0.0, &name)?;
    Ok(Volume::new(h.dims, h.spacing, values, name)?.with_frame(h.frame))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Skip {
    Bytes(u64),
    ToEnd,
}

struct Header {
    dims: UVec3,
    spacing: DVec3,
    frame: Frame,
    sample: Sample,
    type_name: String,
    big_endian: bool,
    compressed: bool,
    compressed_size: Option<u64>,
    skip: Skip,
    data_file: String,
    /// Where the header ends (the byte after the `ElementDataFile` line) and its line count.
    end: usize,
    lines: usize,
}

impl Header {
    fn data_bytes(&self) -> u64 {
        // voxel_count is at most 2^34, so this cannot overflow.
        (self.dims.x as u64 * self.dims.y as u64 * self.dims.z as u64) * self.sample.bytes() as u64
    }
}

fn parse_header(bytes: &[u8], name: &str) -> Result<Header> {
    let mut fields: Vec<(String, String)> = Vec::new();
    let mut pos = 0;
    let mut lines = 0;
    let mut end = None;
    while pos < bytes.len() && lines < MAX_HEADER_LINES {
        let rest = &bytes[pos..];
        let (line, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&rest[..i], pos + i + 1),
            None => (rest, bytes.len()),
        };
        pos = next;
        lines += 1;
        let text = std::str::from_utf8(line)
            .map_err(|_| bad(name, format!("line {lines} is not text; the header must end with ElementDataFile")))?
            .trim();
        if text.is_empty() {
            continue;
        }
        let (key, value) = text.split_once('=').ok_or_else(|| {
            bad(name, format!("line {lines} is not `Key = Value`; the header must end with ElementDataFile"))
        })?;
        let (key, value) = (key.trim(), value.trim());
        if fields.iter().any(|(k, _)| k.eq_ignore_ascii_case(key)) {
            return Err(bad(name, format!("line {lines}: key {key} appears twice")));
        }
        fields.push((key.to_string(), value.to_string()));
        if key.eq_ignore_ascii_case("ElementDataFile") {
            end = Some(pos);
            break;
        }
    }
    let get = |key: &str| fields.iter().find(|(k, _)| k.eq_ignore_ascii_case(key)).map(|(_, v)| v.as_str());
    let require = |key: &str| get(key).ok_or_else(|| bad(name, format!("missing required key {key}")));

    let ndims = require("NDims")?;
    if ndims != "3" {
        return Err(bad(name, format!("NDims is {ndims}; only 3D images are supported")));
    }
    let dim_size: [u32; 3] = numbers(require("DimSize")?, "DimSize", name)?;
    let dims = UVec3::from_array(dim_size);
    if dims.min_element() == 0 {
        return Err(bad(name, format!("DimSize {} has a zero dimension", dims_text(dims))));
    }
    super::voxel_count(dims, "volume")
        .map_err(|_| bad(name, format!("DimSize {} has too many voxels", dims_text(dims))))?;
    let type_name = require("ElementType")?.to_string();
    let sample = TYPES.iter().find(|(t, _)| t.eq_ignore_ascii_case(&type_name)).map(|&(_, s)| s).ok_or_else(|| {
        let names: Vec<&str> = TYPES.iter().map(|(t, _)| *t).collect();
        bad(name, format!("ElementType {type_name} is not supported; use one of {}", names.join(", ")))
    })?;
    let data_file = require("ElementDataFile")?.to_string();
    if data_file.eq_ignore_ascii_case("LIST") || data_file.contains('%') {
        return Err(bad(name, format!("ElementDataFile {data_file}: lists and file patterns are not supported")));
    }
    if data_file.is_empty() {
        return Err(bad(name, "ElementDataFile is empty"));
    }
    let end = end.ok_or_else(|| bad(name, "missing required key ElementDataFile"))?;

    if let Some(v) = get("ObjectType") {
        if !v.eq_ignore_ascii_case("Image") {
            return Err(bad(name, format!("ObjectType is {v}; only Image is supported")));
        }
    }
    if let Some(v) = get("BinaryData") {
        if !boolean(v, "BinaryData", name)? {
            return Err(bad(name, "BinaryData is False; ASCII MetaImage data is not supported"));
        }
    }
    if let Some(v) = get("ElementNumberOfChannels") {
        if v != "1" {
            return Err(bad(name, format!("ElementNumberOfChannels is {v}; only scalar images (1) are supported")));
        }
    }
    let spacing = match (get("ElementSpacing"), get("ElementSize")) {
        (Some(v), _) => spacing(v, "ElementSpacing", name)?,
        (None, Some(v)) => spacing(v, "ElementSize", name)?,
        (None, None) => DVec3::ONE,
    };
    let one_of = |keys: [&'static str; 3]| keys.iter().find_map(|&k| get(k).map(|v| (k, v)));
    let origin = match one_of(["Offset", "Position", "Origin"]) {
        Some((k, v)) => DVec3::from_array(numbers::<f64, 3>(v, k, name)?),
        None => DVec3::ZERO,
    };
    let axes = match one_of(["TransformMatrix", "Rotation", "Orientation"]) {
        Some((k, v)) => {
            let m: [f64; 9] = numbers(v, k, name)?;
            [DVec3::new(m[0], m[1], m[2]), DVec3::new(m[3], m[4], m[5]), DVec3::new(m[6], m[7], m[8])]
        }
        None => [DVec3::X, DVec3::Y, DVec3::Z],
    };
    let frame = Frame::new(origin, axes).ok_or_else(|| {
        bad(
            name,
            "TransformMatrix is not orthogonal, or Offset is not finite; vkdeform needs an orthogonal orientation",
        )
    })?;
    let msb = get("BinaryDataByteOrderMSB").map(|v| boolean(v, "BinaryDataByteOrderMSB", name)).transpose()?;
    let element_msb = get("ElementByteOrderMSB").map(|v| boolean(v, "ElementByteOrderMSB", name)).transpose()?;
    if let (Some(a), Some(b)) = (msb, element_msb) {
        if a != b {
            return Err(bad(name, "BinaryDataByteOrderMSB and ElementByteOrderMSB disagree"));
        }
    }
    let compressed = get("CompressedData").map(|v| boolean(v, "CompressedData", name)).transpose()?.unwrap_or(false);
    let compressed_size =
        get("CompressedDataSize").map(|v| v.parse::<u64>().map_err(|_| bad_number("CompressedDataSize", v, name)));
    let skip = match get("HeaderSize") {
        None => Skip::Bytes(0),
        Some("-1") if compressed => return Err(bad(name, "HeaderSize = -1 needs uncompressed data")),
        Some("-1") => Skip::ToEnd,
        Some(v) => Skip::Bytes(v.parse::<u64>().map_err(|_| bad_number("HeaderSize", v, name))?),
    };
    Ok(Header {
        dims,
        spacing,
        frame,
        sample,
        type_name,
        big_endian: msb.or(element_msb).unwrap_or(false),
        compressed,
        compressed_size: compressed_size.transpose()?,
        skip,
        data_file,
        end,
        lines,
    })
}

/// The `needed` data bytes from what follows the header (`.mha`) or the data file (`.mhd`).
fn payload(data: &[u8], h: &Header, needed: u64, name: &str, holder: &str) -> Result<Vec<u8>> {
    let data = match h.skip {
        Skip::Bytes(n) => usize::try_from(n).ok().and_then(|n| data.get(n..)).ok_or_else(|| {
            bad(name, format!("HeaderSize {n} skips past the end of the data ({} bytes)", data.len()))
        })?,
        Skip::ToEnd => {
            let start = (data.len() as u64)
                .checked_sub(needed)
                .ok_or_else(|| bad(name, size_mismatch(h, needed, &format!("{holder} only {} bytes", data.len()))))?;
            data.get(start as usize..).unwrap_or(&[])
        }
    };
    if !h.compressed {
        if data.len() as u64 != needed {
            return Err(bad(name, size_mismatch(h, needed, &format!("{holder} {} bytes of data", data.len()))));
        }
        return Ok(data.to_vec());
    }
    if let Some(size) = h.compressed_size {
        if data.len() as u64 != size {
            return Err(bad(name, format!("CompressedDataSize is {size} but {holder} {} bytes of data", data.len())));
        }
    }
    let out = if data.starts_with(&[0x1f, 0x8b]) {
        inflate(MultiGzDecoder::new(data), needed + 1, data.len(), true, name, "gzip")?
    } else {
        inflate(ZlibDecoder::new(data), needed + 1, data.len(), true, name, "zlib")?
    };
    if out.len() as u64 != needed {
        let found = if out.len() as u64 > needed { "more".to_string() } else { out.len().to_string() };
        return Err(bad(name, size_mismatch(h, needed, &format!("the compressed data inflates to {found} bytes"))));
    }
    Ok(out)
}

fn size_mismatch(h: &Header, needed: u64, found: &str) -> String {
    format!("header says DimSize {} {} ({needed} bytes) but {found}", dims_text(h.dims), h.type_name)
}

fn numbers<T: std::str::FromStr + Copy + Default, const N: usize>(
    value: &str,
    key: &str,
    name: &str,
) -> Result<[T; N]> {
    let mut out = [T::default(); N];
    let mut parts = value.split_whitespace();
    for slot in out.iter_mut() {
        *slot = parts.next().and_then(|p| p.parse().ok()).ok_or_else(|| bad_count(key, N, value, name))?;
    }
    if parts.next().is_some() {
        return Err(bad_count(key, N, value, name));
    }
    Ok(out)
}

fn spacing(value: &str, key: &str, name: &str) -> Result<DVec3> {
    let s = DVec3::from_array(numbers::<f64, 3>(value, key, name)?);
    if !s.is_finite() || s.min_element() <= 0.0 {
        return Err(bad(name, format!("{key} is `{value}`; spacing must be finite and positive")));
    }
    Ok(s)
}

fn boolean(value: &str, key: &str, name: &str) -> Result<bool> {
    match value.to_ascii_lowercase().as_str() {
        "true" | "1" => Ok(true),
        "false" | "0" => Ok(false),
        _ => Err(bad(name, format!("{key} is `{value}`; expected True or False"))),
    }
}

fn bad_count(key: &str, n: usize, value: &str, name: &str) -> Error {
    bad(name, format!("{key} must be {n} numbers, got `{value}`"))
}

fn bad_number(key: &str, value: &str, name: &str) -> Error {
    bad(name, format!("{key} is `{value}`, not a whole number of at least 0"))
}

fn dims_text(d: UVec3) -> String {
    format!("{}x{}x{}", d.x, d.y, d.z)
}

/// Writes `volume` as one MetaImage file (`ElementDataFile = LOCAL`), uncompressed, little
/// endian; integer types round and clamp each value to their range.
pub fn write(path: &Path, volume: &Volume, element_type: MetaType) -> Result<()> {
    let name = path.display();
    super::check_dims(volume.dims, "volume")?;
    super::check_spacing(volume.spacing, "volume")?;
    let count = super::voxel_count(volume.dims, "volume")?;
    if volume.data.len() as u64 != count {
        return Err(Error::input(
            "volume",
            format!("{name}: {} values do not fill dims {} ({count} voxels)", volume.data.len(), volume.dims),
        ));
    }
    let type_name = match element_type {
        MetaType::UChar => "MET_UCHAR",
        MetaType::Short => "MET_SHORT",
        MetaType::UShort => "MET_USHORT",
        MetaType::Float => "MET_FLOAT",
    };
    let header = header_text(volume.dims, volume.spacing, &volume.frame, type_name, 1);
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut buf = Vec::with_capacity(1 << 18);
        for chunk in volume.data.chunks(1 << 15) {
            buf.clear();
            for &v in chunk {
                match element_type {
                    MetaType::UChar => buf.push(v.round() as u8),
                    MetaType::Short => buf.extend_from_slice(&(v.round() as i16).to_le_bytes()),
                    MetaType::UShort => buf.extend_from_slice(&(v.round() as u16).to_le_bytes()),
                    MetaType::Float => buf.extend_from_slice(&v.to_le_bytes()),
                }
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })
}

/// The header of what we write: the frame as `Offset` and `TransformMatrix` (axis 0's
/// direction first, as ITK reads it), `channels` per voxel.
fn header_text(d: UVec3, s: DVec3, frame: &Frame, type_name: &str, channels: u32) -> String {
    let m = frame.direction;
    let o = frame.origin;
    let matrix: Vec<String> =
        [m.x_axis, m.y_axis, m.z_axis].iter().flat_map(|c| c.to_array()).map(|v| format!("{v}")).collect();
    let channels = if channels > 1 { format!("ElementNumberOfChannels = {channels}\n") } else { String::new() };
    format!(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\nCompressedData = False\n\
         TransformMatrix = {}\nOffset = {} {} {}\nCenterOfRotation = 0 0 0\n\
         ElementSpacing = {} {} {}\nDimSize = {} {} {}\n{channels}ElementType = {type_name}\nElementDataFile = LOCAL\n",
        matrix.join(" "),
        o.x,
        o.y,
        o.z,
        s.x,
        s.y,
        s.z,
        d.x,
        d.y,
        d.z
    )
}

/// Writes a vector field (3 float32 channels per voxel, interleaved, x fastest) placed by
/// `frame`: what 3D Slicer loads as a grid transform and ITK as a displacement field when the
/// vectors are LPS mm.
pub fn write_vectors(path: &Path, dims: UVec3, spacing: DVec3, frame: &Frame, vectors: &[[f32; 3]]) -> Result<()> {
    let name = path.display();
    super::check_dims(dims, "volume")?;
    super::check_spacing(spacing, "volume")?;
    let count = super::voxel_count(dims, "volume")?;
    if vectors.len() as u64 != count {
        return Err(Error::input("volume", format!("{name}: {} vectors do not fill dims {dims}", vectors.len())));
    }
    let header = header_text(dims, spacing, frame, "MET_FLOAT", 3);
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut buf = Vec::with_capacity(1 << 18);
        for chunk in vectors.chunks(1 << 14) {
            buf.clear();
            for v in chunk.iter().flatten() {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(text: &str) -> Result<Header> {
        parse_header(text.as_bytes(), "t.mha")
    }

    const GOOD: &str = "NDims = 3\nDimSize = 2 3 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n";

    #[test]
    fn parses_defaults() {
        let h = header(GOOD).unwrap();
        assert_eq!((h.dims, h.spacing, h.sample, h.big_endian), (UVec3::new(2, 3, 4), DVec3::ONE, Sample::I16, false));
        assert_eq!((h.end, h.skip, h.compressed), (GOOD.len(), Skip::Bytes(0), false));
    }

    #[test]
    fn element_size_and_msb() {
        let h = header(&format!("ElementSize = 1 2 3\nElementByteOrderMSB = True\n{GOOD}")).unwrap();
        assert_eq!((h.spacing, h.big_endian), (DVec3::new(1.0, 2.0, 3.0), true));
    }

    #[test]
    fn refusals_name_the_problem() {
        let cases = [
            ("DimSize = 2 3 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n", "missing required key NDims"),
            ("NDims = 2\nDimSize = 2 3\nElementType = MET_SHORT\nElementDataFile = LOCAL\n", "NDims is 2"),
            ("NDims = 3\nDimSize = 2 x 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n", "DimSize must be 3"),
            ("NDims = 3\nDimSize = 2 3 4\nElementType = MET_LONG_LONG\nElementDataFile = LOCAL\n", "MET_LONG_LONG"),
            ("NDims = 3\nDimSize = 2 3 4\nElementType = MET_SHORT\n", "missing required key ElementDataFile"),
            ("NDims = 3\nNDims = 3\n", "appears twice"),
            ("NDims 3\n", "line 1 is not `Key = Value`"),
        ];
        for (text, want) in cases {
            let e = header(text).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains(want), "{text:?}: {e}");
        }
        let e = header(&format!("ElementNumberOfChannels = 3\n{GOOD}")).err().unwrap().to_string();
        assert!(e.contains("ElementNumberOfChannels is 3"), "{e}");
        let e = header(&format!("ElementSpacing = 1 nan 1\n{GOOD}")).err().unwrap().to_string();
        assert!(e.contains("ElementSpacing is `1 nan 1`"), "{e}");
    }
}
