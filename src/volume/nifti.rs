//! NIfTI-1 single-file images: `.nii` and `.nii.gz`.
//!
//! Loading supports 3D scalar volumes (`dim[0]` = 3, or 4..7 with every extra dimension 1) of
//! the datatypes uint8, int8, int16, uint16, int32, uint32, float32 and float64, in either byte
//! order, gzipped or not (detected from the gzip magic, not the name). `scl_slope`/`scl_inter`
//! are applied (a slope of 0 or a non-finite slope means unscaled, as nibabel reads it); voxel
//! sizes come from `pixdim[1..=3]`, converted to millimetres from `xyzt_units` (metres, microns;
//! unknown units are taken as mm). The orientation is kept as the volume's `Frame` (LPS, as ITK
//! reads it): the sform when `sform_code` > 0 and it is orthogonal, else the qform when
//! `qform_code` > 0, else ITK's "method 1" (index axes along R, A, S from 0); a sheared sform with
//! no qform to fall back on is refused. The data stays in index order. Refused with a message naming the file and the problem: NIfTI-2,
//! `.hdr`/`.img` pairs, other datatypes (complex, RGB, int64, ...), vector/4D images, zero or
//! negative dims, bad voxel sizes, a data size that contradicts the header (shorter or longer),
//! corrupt gzip streams and non-finite voxels.
//!
//! The `nifti` crate parses the 348-byte header (byte order included) and names the datatypes;
//! the sizes are checked here before any data is read, and the data is decoded here.
//!
//! Writing produces little-endian float32 `.nii` (gzipped when the name ends in `.gz`), with
//! qform and sform both holding the frame (codes 1, scanner anatomical), so that ITK and 3D Slicer
//! place voxel (i, j, k) at `origin + direction · (i sx, j sy, k sz)`.
//!
//! Sample decoding, decompression and atomic writing, shared with `metaimage.rs` and `nrrd.rs`,
//! are in `samples.rs`.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::Path;

use flate2::read::MultiGzDecoder;
use flate2::write::GzEncoder;
use flate2::Compression;
use glam::{DVec3, UVec3};
use nifti::{NiftiHeader, NiftiType};

use super::samples::{bad, decode, inflate, write_atomic, write_f32_le, Sample};
use super::{Frame, Volume};
use crate::error::{Error, Result};

const HEADER_LEN: usize = 348;
/// Header plus the 4-byte extension flag: where the data starts in what we write.
const DATA_OFFSET: usize = 352;
const INTENT_VECTOR: i16 = 1007;
/// NIFTI_INTENT_DISPVECT: a displacement field, as ITK's and Slicer's transform readers want it.
pub const INTENT_DISPVECT: i16 = 1006;
const UNITS_MM: u8 = 2;
const XFORM_SCANNER_ANAT: i16 = 1;

pub fn load(path: &Path) -> Result<Volume> {
    let name = path.display().to_string();
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut head = Vec::with_capacity(HEADER_LEN);
    (&mut file).take(HEADER_LEN as u64).read_to_end(&mut head).map_err(|e| Error::io(path, e))?;

    if head.starts_with(&[0x1f, 0x8b]) {
        let mut compressed = head;
        file.read_to_end(&mut compressed).map_err(|e| Error::io(path, e))?;
        return load_gzip(&compressed, name);
    }
    if head.len() < HEADER_LEN {
        return Err(bad(&name, format!("file holds {} bytes, less than the 348-byte NIfTI-1 header", head.len())));
    }
    let layout = parse_header(&head, &name)?;
    let expected = layout.data_start.checked_add(layout.data_bytes).ok_or_else(|| bad(&name, "size overflows"))?;
    if file_len != expected {
        return Err(bad(
            &name,
            format!(
                "header says {} {} ({} bytes at offset {}) but the file holds {} bytes after the header",
                dims_text(layout.dims),
                layout.type_name,
                layout.data_bytes,
                layout.data_start,
                file_len.saturating_sub(layout.data_start),
            ),
        ));
    }
    file.seek(SeekFrom::Start(layout.data_start)).map_err(|e| Error::io(path, e))?;
    let mut data = vec![0u8; to_usize(layout.data_bytes, &name)?];
    file.read_exact(&mut data).map_err(|e| Error::io(path, e))?;
    layout.into_volume(&data, name)
}

fn load_gzip(compressed: &[u8], name: String) -> Result<Volume> {
    let mut decoder = MultiGzDecoder::new(compressed);
    let head = inflate(&mut decoder, HEADER_LEN as u64, compressed.len(), false, &name, "gzip")?;
    if head.len() < HEADER_LEN {
        return Err(bad(
            &name,
            format!("gzip data ends after {} bytes, inside the 348-byte NIfTI-1 header", head.len()),
        ));
    }
    let layout = parse_header(&head, &name)?;
    let wanted = layout.data_start + layout.data_bytes - HEADER_LEN as u64;
    // One byte more than needed, to tell a stream that is too long.
    let rest = inflate(&mut decoder, wanted + 1, compressed.len(), true, &name, "gzip")?;
    if rest.len() as u64 != wanted {
        let found = if rest.len() as u64 > wanted {
            "more than that".to_string()
        } else {
            format!("{} bytes", (rest.len() as u64 + HEADER_LEN as u64).saturating_sub(layout.data_start))
        };
        return Err(bad(
            &name,
            format!(
                "header says {} {} ({} bytes at offset {}) but the decompressed file holds {found} after the header",
                dims_text(layout.dims),
                layout.type_name,
                layout.data_bytes,
                layout.data_start,
            ),
        ));
    }
    let skip = to_usize(layout.data_start - HEADER_LEN as u64, &name)?;
    let data = rest.get(skip..).ok_or_else(|| bad(&name, "data offset lies past the data"))?;
    layout.into_volume(data, name)
}

/// What the header says about the data, checked.
struct Layout {
    dims: UVec3,
    spacing: DVec3,
    sample: Sample,
    type_name: &'static str,
    big_endian: bool,
    data_start: u64,
    data_bytes: u64,
    slope: f64,
    inter: f64,
    frame: Frame,
}

impl Layout {
    fn into_volume(self, data: &[u8], name: String) -> Result<Volume> {
        let values = decode(data, self.sample, self.big_endian, self.slope, self.inter, &name)?;
        Ok(Volume::new(self.dims, self.spacing, values, name)?.with_frame(self.frame))
    }
}

fn parse_header(head: &[u8], name: &str) -> Result<Layout> {
    let bytes = head.get(..HEADER_LEN).ok_or_else(|| bad(name, "file is shorter than the NIfTI-1 header"))?;
    let sizeof_le = i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    let sizeof_be = i32::from_be_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    if sizeof_le == 540 || sizeof_be == 540 {
        return Err(bad(name, "is a NIfTI-2 file; only NIfTI-1 is supported (convert it with nibabel or c3d)"));
    }
    if sizeof_le != HEADER_LEN as i32 && sizeof_be != HEADER_LEN as i32 {
        return Err(bad(name, format!("not a NIfTI-1 file (sizeof_hdr is {sizeof_le}, not 348)")));
    }
    let h = NiftiHeader::from_reader(bytes)
        .map_err(|e| bad(name, format!("not a NIfTI-1 file ({e}; the magic must be \"n+1\")")))?;
    if &h.magic != b"n+1\0" {
        return Err(bad(name, "is the header of a .hdr/.img pair (magic \"ni1\"); only single-file .nii is supported"));
    }
    if h.sizeof_hdr != HEADER_LEN as i32 {
        return Err(bad(name, format!("sizeof_hdr is {}, not 348", h.sizeof_hdr)));
    }

    let (sample, type_name) = sample_of(&h).map_err(|m| bad(name, m))?;
    if h.bitpix as i64 != sample.bytes() as i64 * 8 {
        return Err(bad(
            name,
            format!("bitpix is {} but datatype {type_name} has {} bits", h.bitpix, sample.bytes() * 8),
        ));
    }

    let dim: Vec<i64> = h.dim.iter().map(|&d| d as i16 as i64).collect();
    let rank = dim.first().copied().unwrap_or(0);
    if !(1..=7).contains(&rank) {
        return Err(bad(name, format!("dim[0] is {rank}; it must be 1..7")));
    }
    let used = dim.get(1..=rank as usize).unwrap_or(&[]);
    if let Some(i) = used.iter().position(|&d| d <= 0) {
        return Err(bad(name, format!("dim[{}] is {}; every dimension must be at least 1", i + 1, used[i])));
    }
    let extra_ok = used.iter().skip(3).all(|&d| d == 1);
    if rank < 3 || !extra_ok {
        let shown: Vec<String> = used.iter().map(|d| d.to_string()).collect();
        return Err(bad(
            name,
            format!(
                "is a {rank}D image (dims {}); only scalar 3D volumes load (a vector or time series is not a volume)",
                shown.join("x")
            ),
        ));
    }
    let dims = UVec3::new(used[0] as u32, used[1] as u32, used[2] as u32);
    let voxels = super::voxel_count(dims, "volume")
        .map_err(|_| bad(name, format!("dims {} have too many voxels", dims_text(dims))))?;
    let data_bytes = voxels * sample.bytes() as u64;

    let mut spacing = [0.0f64; 3];
    for (axis, s) in spacing.iter_mut().enumerate() {
        let p = h.pixdim[axis + 1];
        if !p.is_finite() || p <= 0.0 {
            return Err(bad(
                name,
                format!(
                    "pixdim[{}] (voxel size along {}) is {p}; it must be finite and positive",
                    axis + 1,
                    AXES[axis]
                ),
            ));
        }
        *s = p as f64;
    }
    let to_mm = match h.xyzt_units & 0o7 {
        1 => 1000.0,
        3 => 0.001,
        _ => 1.0,
    };
    let spacing = DVec3::from_array(spacing) * to_mm;
    super::check_spacing(spacing, "volume").map_err(|_| bad(name, format!("voxel size {spacing} mm is unusable")))?;

    let frame = frame_of(&h, to_mm).map_err(|m| bad(name, m))?;

    let offset = h.vox_offset;
    if !offset.is_finite() || offset < DATA_OFFSET as f32 || offset.fract() != 0.0 || offset > 1e9 {
        return Err(bad(name, format!("vox_offset is {offset}; it must be a whole number of at least 352")));
    }
    let (slope, inter) = if h.scl_slope.is_finite() && h.scl_slope != 0.0 {
        (h.scl_slope as f64, if h.scl_inter.is_finite() { h.scl_inter as f64 } else { 0.0 })
    } else {
        (1.0, 0.0)
    };
    Ok(Layout {
        dims,
        spacing,
        sample,
        type_name,
        big_endian: h.endianness == nifti::Endianness::Big,
        data_start: offset as u64,
        data_bytes,
        slope,
        inter,
        frame,
    })
}

/// The volume's frame from the header: sform, else qform, else method 1 (see the module notes).
fn frame_of(h: &NiftiHeader, to_mm: f64) -> std::result::Result<Frame, String> {
    let col = |c: usize| DVec3::new(h.srow_x[c] as f64, h.srow_y[c] as f64, h.srow_z[c] as f64);
    let sform =
        (h.sform_code > 0).then(|| Frame::from_ras(glam::DMat3::from_cols(col(0), col(1), col(2)), col(3) * to_mm));
    let qform = (h.qform_code > 0).then(|| {
        let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let r = Frame::rotation_from_quaternion(h.quatern_b as f64, h.quatern_c as f64, h.quatern_d as f64, qfac);
        let t = DVec3::new(h.quatern_x as f64, h.quatern_y as f64, h.quatern_z as f64) * to_mm;
        Frame::from_ras(r, t)
    });
    match (sform, qform) {
        (Some(Some(f)), _) => Ok(f),
        (_, Some(Some(f))) => Ok(f),
        (Some(None), _) => Err("the sform is sheared or degenerate and there is no usable qform to fall back on; \
             vkdeform needs an orthogonal orientation (resample the volume, e.g. with c3d or ITK)"
            .into()),
        (None, Some(None)) => Err("the qform does not give an orthogonal orientation".into()),
        (None, None) => Ok(Frame::from_ras(glam::DMat3::IDENTITY, DVec3::ZERO).expect("the identity is orthonormal")),
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

fn sample_of(h: &NiftiHeader) -> std::result::Result<(Sample, &'static str), String> {
    let ty = h.data_type().map_err(|_| format!("datatype {} is not a NIfTI-1 datatype", h.datatype))?;
    Ok(match ty {
        NiftiType::Uint8 => (Sample::U8, "uint8"),
        NiftiType::Int8 => (Sample::I8, "int8"),
        NiftiType::Int16 => (Sample::I16, "int16"),
        NiftiType::Uint16 => (Sample::U16, "uint16"),
        NiftiType::Int32 => (Sample::I32, "int32"),
        NiftiType::Uint32 => (Sample::U32, "uint32"),
        NiftiType::Float32 => (Sample::F32, "float32"),
        NiftiType::Float64 => (Sample::F64, "float64"),
        other => {
            return Err(format!(
                "datatype {} ({other:?}) is not supported; use uint8, int8, int16, uint16, int32, uint32, \
                 float32 or float64",
                h.datatype
            ))
        }
    })
}

/// Writes a float32 scalar volume, x fastest, in ITK's default frame; gzipped when `path` ends
/// in `.gz`.
pub fn write_scalar(path: &Path, dims: UVec3, spacing_mm: DVec3, data: &[f32]) -> Result<()> {
    write_scalar_in(path, dims, spacing_mm, &Frame::default(), data)
}

/// As `write_scalar`, placed by `frame` (voxel (0, 0, 0)'s centre at its origin).
pub fn write_scalar_in(path: &Path, dims: UVec3, spacing_mm: DVec3, frame: &Frame, data: &[f32]) -> Result<()> {
    let count = check_output(path, dims, spacing_mm, data.len())?;
    let header = header_bytes([3, dims.x, dims.y, dims.z, 1, 1, 1, 1], spacing_mm, frame, 0);
    write_nifti(path, &header, |w| write_f32_le(w, data.iter().copied(), count))
}

/// Writes a vector field as a NIfTI vector image: intent VECTOR, dim = [5, nx, ny, nz, 1, 3, 1,
/// 1], float32, stored component-major (all x components, then all y, then all z), the layout
/// ITK and 3D Slicer read as a vector image, in ITK's default frame. ITK takes the values as
/// they are, in its LPS world.
pub fn write_vector(path: &Path, dims: UVec3, spacing_mm: DVec3, vectors: &[[f32; 3]]) -> Result<()> {
    write_vector_in(path, dims, spacing_mm, &Frame::default(), vectors, INTENT_VECTOR)
}

/// A displacement field placed by `frame`: intent DISPVECT, the vectors given in LPS mm and
/// stored in RAS, NIfTI's world, as ITK (which negates their first two components on reading)
/// and 3D Slicer expect.
pub fn write_displacement_in(
    path: &Path,
    dims: UVec3,
    spacing_mm: DVec3,
    frame: &Frame,
    vectors_lps: &[[f32; 3]],
) -> Result<()> {
    let ras: Vec<[f32; 3]> = vectors_lps.iter().map(|v| [-v[0], -v[1], v[2]]).collect();
    write_vector_in(path, dims, spacing_mm, frame, &ras, INTENT_DISPVECT)
}

/// As `write_vector`, placed by `frame`, with `intent`; the values are written as given.
pub fn write_vector_in(
    path: &Path,
    dims: UVec3,
    spacing_mm: DVec3,
    frame: &Frame,
    vectors: &[[f32; 3]],
    intent: i16,
) -> Result<()> {
    let count = check_output(path, dims, spacing_mm, vectors.len())?;
    let header = header_bytes([5, dims.x, dims.y, dims.z, 1, 3, 1, 1], spacing_mm, frame, intent);
    write_nifti(path, &header, |w| {
        let components = (0..3).flat_map(|c| vectors.iter().map(move |v| v[c]));
        write_f32_le(w, components, count * 3)
    })
}

fn check_output(path: &Path, dims: UVec3, spacing: DVec3, len: usize) -> Result<usize> {
    let name = path.display();
    super::check_dims(dims, "volume")?;
    super::check_spacing(spacing, "volume")?;
    if dims.max_element() > i16::MAX as u32 {
        return Err(Error::input("volume", format!("{name}: NIfTI-1 dims are at most 32767, got {dims}")));
    }
    let count = super::voxel_count(dims, "volume")?;
    if len as u64 != count {
        return Err(Error::input("volume", format!("{name}: {len} values do not fill dims {dims} ({count} voxels)")));
    }
    Ok(len)
}

fn write_nifti(path: &Path, header: &[u8], body: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> Result<()> {
    let gz = path.file_name().is_some_and(|n| n.to_string_lossy().to_ascii_lowercase().ends_with(".gz"));
    write_atomic(path, |w| {
        if gz {
            let mut enc = GzEncoder::new(w, Compression::fast());
            enc.write_all(header)?;
            body(&mut enc)?;
            enc.finish().map(|_| ())
        } else {
            w.write_all(header)?;
            body(w)
        }
    })
}

/// The 348-byte little-endian header plus the 4 zero bytes that say "no extensions".
fn header_bytes(dim: [u32; 8], spacing: DVec3, frame: &Frame, intent: i16) -> Vec<u8> {
    let mut b = vec![0u8; DATA_OFFSET];
    let put = |b: &mut Vec<u8>, at: usize, bytes: &[u8]| b[at..at + bytes.len()].copy_from_slice(bytes);
    let s = spacing.as_vec3();
    put(&mut b, 0, &(HEADER_LEN as i32).to_le_bytes());
    b[38] = b'r'; // regular
    for (i, d) in dim.iter().enumerate() {
        put(&mut b, 40 + 2 * i, &(*d as i16).to_le_bytes());
    }
    put(&mut b, 68, &intent.to_le_bytes());
    put(&mut b, 70, &16i16.to_le_bytes()); // datatype float32
    put(&mut b, 72, &32i16.to_le_bytes()); // bitpix
    let ([qb, qc, qd], qfac) = frame.nifti_quaternion();
    let pixdim = [qfac as f32, s.x, s.y, s.z, 1.0, 1.0, 1.0, 1.0];
    for (i, p) in pixdim.iter().enumerate() {
        put(&mut b, 76 + 4 * i, &p.to_le_bytes());
    }
    put(&mut b, 108, &(DATA_OFFSET as f32).to_le_bytes()); // vox_offset
    put(&mut b, 112, &1.0f32.to_le_bytes()); // scl_slope
    b[123] = UNITS_MM;
    put(&mut b, 148, b"vkdeform");
    put(&mut b, 252, &XFORM_SCANNER_ANAT.to_le_bytes()); // qform_code
    put(&mut b, 254, &XFORM_SCANNER_ANAT.to_le_bytes()); // sform_code
    let o = frame.origin_ras();
    for (i, v) in [qb, qc, qd, o.x, o.y, o.z].iter().enumerate() {
        put(&mut b, 256 + 4 * i, &(*v as f32).to_le_bytes()); // quatern_b, c, d, qoffset_x, y, z
    }
    // srow: RAS = direction_ras · diag(spacing) · index + origin_ras.
    let d = frame.direction_ras();
    for r in 0..3 {
        let row = [d.x_axis[r] * spacing.x, d.y_axis[r] * spacing.y, d.z_axis[r] * spacing.z, o[r]];
        for (c, v) in row.iter().enumerate() {
            put(&mut b, 280 + 16 * r + 4 * c, &(*v as f32).to_le_bytes());
        }
    }
    put(&mut b, 344, b"n+1\0");
    b
}

fn dims_text(d: UVec3) -> String {
    format!("{}x{}x{}", d.x, d.y, d.z)
}

fn to_usize(n: u64, name: &str) -> Result<usize> {
    usize::try_from(n).map_err(|_| bad(name, format!("{n} bytes do not fit in memory on this machine")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("vkdeform-nifti-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn header_round_trips_through_the_crate() {
        let b = header_bytes([3, 4, 5, 6, 1, 1, 1, 1], DVec3::new(0.5, 1.0, 2.5), &Frame::default(), 0);
        let h = NiftiHeader::from_reader(&b[..HEADER_LEN]).unwrap();
        assert_eq!(h.dim, [3, 4, 5, 6, 1, 1, 1, 1]);
        assert_eq!(h.datatype, 16);
        assert_eq!(&h.pixdim[1..4], &[0.5, 1.0, 2.5]);
        assert_eq!(h.srow_z, [0.0, 0.0, 2.5, 0.0]);
        assert_eq!(h.vox_offset, 352.0);
        assert_eq!(h.xyzt_units, UNITS_MM);
    }

    #[test]
    fn decode_scales_and_refuses_nan() {
        let v = decode(&[1, 0, 0xff, 0xff], Sample::I16, false, 2.0, -1024.0, "t").unwrap();
        assert_eq!(v, vec![-1022.0, -1026.0]);
        let e = decode(&f32::NAN.to_le_bytes(), Sample::F32, false, 1.0, 0.0, "t").unwrap_err().to_string();
        assert!(e.contains("voxel 0 is not a finite number"), "{e}");
    }

    #[test]
    fn writes_scalar_and_reads_it_back_gzipped() {
        let d = dir("gz");
        let p = d.join("a.nii.gz");
        let data: Vec<f32> = (0..24).map(|i| i as f32 - 3.5).collect();
        write_scalar(&p, UVec3::new(2, 3, 4), DVec3::new(0.5, 0.75, 3.0), &data).unwrap();
        assert_eq!(std::fs::read(&p).unwrap()[..2], [0x1f, 0x8b]);
        let v = load(&p).unwrap();
        assert_eq!((v.dims, v.spacing, v.data), (UVec3::new(2, 3, 4), DVec3::new(0.5, 0.75, 3.0), data));
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1, "no temporary file is left behind");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn vector_image_is_refused_as_a_volume() {
        let d = dir("vec");
        let p = d.join("v.nii");
        write_vector(&p, UVec3::new(2, 1, 1), DVec3::ONE, &[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let floats: Vec<f32> =
            bytes[DATA_OFFSET..].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(floats, vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("is a 5D image (dims 2x1x1x1x3)"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn writer_refuses_what_nifti_cannot_hold() {
        let e = write_scalar(Path::new("x.nii"), UVec3::new(40000, 1, 1), DVec3::ONE, &vec![0.0; 40000]);
        assert!(e.unwrap_err().to_string().contains("at most 32767"));
        let e = write_scalar(Path::new("x.nii"), UVec3::new(2, 1, 1), DVec3::ONE, &[0.0]);
        assert!(e.unwrap_err().to_string().contains("1 values do not fill"));
    }
}
