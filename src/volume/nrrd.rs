//! NRRD (teem; what 3D Slicer writes): `.nrrd` with attached data, `.nhdr` (or `.nrrd`) with a
//! detached `data file`, relative to the header's directory.
//!
//! The header is the magic `NRRD0001`..`NRRD0005`, then `field: value` lines (field names
//! case-insensitive), `# comments` and `key:=value` pairs (ignored), ended by a blank line (or
//! the end of a detached header). Supported: `type` in all of teem's spellings of 8/16/32-bit
//! integers, `float` and `double`; `dimension` 3, or 4 with a leading axis of size 1 (dropped);
//! `sizes`; `encoding` raw or gzip (`gz`); `endian` little or big (required for multi-byte
//! types); the voxel size from `space directions` (the length of each vector) or `spacings`
//! (else 1 mm; `none`/`nan` refused for a 3D axis); `byte skip` (-1 = the data is the end of the
//! file, raw only); `line skip`; `data file` (one file; `LIST` and patterns refused). With a
//! `space` of left-posterior-superior, right-anterior-superior or left-anterior-superior (or
//! their short names), `space directions` (which must be orthogonal) and `space origin` are kept
//! as the volume's frame, converted to LPS; without `space` the frame is ITK's default. Other
//! fields (kinds, ...) are ignored. The data stays in index order.
//! Not supported: ascii/hex/bzip2 encodings, 64-bit integers, `block`.
//!
//! Raw data must hold exactly the bytes `sizes` and `type` imply after the skips; gzip data must
//! inflate to exactly that.
//!
//! Writing produces `NRRD0004`, float, raw, little endian, attached, with `space:
//! left-posterior-superior`, and the volume's frame as `space directions` (each axis's direction
//! times its voxel size) and `space origin`, atomically.

use std::path::Path;

use flate2::read::MultiGzDecoder;
use glam::{DVec3, UVec3};

use super::samples::{bad, decode, inflate, write_atomic, write_f32_le, Sample};
use super::{Frame, Volume};
use crate::error::{Error, Result};

const MAX_HEADER_LINES: usize = 1000;

pub fn load(path: &Path) -> Result<Volume> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = parse_header(&bytes, &name)?;
    let needed = h.data_bytes();
    let data = match &h.data_file {
        None => {
            let attached = h
                .end
                .ok_or_else(|| bad(&name, "the header has no `data file` and no blank line before attached data"))?;
            payload(bytes.get(attached..).unwrap_or(&[]), &h, needed, &name, "the file holds")?
        }
        Some(file) => {
            let file = path.parent().unwrap_or(Path::new("")).join(file);
            let holder = format!("{} holds", file.display());
            let meta = std::fs::metadata(&file).map_err(|e| Error::io(&file, e))?;
            if !meta.is_file() {
                return Err(bad(&name, format!("data file {} is not a regular file", file.display())));
            }
            if !h.gzip && h.line_skip == 0 && h.byte_skip == 0 && meta.len() != needed {
                return Err(bad(&name, size_mismatch(&h, needed, &format!("{holder} {} bytes", meta.len()))));
            }
            let raw = std::fs::read(&file).map_err(|e| Error::io(&file, e))?;
            payload(&raw, &h, needed, &name, &holder)?
        }
    };
    let values = decode(&data, h.sample, h.big_endian, 1.0, 0.0, &name)?;
    Ok(Volume::new(h.dims, h.spacing, values, name)?.with_frame(h.frame))
}

struct Header {
    dims: UVec3,
    spacing: DVec3,
    frame: Frame,
    sample: Sample,
    type_name: String,
    big_endian: bool,
    gzip: bool,
    /// -1: the data is the end of the file.
    byte_skip: i64,
    line_skip: u64,
    data_file: Option<String>,
    /// Where attached data starts (after the blank line), if the header has one.
    end: Option<usize>,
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
    let mut end = None;
    let mut lines = 0;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        let (line, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&rest[..i], pos + i + 1),
            None => (rest, bytes.len()),
        };
        pos = next;
        lines += 1;
        if lines > MAX_HEADER_LINES {
            return Err(bad(name, format!("no blank line ends the header in its first {MAX_HEADER_LINES} lines")));
        }
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        let text = std::str::from_utf8(line).map_err(|_| {
            bad(name, format!("header line {lines} is not text (is a blank line missing before the data?)"))
        })?;
        if lines == 1 {
            let version = text.strip_prefix("NRRD000").and_then(|v| v.parse::<u8>().ok());
            if !matches!(version, Some(1..=5)) {
                return Err(bad(name, "not a NRRD file (it must start with NRRD0001..NRRD0005)"));
            }
            continue;
        }
        if text.is_empty() {
            end = Some(pos);
            break;
        }
        if text.starts_with('#') {
            continue;
        }
        let (field, value) = text.split_once(':').ok_or_else(|| {
            bad(name, format!("header line {lines} is not `field: value` (is a blank line missing before the data?)"))
        })?;
        if value.starts_with('=') {
            continue; // key:=value pair
        }
        let field = field.trim().to_ascii_lowercase();
        if fields.iter().any(|(f, _)| *f == field) {
            return Err(bad(name, format!("line {lines}: field `{field}` appears twice")));
        }
        fields.push((field, value.trim().to_string()));
    }
    if lines == 0 {
        return Err(bad(name, "the file is empty"));
    }
    let get = |f: &str| fields.iter().find(|(k, _)| k == f).map(|(_, v)| v.as_str());
    let require = |f: &str| get(f).ok_or_else(|| bad(name, format!("missing required field `{f}`")));

    let type_name = require("type")?.to_string();
    let sample = sample_of(&type_name).ok_or_else(|| {
        bad(
            name,
            format!(
                "type `{type_name}` is not supported; use an 8, 16 or 32-bit integer type, float or double \
                 (64-bit integers and block are not)"
            ),
        )
    })?;
    let dimension = require("dimension")?;
    let rank: usize = match dimension.parse() {
        Ok(n @ (3 | 4)) => n,
        _ => return Err(bad(name, format!("dimension is {dimension}; only 3 (or 4 with a first axis of size 1)"))),
    };
    let sizes_text = require("sizes")?;
    let sizes: Vec<u64> = sizes_text
        .split_whitespace()
        .map(|s| s.parse::<u64>().ok().filter(|&n| n <= u32::MAX as u64))
        .collect::<Option<_>>()
        .filter(|v: &Vec<u64>| v.len() == rank)
        .ok_or_else(|| bad(name, format!("sizes must be {rank} whole numbers, got `{sizes_text}`")))?;
    if rank == 4 && sizes.first() != Some(&1) {
        return Err(bad(
            name,
            format!("a 4D image with sizes `{sizes_text}` is not a scalar volume; only 3D data loads"),
        ));
    }
    let first = rank - 3;
    let dims = UVec3::new(sizes[first] as u32, sizes[first + 1] as u32, sizes[first + 2] as u32);
    if dims.min_element() == 0 {
        return Err(bad(name, format!("sizes `{sizes_text}` has a zero dimension")));
    }
    super::voxel_count(dims, "volume").map_err(|_| bad(name, format!("sizes `{sizes_text}` has too many voxels")))?;

    let encoding = require("encoding")?.to_ascii_lowercase();
    let gzip = match encoding.as_str() {
        "raw" => false,
        "gzip" | "gz" => true,
        other => return Err(bad(name, format!("encoding `{other}` is not supported; use raw or gzip"))),
    };
    let big_endian = match get("endian").map(str::to_ascii_lowercase).as_deref() {
        Some("little") => false,
        Some("big") => true,
        Some(other) => return Err(bad(name, format!("endian is `{other}`; expected little or big"))),
        None if sample.bytes() == 1 => false,
        None => return Err(bad(name, "missing required field `endian` (needed for multi-byte types)")),
    };
    let spacing = match (get("space directions"), get("spacings")) {
        (Some(v), _) => directions(v, rank, name)?,
        (None, Some(v)) => spacings(v, rank, name)?,
        (None, None) => DVec3::ONE,
    };
    let frame = frame_of(get("space"), get("space directions"), get("space origin"), name)?;
    let byte_skip = match get("byte skip") {
        None => 0,
        Some(v) => v
            .parse::<i64>()
            .ok()
            .filter(|&n| n >= -1)
            .ok_or_else(|| bad(name, format!("byte skip is `{v}`; expected -1 or a whole number")))?,
    };
    if byte_skip == -1 && gzip {
        return Err(bad(name, "byte skip -1 is only allowed with raw encoding"));
    }
    let line_skip = match get("line skip") {
        None => 0,
        Some(v) => v.parse::<u64>().map_err(|_| bad(name, format!("line skip is `{v}`; expected a whole number")))?,
    };
    let data_file = match get("data file").or_else(|| get("datafile")) {
        None => None,
        Some("") => return Err(bad(name, "data file is empty")),
        Some(v) if v.starts_with("LIST") || v.contains('%') => {
            return Err(bad(name, format!("data file `{v}`: lists and file patterns are not supported")))
        }
        Some(v) => Some(v.to_string()),
    };
    Ok(Header { dims, spacing, frame, sample, type_name, big_endian, gzip, byte_skip, line_skip, data_file, end })
}

/// The frame from `space`, `space directions` and `space origin` (see the module notes).
fn frame_of(space: Option<&str>, directions: Option<&str>, origin: Option<&str>, name: &str) -> Result<Frame> {
    let Some(space) = space else { return Ok(Frame::default()) };
    // To LPS: the signs that turn this space's axes into L, P, S.
    let to_lps = match space.trim().to_ascii_lowercase().as_str() {
        "left-posterior-superior" | "lps" => DVec3::new(1.0, 1.0, 1.0),
        "right-anterior-superior" | "ras" => DVec3::new(-1.0, -1.0, 1.0),
        "left-anterior-superior" | "las" => DVec3::new(1.0, -1.0, 1.0),
        other => {
            return Err(bad(
                name,
                format!("space `{other}` is not supported; use left-posterior-superior, right-anterior-superior or left-anterior-superior"),
            ))
        }
    };
    let vectors = |value: &str| -> Option<Vec<Option<DVec3>>> {
        let mut out = Vec::new();
        let mut rest = value.trim();
        while !rest.is_empty() {
            if let Some(after) = rest.strip_prefix("none") {
                out.push(None);
                rest = after.trim_start();
                continue;
            }
            let (v, after) = rest.strip_prefix('(').and_then(|r| r.split_once(')'))?;
            let c: Vec<f64> = v.split(',').map(|c| c.trim().parse::<f64>().ok()).collect::<Option<_>>()?;
            out.push(Some(DVec3::from_slice(c.get(..3).filter(|_| c.len() == 3)?)));
            rest = after.trim_start();
        }
        Some(out)
    };
    let axes = match directions {
        None => [DVec3::X, DVec3::Y, DVec3::Z],
        Some(d) => {
            let v = vectors(d)
                .ok_or_else(|| bad(name, format!("space directions `{d}` are not 3-vectors in a 3D space")))?;
            let spatial: Option<Vec<DVec3>> = v.iter().rev().take(3).rev().copied().collect();
            match spatial.as_deref() {
                Some([a, b, c]) => [*a, *b, *c],
                _ => return Err(bad(name, format!("space directions `{d}` lack three spatial axes"))),
            }
        }
    };
    let origin = match origin {
        None => DVec3::ZERO,
        Some(o) => match vectors(o).as_deref() {
            Some([Some(p)]) => *p,
            _ => return Err(bad(name, format!("space origin `{o}` is not one (x,y,z) vector"))),
        },
    };
    Frame::new(origin * to_lps, axes.map(|a| a * to_lps)).ok_or_else(|| {
        bad(name, "space directions are not orthogonal (or space origin is not finite); vkdeform needs an orthogonal orientation")
    })
}

fn sample_of(type_name: &str) -> Option<Sample> {
    let t = type_name.split_whitespace().collect::<Vec<_>>().join(" ").to_ascii_lowercase();
    Some(match t.as_str() {
        "signed char" | "int8" | "int8_t" => Sample::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Sample::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => Sample::I16,
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Sample::U16,
        "int" | "signed int" | "int32" | "int32_t" => Sample::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => Sample::U32,
        "float" => Sample::F32,
        "double" => Sample::F64,
        _ => return None,
    })
}

/// Spacing from `space directions`: the length of each axis's vector.
fn directions(value: &str, rank: usize, name: &str) -> Result<DVec3> {
    let mut lengths = Vec::new();
    let mut rest = value.trim();
    let mut width = None;
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("none") {
            lengths.push(None);
            rest = after.trim_start();
            continue;
        }
        let inner = rest.strip_prefix('(').and_then(|r| r.split_once(')'));
        let (vector, after) = inner.ok_or_else(|| bad_directions(value, name))?;
        let parts: Vec<f64> = vector
            .split(',')
            .map(|c| c.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| bad_directions(value, name))?;
        if parts.is_empty() || *width.get_or_insert(parts.len()) != parts.len() {
            return Err(bad_directions(value, name));
        }
        // One non-zero component: its size exactly, so spacing round-trips.
        let nonzero: Vec<f64> = parts.iter().copied().filter(|&c| c != 0.0).collect();
        let length = match nonzero.as_slice() {
            [one] => one.abs(),
            _ => parts.iter().map(|c| c * c).sum::<f64>().sqrt(),
        };
        lengths.push(Some(length));
        rest = after.trim_start();
    }
    if lengths.len() != rank {
        return Err(bad(name, format!("space directions must have {rank} entries, got `{value}`")));
    }
    axis_spacing(&lengths[rank - 3..], "space directions", value, name)
}

fn spacings(value: &str, rank: usize, name: &str) -> Result<DVec3> {
    let parts: Vec<Option<f64>> = value
        .split_whitespace()
        .map(|p| p.parse::<f64>().map_err(|_| bad(name, format!("spacings `{value}` are not numbers"))))
        .map(|r| r.map(|v| Some(v).filter(|v| !v.is_nan())))
        .collect::<Result<_>>()?;
    if parts.len() != rank {
        return Err(bad(name, format!("spacings must have {rank} entries, got `{value}`")));
    }
    axis_spacing(&parts[rank - 3..], "spacings", value, name)
}

fn axis_spacing(lengths: &[Option<f64>], field: &str, value: &str, name: &str) -> Result<DVec3> {
    let mut s = [0.0; 3];
    for (axis, (slot, l)) in s.iter_mut().zip(lengths).enumerate() {
        match l {
            Some(l) if l.is_finite() && *l > 0.0 => *slot = *l,
            _ => {
                return Err(bad(
                    name,
                    format!("{field} `{value}`: axis {axis} has no finite positive voxel size (none, nan or 0)"),
                ))
            }
        }
    }
    Ok(DVec3::from_array(s))
}

fn bad_directions(value: &str, name: &str) -> Error {
    bad(name, format!("space directions `{value}` are not `(x,y,z)` vectors or none"))
}

/// The `needed` data bytes from what follows the header or the data file, after the skips.
fn payload(data: &[u8], h: &Header, needed: u64, name: &str, holder: &str) -> Result<Vec<u8>> {
    let mut data = data;
    for line in 0..h.line_skip {
        let nl = data.iter().position(|&b| b == b'\n').ok_or_else(|| {
            bad(name, format!("line skip {} passes the end of the data after {line} lines", h.line_skip))
        })?;
        data = &data[nl + 1..];
    }
    let skip_raw = |data: &[u8], skip: i64| -> Result<Vec<u8>> {
        let len = data.len() as u64;
        let start = if skip == -1 { len.checked_sub(needed) } else { Some(skip as u64) };
        let body = start.and_then(|s| usize::try_from(s).ok()).and_then(|s| data.get(s..));
        match body {
            Some(body) if body.len() as u64 == needed => Ok(body.to_vec()),
            _ => Err(bad(
                name,
                size_mismatch(h, needed, &format!("{holder} {len} bytes of data (byte skip {})", h.byte_skip)),
            )),
        }
    };
    if !h.gzip {
        return skip_raw(data, h.byte_skip);
    }
    let limit = (h.byte_skip as u64).saturating_add(needed).saturating_add(1);
    let out = inflate(MultiGzDecoder::new(data), limit, data.len(), true, name, "gzip")?;
    if out.len() as u64 != limit - 1 {
        let found = if out.len() as u64 >= limit { "more".to_string() } else { out.len().to_string() };
        return Err(bad(
            name,
            size_mismatch(h, needed, &format!("the gzip data inflates to {found} bytes (byte skip {})", h.byte_skip)),
        ));
    }
    skip_raw(&out, h.byte_skip)
}

fn size_mismatch(h: &Header, needed: u64, found: &str) -> String {
    let d = h.dims;
    format!("header says sizes {}x{}x{} {} ({needed} bytes) but {found}", d.x, d.y, d.z, h.type_name)
}

/// Writes `volume` as an attached float NRRD, raw, little endian.
pub fn write(path: &Path, volume: &Volume) -> Result<()> {
    super::check_dims(volume.dims, "volume")?;
    super::check_spacing(volume.spacing, "volume")?;
    let count = super::voxel_count(volume.dims, "volume")?;
    if volume.data.len() as u64 != count {
        return Err(Error::input(
            "volume",
            format!(
                "{}: {} values do not fill dims {} ({count} voxels)",
                path.display(),
                volume.data.len(),
                volume.dims
            ),
        ));
    }
    let (d, s, f) = (volume.dims, volume.spacing, volume.frame);
    let v = |a: DVec3| format!("({},{},{})", a.x, a.y, a.z);
    let header = format!(
        "NRRD0004\n# Complete NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\n\
         # written by vkdeform\ntype: float\ndimension: 3\nspace: left-posterior-superior\nsizes: {} {} {}\n\
         space directions: {} {} {}\nkinds: domain domain domain\nendian: little\n\
         encoding: raw\nspace origin: {}\n\n",
        d.x,
        d.y,
        d.z,
        v(f.direction.x_axis * s.x),
        v(f.direction.y_axis * s.y),
        v(f.direction.z_axis * s.z),
        v(f.origin)
    );
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        write_f32_le(w, volume.data.iter().copied(), volume.data.len())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(fields: &str) -> Result<Header> {
        parse_header(format!("NRRD0004\n{fields}\n").as_bytes(), "t.nrrd")
    }

    const GOOD: &str = "type: short\ndimension: 3\nsizes: 2 3 4\nendian: big\nencoding: raw\n";

    #[test]
    fn parses_directions_and_spellings() {
        let h = header(&format!("{GOOD}space directions: (0.5,0,0) (0,0,-2) (3,4,0)\n")).unwrap();
        assert_eq!(
            (h.dims, h.spacing, h.sample, h.big_endian),
            (UVec3::new(2, 3, 4), DVec3::new(0.5, 2.0, 5.0), Sample::I16, true)
        );
        for (t, s) in [("unsigned  char", Sample::U8), ("signed short int", Sample::I16), ("uint32_t", Sample::U32)] {
            assert_eq!(sample_of(t), Some(s), "{t}");
        }
        assert_eq!(sample_of("block"), None);
        assert_eq!(sample_of("int64"), None);
    }

    #[test]
    fn four_d_with_a_leading_unit_axis() {
        let f = "type: float\ndimension: 4\nsizes: 1 2 3 4\nendian: little\nencoding: gzip\n\
                 space directions: none (1,0,0) (0,1,0) (0,0,1.5)\n";
        let h = header(f).unwrap();
        assert_eq!((h.dims, h.spacing, h.gzip), (UVec3::new(2, 3, 4), DVec3::new(1.0, 1.0, 1.5), true));
        let e = header(&f.replace("sizes: 1 2 3 4", "sizes: 3 2 3 4")).err().unwrap().to_string();
        assert!(e.contains("not a scalar volume"), "{e}");
    }

    #[test]
    fn refusals_name_the_problem() {
        let cases = [
            (GOOD.replace("type: short", "type: block"), "type `block` is not supported"),
            (GOOD.replace("dimension: 3\n", ""), "missing required field `dimension`"),
            (GOOD.replace("encoding: raw", "encoding: bzip2"), "encoding `bzip2`"),
            (GOOD.replace("endian: big\n", ""), "missing required field `endian`"),
            (GOOD.replace("sizes: 2 3 4", "sizes: 2 0 4"), "zero dimension"),
            (GOOD.replace("sizes: 2 3 4", "sizes: 2 3"), "sizes must be 3"),
            (format!("{GOOD}spacings: 1 nan 1\n"), "axis 1 has no finite positive"),
            (format!("{GOOD}space directions: (1,0,0) none (0,0,1)\n"), "axis 1 has no finite positive"),
            (format!("{GOOD}space directions: (1,0,0) (0,1) (0,0,1)\n"), "not `(x,y,z)` vectors"),
        ];
        for (text, want) in cases {
            let e = header(&text).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains(want), "{text:?}: {e}");
        }
        let e = parse_header(b"NRRD0009\n", "t").err().unwrap().to_string();
        assert!(e.contains("not a NRRD file"), "{e}");
    }
}
