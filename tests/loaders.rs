//! Volume file loaders and writers (NIfTI-1, MetaImage, NRRD), CPU only: round trips, hand-built
//! files, refusals with their messages, and random corruptions that must never panic.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use flate2::write::{GzEncoder, ZlibEncoder};
use flate2::Compression;
use glam::{DVec3, UVec3};
use proptest::prelude::*;
use vkdeform::volume::metaimage::{self, MetaType};
use vkdeform::volume::{load_file, nifti, nrrd, Volume};
use vkdeform::Error;

use common::fuzz::{apply, edit_strategy};

// ---- helpers -------------------------------------------------------------------------------------

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("vkdeform-loaders-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    fn file(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    fn entries(&self) -> usize {
        std::fs::read_dir(&self.0).unwrap().count()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = GzEncoder::new(Vec::new(), Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut e = ZlibEncoder::new(Vec::new(), Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// Loads `path`, expects a user-input refusal whose text contains every one of `want`.
#[track_caller]
fn refused(path: &Path, want: &[&str]) -> String {
    let e = match load_file(path) {
        Ok(v) => panic!("{} loaded ({}) but should be refused", path.display(), v.dims),
        Err(e) => e,
    };
    assert!(e.is_user_input(), "{e} is not a user-input error");
    let text = e.to_string();
    for w in want {
        assert!(text.contains(w), "`{text}` lacks `{w}`");
    }
    text
}

fn ramp(n: usize) -> Vec<f32> {
    (0..n).map(|i| i as f32 * 1.5 - 7.25).collect()
}

fn sample_volume() -> Volume {
    let dims = UVec3::new(4, 3, 2);
    Volume::new(dims, DVec3::new(0.5, 0.75, 2.5), ramp(24), "test").unwrap()
}

/// A NIfTI-1 header built field by field from the standard's offsets, independent of the writer.
#[derive(Clone)]
struct Nii {
    dim: [i16; 8],
    datatype: i16,
    bitpix: i16,
    pixdim: [f32; 8],
    vox_offset: f32,
    slope: f32,
    inter: f32,
    big: bool,
}

impl Nii {
    fn new(dims: [i16; 3], datatype: i16, bitpix: i16) -> Self {
        Nii {
            dim: [3, dims[0], dims[1], dims[2], 1, 1, 1, 1],
            datatype,
            bitpix,
            pixdim: [1.0, 0.5, 0.75, 2.5, 1.0, 1.0, 1.0, 1.0],
            vox_offset: 352.0,
            slope: 1.0,
            inter: 0.0,
            big: false,
        }
    }

    fn header(&self) -> Vec<u8> {
        let mut b = vec![0u8; 352];
        let big = self.big;
        let mut put = |at: usize, le: &[u8]| {
            let mut v = le.to_vec();
            if big {
                v.reverse();
            }
            b[at..at + v.len()].copy_from_slice(&v);
        };
        put(0, &348i32.to_le_bytes());
        for (i, d) in self.dim.iter().enumerate() {
            put(40 + 2 * i, &d.to_le_bytes());
        }
        put(70, &self.datatype.to_le_bytes());
        put(72, &self.bitpix.to_le_bytes());
        for (i, p) in self.pixdim.iter().enumerate() {
            put(76 + 4 * i, &p.to_le_bytes());
        }
        put(108, &self.vox_offset.to_le_bytes());
        put(112, &self.slope.to_le_bytes());
        put(116, &self.inter.to_le_bytes());
        b[123] = 2; // mm
        b[344..348].copy_from_slice(b"n+1\0");
        b
    }

    fn with(&self, data: &[u8]) -> Vec<u8> {
        [self.header(), data.to_vec()].concat()
    }
}

fn i16_bytes(values: &[i16], big: bool) -> Vec<u8> {
    values.iter().flat_map(|v| if big { v.to_be_bytes() } else { v.to_le_bytes() }).collect()
}

fn f32_le(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

// ---- NIfTI ---------------------------------------------------------------------------------------

#[test]
fn nifti_round_trips_float_plain_and_gzipped() {
    let dir = TempDir::new("nii-rt");
    let v = sample_volume();
    for name in ["a.nii", "b.nii.gz"] {
        let p = dir.path(name);
        nifti::write_scalar(&p, v.dims, v.spacing, &v.data).unwrap();
        let back = load_file(&p).unwrap();
        assert_eq!((back.dims, back.spacing, &back.data), (v.dims, v.spacing, &v.data), "{name}");
        assert_eq!(back.source, p.display().to_string());
    }
    assert_eq!(std::fs::read(dir.path("b.nii.gz")).unwrap()[..2], [0x1f, 0x8b]);
    assert_eq!(std::fs::metadata(dir.path("a.nii")).unwrap().len(), 352 + 24 * 4);
    // Overwriting replaces the file and leaves no temporary behind.
    nifti::write_scalar(&dir.path("a.nii"), UVec3::ONE, DVec3::ONE, &[42.0]).unwrap();
    assert_eq!(load_file(&dir.path("a.nii")).unwrap().data, vec![42.0]);
    assert_eq!(dir.entries(), 2);
}

#[test]
fn nifti_header_geometry_is_the_default_lps_frame_in_ras() {
    let dir = TempDir::new("nii-geom");
    let p = dir.path("g.nii");
    nifti::write_scalar(&p, UVec3::new(2, 2, 2), DVec3::new(0.5, 0.75, 2.5), &[0.0; 8]).unwrap();
    let b = std::fs::read(&p).unwrap();
    let f = |at: usize| f32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    let i = |at: usize| i16::from_le_bytes(b[at..at + 2].try_into().unwrap());
    assert_eq!((i(70), i(72), f(108), b[123]), (16, 32, 352.0, 2));
    assert_eq!((i(252), i(254)), (1, 1), "qform and sform set");
    // ITK's default frame (index axes along L, P, S) is diag(-1, -1, 1) in NIfTI's RAS: a half
    // turn about z, quaternion (b, c, d) = (0, 0, 1), qfac 1.
    assert_eq!([f(76), f(256), f(260), f(264)], [1.0, 0.0, 0.0, 1.0], "qfac and quaternion");
    let srow: Vec<f32> = (0..12).map(|k| f(280 + 4 * k)).collect();
    assert_eq!(srow, vec![-0.5, 0.0, 0.0, 0.0, 0.0, -0.75, 0.0, 0.0, 0.0, 0.0, 2.5, 0.0]);
    let v = load_file(&p).unwrap();
    assert_eq!(v.frame, vkdeform::volume::Frame::default());
}

fn oblique_frame() -> vkdeform::volume::Frame {
    let r = glam::DMat3::from_rotation_x(0.4) * glam::DMat3::from_rotation_z(-0.7);
    // Left-handed (the third axis flipped), as many scanners write.
    vkdeform::volume::Frame::new(DVec3::new(-20.5, 13.25, 7.0), [r.x_axis, r.y_axis, -r.z_axis]).unwrap()
}

fn assert_frame_near(a: &vkdeform::volume::Frame, b: &vkdeform::volume::Frame, tol: f64) {
    let d = a.direction - b.direction;
    let worst = [d.x_axis, d.y_axis, d.z_axis].iter().map(|c| c.abs().max_element()).fold(0.0, f64::max);
    assert!(worst < tol && (a.origin - b.origin).abs().max_element() < tol, "{a:?} against {b:?}");
}

#[test]
fn oblique_frames_round_trip_through_every_writer() {
    let dir = TempDir::new("frames");
    let v = sample_volume().with_frame(oblique_frame());
    let nii = dir.path("o.nii.gz");
    nifti::write_scalar_in(&nii, v.dims, v.spacing, &v.frame, &v.data).unwrap();
    let mha = dir.path("o.mha");
    metaimage::write(&mha, &v, MetaType::Float).unwrap();
    let nrrd_path = dir.path("o.nrrd");
    nrrd::write(&nrrd_path, &v).unwrap();
    // NIfTI holds f32 (qform and sform); MetaImage and NRRD hold decimal text.
    for (p, tol) in [(&nii, 1e-6), (&mha, 1e-12), (&nrrd_path, 1e-12)] {
        let back = load_file(p).unwrap();
        assert_frame_near(&back.frame, &v.frame, tol);
        assert_eq!(back.data, v.data, "{}", p.display());
        assert!((back.spacing - v.spacing).abs().max_element() < 1e-6, "{}", p.display());
    }
}

#[test]
fn hand_written_orientations_read_as_itk_reads_them() {
    let dir = TempDir::new("hand-frames");
    // MetaImage: TransformMatrix lists axis 0's direction first; Offset is LPS.
    let mha = dir.file(
        "t.mha",
        &[
            b"ObjectType = Image\nNDims = 3\nDimSize = 1 1 1\nElementType = MET_UCHAR\n\
              TransformMatrix = 0 1 0 -1 0 0 0 0 1\nOffset = 1 2 3\nElementDataFile = LOCAL\n"
                .as_slice(),
            &[7u8],
        ]
        .concat(),
    );
    let f = load_file(&mha).unwrap().frame;
    assert_eq!((f.direction.x_axis, f.direction.y_axis, f.origin), (DVec3::Y, -DVec3::X, DVec3::new(1.0, 2.0, 3.0)));
    // NRRD in RAS: x and y negated into LPS; the spacing is each direction's length.
    let nrrd_path = dir.file(
        "t.nrrd",
        &[
            b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n\
              space: right-anterior-superior\nspace directions: (2,0,0) (0,3,0) (0,0,4)\n\
              space origin: (10,20,30)\n\n"
                .as_slice(),
            &[7u8],
        ]
        .concat(),
    );
    let v = load_file(&nrrd_path).unwrap();
    assert_eq!(v.spacing, DVec3::new(2.0, 3.0, 4.0));
    assert_eq!(v.frame.origin, DVec3::new(-10.0, -20.0, 30.0));
    assert_eq!(v.frame.direction, glam::DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)));
    // Sheared axes are refused, naming the problem.
    let sheared = dir.file(
        "s.mha",
        &[
            b"ObjectType = Image\nNDims = 3\nDimSize = 1 1 1\nElementType = MET_UCHAR\n\
              TransformMatrix = 1 0 0 1 1 0 0 0 1\nElementDataFile = LOCAL\n"
                .as_slice(),
            &[7u8],
        ]
        .concat(),
    );
    refused(&sheared, &["TransformMatrix is not orthogonal"]);
}

#[test]
fn nifti_vector_image_has_the_itk_layout() {
    let dir = TempDir::new("nii-vec");
    let p = dir.path("disp.nii.gz");
    let vectors: Vec<[f32; 3]> = (0..6).map(|i| [i as f32, 10.0 + i as f32, -(i as f32)]).collect();
    nifti::write_vector(&p, UVec3::new(3, 2, 1), DVec3::new(1.0, 2.0, 3.0), &vectors).unwrap();
    let mut b = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&std::fs::read(&p).unwrap()[..]), &mut b).unwrap();
    let i = |at: usize| i16::from_le_bytes(b[at..at + 2].try_into().unwrap());
    let dim: Vec<i16> = (0..8).map(|k| i(40 + 2 * k)).collect();
    assert_eq!(dim, vec![5, 3, 2, 1, 1, 3, 1, 1]);
    assert_eq!((i(68), i(70)), (1007, 16), "intent VECTOR, float32");
    let data: Vec<f32> = b[352..].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    let expect: Vec<f32> = (0..3).flat_map(|c| vectors.iter().map(move |v| v[c])).collect();
    assert_eq!(data, expect, "component-major");
    refused(&p, &["is a 5D image", "only scalar 3D volumes load"]);
}

#[test]
fn nifti_hand_built_int16_with_slope_and_intercept() {
    let dir = TempDir::new("nii-scl");
    let mut h = Nii::new([2, 2, 1], 4, 16);
    h.slope = 2.0;
    h.inter = -1024.0;
    let raw = [0i16, 1, -1, 1000];
    let p = dir.file("scl.nii", &h.with(&i16_bytes(&raw, false)));
    let v = load_file(&p).unwrap();
    assert_eq!(v.dims, UVec3::new(2, 2, 1));
    assert_eq!(v.spacing, DVec3::new(0.5, 0.75, 2.5));
    assert_eq!(v.data, vec![-1024.0, -1022.0, -1026.0, 976.0]);

    // Slope 0 means unscaled; so does the NaN nibabel writes.
    for slope in [0.0, f32::NAN] {
        h.slope = slope;
        let p = dir.file("unscaled.nii", &h.with(&i16_bytes(&raw, false)));
        assert_eq!(load_file(&p).unwrap().data, vec![0.0, 1.0, -1.0, 1000.0], "slope {slope}");
    }

    // Big-endian header and data.
    let mut big = Nii::new([2, 2, 1], 4, 16);
    big.big = true;
    let p = dir.file("big.nii", &big.with(&i16_bytes(&raw, true)));
    assert_eq!(load_file(&p).unwrap().data, vec![0.0, 1.0, -1.0, 1000.0]);
}

#[test]
fn nifti_hand_built_gzip_with_every_datatype() {
    let dir = TempDir::new("nii-types");
    let values = [0u8, 1, 2, 100];
    let cases: [(i16, i16, Vec<u8>, [f32; 4]); 8] = [
        (2, 8, values.to_vec(), [0.0, 1.0, 2.0, 100.0]),
        (256, 8, vec![0, 1, 0xff, 0x80], [0.0, 1.0, -1.0, -128.0]),
        (4, 16, i16_bytes(&[0, 1, -1, -32768], false), [0.0, 1.0, -1.0, -32768.0]),
        (512, 16, [0u16, 1, 65535, 300].iter().flat_map(|v| v.to_le_bytes()).collect(), [0.0, 1.0, 65535.0, 300.0]),
        (8, 32, [0i32, -5, 70000, 1].iter().flat_map(|v| v.to_le_bytes()).collect(), [0.0, -5.0, 70000.0, 1.0]),
        (768, 32, [0u32, 5, 70000, 1].iter().flat_map(|v| v.to_le_bytes()).collect(), [0.0, 5.0, 70000.0, 1.0]),
        (16, 32, f32_le(&[0.5, -0.25, 1e6, 3.0]), [0.5, -0.25, 1e6, 3.0]),
        (64, 64, [0.5f64, -0.25, 1e6, 3.0].iter().flat_map(|v| v.to_le_bytes()).collect(), [0.5, -0.25, 1e6, 3.0]),
    ];
    for (datatype, bitpix, data, want) in cases {
        let h = Nii::new([4, 1, 1], datatype, bitpix);
        let p = dir.file("t.nii.gz", &gzip(&h.with(&data)));
        let v = load_file(&p).unwrap_or_else(|e| panic!("datatype {datatype}: {e}"));
        assert_eq!(v.data, want.to_vec(), "datatype {datatype}");
    }
}

#[test]
fn nifti_refusals() {
    let dir = TempDir::new("nii-bad");
    let good = Nii::new([2, 2, 2], 4, 16);
    let data = i16_bytes(&[7; 8], false);

    let p = dir.file("trunc.nii", &good.with(&data[..10]));
    refused(&p, &["trunc.nii", "header says 2x2x2 int16 (16 bytes at offset 352)", "holds 10 bytes after the header"]);
    let p = dir.file("long.nii", &good.with(&[data.clone(), vec![0; 4]].concat()));
    refused(&p, &["holds 20 bytes after the header"]);
    let p = dir.file("short-header.nii", &good.header()[..200]);
    refused(&p, &["200 bytes, less than the 348-byte NIfTI-1 header"]);
    let p = dir.file("trunc.nii.gz", &gzip(&good.with(&data[..10])));
    refused(&p, &["the decompressed file holds 10 bytes after the header"]);
    let p = dir.file("long.nii.gz", &gzip(&good.with(&[data.clone(), vec![0; 4]].concat())));
    refused(&p, &["holds more than that"]);

    let mut h = good.clone();
    h.datatype = 32;
    h.bitpix = 64;
    refused(&dir.file("complex.nii", &h.with(&[0; 64])), &["datatype 32 (Complex64) is not supported"]);
    h.datatype = 128;
    h.bitpix = 24;
    refused(&dir.file("rgb.nii", &h.with(&[0; 24])), &["datatype 128 (Rgb24) is not supported"]);
    h.datatype = 3;
    refused(&dir.file("odd.nii", &h.with(&[0; 24])), &["datatype 3 is not a NIfTI-1 datatype"]);
    let mut h = good.clone();
    h.bitpix = 8;
    refused(&dir.file("bitpix.nii", &h.with(&data)), &["bitpix is 8 but datatype int16 has 16 bits"]);

    let mut h = good.clone();
    h.dim[2] = 0;
    refused(&dir.file("zero.nii", &h.with(&[])), &["dim[2] is 0; every dimension must be at least 1"]);
    h.dim[2] = -4;
    refused(&dir.file("neg.nii", &h.with(&[])), &["dim[2] is -4"]);
    let mut h = good.clone();
    h.dim = [3, 32767, 32767, 32767, 1, 1, 1, 1];
    refused(&dir.file("huge.nii", &h.with(&data)), &["dims 32767x32767x32767 have too many voxels"]);
    let mut h = good.clone();
    h.dim = [4, 2, 2, 2, 3, 1, 1, 1];
    refused(&dir.file("4d.nii", &h.with(&data)), &["is a 4D image (dims 2x2x2x3)"]);
    h.dim = [2, 2, 2, 1, 1, 1, 1, 1];
    refused(&dir.file("2d.nii", &h.with(&data)), &["is a 2D image"]);

    for (axis, bad) in [(1usize, -1.0f32), (2, f32::NAN), (3, f32::INFINITY), (1, 0.0)] {
        let mut h = good.clone();
        h.pixdim[axis] = bad;
        let text = refused(&dir.file("pixdim.nii", &h.with(&data)), &["must be finite and positive"]);
        assert!(text.contains(&format!("pixdim[{axis}]")), "{text}");
    }
    let mut h = good.clone();
    h.vox_offset = 100.0;
    refused(&dir.file("offset.nii", &h.with(&data)), &["vox_offset is 100"]);

    let mut bytes = good.with(&data);
    bytes[344..348].copy_from_slice(b"ni1\0");
    refused(&dir.file("pair.nii", &bytes), &["header of a .hdr/.img pair"]);
    bytes[344..348].copy_from_slice(b"xyz\0");
    refused(&dir.file("magic.nii", &bytes), &["not a NIfTI-1 file"]);
    let mut nifti2 = vec![0u8; 600];
    nifti2[..4].copy_from_slice(&540i32.to_le_bytes());
    refused(&dir.file("two.nii", &nifti2), &["NIfTI-2"]);

    let mut gz = gzip(&Nii::new([20, 20, 1], 4, 16).with(&i16_bytes(&(0..400).collect::<Vec<_>>(), false)));
    let mid = gz.len() / 2;
    gz[mid] ^= 0x55;
    gz[mid + 1] ^= 0xaa;
    refused(&dir.file("corrupt.nii.gz", &gz), &["gzip stream is corrupt or truncated"]);
    let gz = gzip(&good.with(&data));
    refused(&dir.file("cut.nii.gz", &gz[..gz.len() - 10]), &["gzip stream is corrupt or truncated"]);

    let h = Nii::new([1, 1, 1], 16, 32);
    refused(&dir.file("nan.nii", &h.with(&f32::NAN.to_le_bytes())), &["voxel 0 is not a finite number"]);
    let e = load_file(&dir.path("missing.nii")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }) && e.is_user_input(), "{e}");
}

// ---- MetaImage -----------------------------------------------------------------------------------

#[test]
fn metaimage_round_trips_float_and_short() {
    let dir = TempDir::new("mha-rt");
    let v = sample_volume();
    let p = dir.path("f.mha");
    metaimage::write(&p, &v, MetaType::Float).unwrap();
    let back = load_file(&p).unwrap();
    assert_eq!((back.dims, back.spacing, &back.data), (v.dims, v.spacing, &v.data));

    let mut ints = v.clone();
    ints.data = (0..24).map(|i| (i * 137 - 1500) as f32).collect();
    let p = dir.path("s.mha");
    metaimage::write(&p, &ints, MetaType::Short).unwrap();
    let back = load_file(&p).unwrap();
    assert_eq!((back.dims, back.spacing, &back.data), (ints.dims, ints.spacing, &ints.data));
    let text = String::from_utf8_lossy(&std::fs::read(&p).unwrap()[..300]).into_owned();
    assert!(text.contains("ElementType = MET_SHORT\nElementDataFile = LOCAL\n"), "{text}");

    // Rounded and clamped to int16.
    ints.data[0] = 40000.0;
    ints.data[1] = -1.6;
    ints.data[2] = -99999.0;
    metaimage::write(&p, &ints, MetaType::Short).unwrap();
    assert_eq!(load_file(&p).unwrap().data[..3], [32767.0, -2.0, -32768.0]);
    assert_eq!(dir.entries(), 2);
}

const MHA_SHORT: &str = "ObjectType = Image\nNDims = 3\nBinaryData = True\nDimSize = 2 2 2\n\
                         ElementSpacing = 0.5 0.75 2.5\nElementType = MET_SHORT\n";

#[test]
fn metaimage_compressed_and_detached() {
    let dir = TempDir::new("mha-z");
    let raw: Vec<i16> = vec![-1000, -500, 0, 1, 2, 3, 400, 32767];
    let want: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
    let packed = zlib(&i16_bytes(&raw, false));
    let header =
        format!("{MHA_SHORT}CompressedData = True\nCompressedDataSize = {}\nElementDataFile = LOCAL\n", packed.len());
    let p = dir.file("z.mha", &[header.as_bytes(), &packed].concat());
    let v = load_file(&p).unwrap();
    assert_eq!((v.dims, v.spacing, &v.data), (UVec3::new(2, 2, 2), DVec3::new(0.5, 0.75, 2.5), &want));

    // gzip instead of zlib, no CompressedDataSize, CRLF lines.
    let header = format!("{MHA_SHORT}CompressedData = True\nElementDataFile = LOCAL\n").replace('\n', "\r\n");
    let p = dir.file("gz.mha", &[header.as_bytes(), &gzip(&i16_bytes(&raw, false))].concat());
    assert_eq!(load_file(&p).unwrap().data, want);

    // Detached big-endian data with a header to skip.
    dir.file("d.raw", &[vec![9u8; 5], i16_bytes(&raw, true)].concat());
    let header = format!("{MHA_SHORT}BinaryDataByteOrderMSB = True\nHeaderSize = 5\nElementDataFile = d.raw\n");
    let p = dir.file("d.mhd", header.as_bytes());
    assert_eq!(load_file(&p).unwrap().data, want);
    let p = dir.file("end.mhd", header.replace("HeaderSize = 5", "HeaderSize = -1").as_bytes());
    assert_eq!(load_file(&p).unwrap().data, want);
}

#[test]
fn metaimage_refusals() {
    let dir = TempDir::new("mha-bad");
    let data = i16_bytes(&[1; 8], false);
    let local =
        |extra: &str| [format!("{MHA_SHORT}{extra}ElementDataFile = LOCAL\n").into_bytes(), data.clone()].concat();

    let p = dir.file("trunc.mha", &local("")[..local("").len() - 3]);
    refused(&p, &["trunc.mha", "header says DimSize 2x2x2 MET_SHORT (16 bytes) but the file holds 13 bytes of data"]);
    let p = dir.file("long.mha", &[local(""), vec![0; 2]].concat());
    refused(&p, &["the file holds 18 bytes of data"]);
    let fix = |from: &str, to: &str| local("").replace_str(from, to);
    refused(
        &dir.file("t1.mha", &fix("MET_SHORT", "MET_FLOAT_ARRAY")),
        &["ElementType MET_FLOAT_ARRAY is not supported"],
    );
    refused(&dir.file("t2.mha", &fix("MET_SHORT", "MET_LONG_LONG")), &["ElementType MET_LONG_LONG is not supported"]);
    refused(&dir.file("nd.mha", &fix("NDims = 3", "NDims = 4")), &["NDims is 4; only 3D images are supported"]);
    refused(&dir.file("nokey.mha", &fix("DimSize = 2 2 2\n", "")), &["missing required key DimSize"]);
    refused(&dir.file("notype.mha", &fix("ElementType = MET_SHORT\n", "")), &["missing required key ElementType"]);
    refused(&dir.file("zero.mha", &fix("DimSize = 2 2 2", "DimSize = 2 0 2")), &["DimSize 2x0x2 has a zero dimension"]);
    refused(
        &dir.file("huge.mha", &fix("DimSize = 2 2 2", "DimSize = 4294967295 4294967295 4294967295")),
        &["DimSize 4294967295x4294967295x4294967295 has too many voxels"],
    );
    refused(&dir.file("big.mha", &fix("DimSize = 2 2 2", "DimSize = 2 2 99999999999")), &["DimSize must be 3 numbers"]);
    refused(
        &dir.file("num.mha", &fix("DimSize = 2 2 2", "DimSize = 2 two 2")),
        &["DimSize must be 3 numbers, got `2 two 2`"],
    );
    for bad in ["0.5 nan 2.5", "0.5 -0.75 2.5", "0.5 0 2.5", "0.5 inf 2.5"] {
        let p = dir.file("sp.mha", &fix("0.5 0.75 2.5", bad));
        refused(&p, &[&format!("ElementSpacing is `{bad}`; spacing must be finite and positive")]);
    }
    refused(&dir.file("ch.mha", &local("ElementNumberOfChannels = 3\n")), &["ElementNumberOfChannels is 3"]);
    refused(&dir.file("ascii.mha", &fix("BinaryData = True", "BinaryData = False")), &["ASCII MetaImage data"]);
    refused(&dir.file("no-edf.mha", MHA_SHORT.as_bytes()), &["missing required key ElementDataFile"]);

    let packed = zlib(&i16_bytes(&(0..800).collect::<Vec<_>>(), false));
    let mut corrupt = packed.clone();
    let mid = corrupt.len() / 2;
    corrupt[mid] ^= 0xff;
    corrupt[mid + 1] ^= 0x0f;
    let z = |body: &[u8]| {
        let header =
            format!("{}CompressedData = True\nElementDataFile = LOCAL\n", MHA_SHORT.replace("2 2 2", "20 20 2"));
        [header.as_bytes(), body].concat()
    };
    refused(&dir.file("corrupt.mha", &z(&corrupt)), &["zlib stream is corrupt or truncated"]);
    refused(&dir.file("cut.mha", &z(&packed[..packed.len() / 2])), &["zlib stream is corrupt or truncated"]);
    let small = zlib(&data[..10]);
    refused(&dir.file("few.mha", &z(&small)), &["the compressed data inflates to 10 bytes"]);
    let sized = [
        format!("{MHA_SHORT}CompressedData = True\nCompressedDataSize = 3\nElementDataFile = LOCAL\n").into_bytes(),
        zlib(&data),
    ]
    .concat();
    refused(&dir.file("size.mha", &sized), &["CompressedDataSize is 3 but the file holds"]);

    // Detached: size mismatch, missing file, keys after ElementDataFile.
    dir.file("d.raw", &data[..12]);
    let p = dir.file("d.mhd", format!("{MHA_SHORT}ElementDataFile = d.raw\n").as_bytes());
    refused(&p, &["d.mhd", "(16 bytes) but", "d.raw holds 12"]);
    let p = dir.file("m.mhd", format!("{MHA_SHORT}ElementDataFile = missing.raw\n").as_bytes());
    let e = load_file(&p).unwrap_err();
    assert!(matches!(e, Error::Io { .. }) && e.is_user_input() && e.to_string().contains("missing.raw"), "{e}");
    let p = dir.file("late.mhd", format!("{MHA_SHORT}ElementDataFile = d.raw\nOffset = 0 0 0\n").as_bytes());
    refused(&p, &["line 8: ElementDataFile must be the last header key"]);
}

trait ReplaceStr {
    fn replace_str(self, from: &str, to: &str) -> Vec<u8>;
}

impl ReplaceStr for Vec<u8> {
    /// Replaces the first `from` in the text header part.
    fn replace_str(self, from: &str, to: &str) -> Vec<u8> {
        let at = self.windows(from.len()).position(|w| w == from.as_bytes()).expect("pattern present");
        [&self[..at], to.as_bytes(), &self[at + from.len()..]].concat()
    }
}

// ---- NRRD ----------------------------------------------------------------------------------------

#[test]
fn nrrd_round_trips_float() {
    let dir = TempDir::new("nrrd-rt");
    let v = sample_volume();
    let p = dir.path("v.nrrd");
    nrrd::write(&p, &v).unwrap();
    let back = load_file(&p).unwrap();
    assert_eq!((back.dims, back.spacing, &back.data), (v.dims, v.spacing, &v.data));
    let text = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
    assert!(text.starts_with("NRRD0004\n"));
    assert!(text.contains("space: left-posterior-superior\n"));
    assert!(text.contains("space directions: (0.5,0,0) (0,0.75,0) (0,0,2.5)\n"), "{text}");
    assert!(text.contains("type: float\n") && text.contains("endian: little\n") && text.contains("encoding: raw\n"));
    assert_eq!(dir.entries(), 1);
}

const NHDR_SHORT: &str = "NRRD0004\n# a comment\ntype: short\ndimension: 3\nsizes: 2 2 2\nendian: big\n\
                          space: left-posterior-superior\nspace directions: (0.5,0,0) (0,0.75,0) (0,0,-2.5)\n\
                          Segment0_Name:=ignored\n";

#[test]
fn nrrd_detached_big_endian_and_gzip() {
    let dir = TempDir::new("nrrd-z");
    let raw: Vec<i16> = vec![-1000, -500, 0, 1, 2, 3, 400, 32767];
    let want: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
    dir.file("v.raw", &i16_bytes(&raw, true));
    let p = dir.file("v.nhdr", format!("{NHDR_SHORT}encoding: raw\ndata file: v.raw\n").as_bytes());
    let v = load_file(&p).unwrap();
    assert_eq!((v.dims, v.spacing, &v.data), (UVec3::new(2, 2, 2), DVec3::new(0.5, 0.75, 2.5), &want));

    // Byte and line skips, the spellings Slicer and teem use.
    dir.file("s.raw", &[b"junk line\n".to_vec(), vec![0; 3], i16_bytes(&raw, true)].concat());
    let header = format!("{NHDR_SHORT}encoding: raw\nline skip: 1\nbyte skip: 3\ndata file: s.raw\n")
        .replace("type: short", "type: signed short int");
    assert_eq!(load_file(&dir.file("s.nhdr", header.as_bytes())).unwrap().data, want);
    let header = format!("{NHDR_SHORT}encoding: raw\nbyte skip: -1\ndata file: s.raw\n");
    assert_eq!(load_file(&dir.file("e.nhdr", header.as_bytes())).unwrap().data, want);

    // Attached gzip, with spacings instead of directions.
    let header = format!("{NHDR_SHORT}encoding: gzip\n\n")
        .replace("space directions: (0.5,0,0) (0,0.75,0) (0,0,-2.5)", "spacings: 0.5 0.75 2.5");
    let p = dir.file("z.nrrd", &[header.into_bytes(), gzip(&i16_bytes(&raw, true))].concat());
    let v = load_file(&p).unwrap();
    assert_eq!((v.spacing, &v.data), (DVec3::new(0.5, 0.75, 2.5), &want));

    // 4D with a leading axis of size 1, little-endian uchar.
    let header = "NRRD0005\ntype: uint8\ndimension: 4\nsizes: 1 2 1 1\nencoding: raw\n\
                  space directions: none (2,0,0) (0,3,0) (0,0,4)\n\n";
    let p = dir.file("4d.nrrd", &[header.as_bytes(), &[7, 250]].concat());
    let v = load_file(&p).unwrap();
    assert_eq!((v.dims, v.spacing, v.data), (UVec3::new(2, 1, 1), DVec3::new(2.0, 3.0, 4.0), vec![7.0, 250.0]));
}

#[test]
fn nrrd_refusals() {
    let dir = TempDir::new("nrrd-bad");
    let data = i16_bytes(&[1; 8], true);
    let attached = |extra: &str| [format!("{NHDR_SHORT}encoding: raw\n{extra}\n").into_bytes(), data.clone()].concat();
    let good = attached("");
    assert!(load_file(&dir.file("good.nrrd", &good)).is_ok());

    refused(
        &dir.file("trunc.nrrd", &good[..good.len() - 1]),
        &["trunc.nrrd", "header says sizes 2x2x2 short (16 bytes) but the file holds 15 bytes of data"],
    );
    refused(&dir.file("long.nrrd", &[good.clone(), vec![0]].concat()), &["the file holds 17 bytes of data"]);
    let fix = |from: &str, to: &str| good.clone().replace_str(from, to);
    refused(&dir.file("block.nrrd", &fix("type: short", "type: block")), &["type `block` is not supported"]);
    refused(&dir.file("i64.nrrd", &fix("type: short", "type: int64")), &["type `int64` is not supported"]);
    refused(&dir.file("dim.nrrd", &fix("dimension: 3", "dimension: 2")), &["dimension is 2"]);
    refused(&dir.file("nosizes.nrrd", &fix("sizes: 2 2 2\n", "")), &["missing required field `sizes`"]);
    refused(&dir.file("notype.nrrd", &fix("type: short\n", "")), &["missing required field `type`"]);
    refused(&dir.file("zero.nrrd", &fix("sizes: 2 2 2", "sizes: 2 2 0")), &["sizes `2 2 0` has a zero dimension"]);
    refused(&dir.file("huge.nrrd", &fix("sizes: 2 2 2", "sizes: 4294967295 4294967295 2")), &["has too many voxels"]);
    refused(&dir.file("ascii.nrrd", &fix("encoding: raw", "encoding: ascii")), &["encoding `ascii` is not supported"]);
    refused(&dir.file("endian.nrrd", &fix("endian: big\n", "")), &["missing required field `endian`"]);
    refused(&dir.file("none.nrrd", &fix("(0,0.75,0)", "none")), &["axis 1 has no finite positive voxel size"]);
    refused(&dir.file("nanvec.nrrd", &fix("(0,0.75,0)", "(0,nan,0)")), &["are not `(x,y,z)` vectors"]);
    let spacings = |s: &str| fix("space directions: (0.5,0,0) (0,0.75,0) (0,0,-2.5)", &format!("spacings: {s}"));
    refused(&dir.file("nan.nrrd", &spacings("0.5 nan 2.5")), &["axis 1 has no finite positive voxel size"]);
    refused(&dir.file("neg.nrrd", &spacings("0.5 0.75 -2.5")), &["axis 2 has no finite positive voxel size"]);
    refused(&dir.file("magic.nrrd", &fix("NRRD0004", "NRRD0009")), &["not a NRRD file"]);
    let mut no_blank = good.clone();
    let at = no_blank.windows(2).position(|w| w == b"\n\n").unwrap();
    no_blank.remove(at);
    refused(&dir.file("noblank.nrrd", &no_blank), &["is a blank line missing before the data?"]);

    let mut gz = gzip(&i16_bytes(&(0..800).collect::<Vec<_>>(), true));
    let mid = gz.len() / 2;
    gz[mid] ^= 0xff;
    gz[mid + 1] ^= 0x0f;
    let gz_header = format!("{NHDR_SHORT}encoding: gzip\n\n").replace("sizes: 2 2 2", "sizes: 20 20 2");
    let p = dir.file("corrupt.nrrd", &[gz_header.as_bytes(), &gz].concat());
    refused(&p, &["gzip stream is corrupt or truncated"]);

    dir.file("d.raw", &data[..14]);
    let p = dir.file("d.nhdr", format!("{NHDR_SHORT}encoding: raw\ndata file: d.raw\n").as_bytes());
    refused(&p, &["d.nhdr", "(16 bytes) but", "d.raw holds 14 bytes"]);
    let p = dir.file("list.nhdr", format!("{NHDR_SHORT}encoding: raw\ndata file: LIST\n").as_bytes());
    refused(&p, &["lists and file patterns are not supported"]);
    let p = dir.file("nodata.nhdr", format!("{NHDR_SHORT}encoding: raw\n").as_bytes());
    refused(&p, &["no `data file`"]);
}

#[test]
fn unknown_extension_is_refused_with_a_hint() {
    let dir = TempDir::new("ext");
    let p = dir.file("ct.raw", &[0; 8]);
    let e = load_file(&p).unwrap_err();
    assert!(matches!(&e, Error::Input { key, .. } if key == "volume.source"), "{e}");
    assert!(e.to_string().contains("unknown extension") && e.to_string().contains("raw files need dims"), "{e}");
    // Extensions are matched case-insensitively.
    nifti::write_scalar(&dir.path("UP.NII"), UVec3::ONE, DVec3::ONE, &[1.0]).unwrap();
    assert_eq!(load_file(&dir.path("UP.NII")).unwrap().data, vec![1.0]);
}

// ---- random corruption never panics --------------------------------------------------------------

/// Small valid files of each flavour: (file name, bytes, whether to gzip after mutating).
fn seeds() -> Vec<(&'static str, Vec<u8>)> {
    let h = Nii::new([3, 2, 2], 4, 16);
    let nii = h.with(&i16_bytes(&(0..12).collect::<Vec<_>>(), false));
    let mha_header =
        "NDims = 3\nDimSize = 3 2 2\nElementSpacing = 1 1 2\nElementType = MET_SHORT\nElementDataFile = LOCAL\n";
    let mha = [mha_header.as_bytes(), &i16_bytes(&(0..12).collect::<Vec<_>>(), false)].concat();
    let mhaz = [
        mha_header.replace("ElementDataFile", "CompressedData = True\nElementDataFile").as_bytes(),
        &zlib(&i16_bytes(&(0..12).collect::<Vec<_>>(), false)),
    ]
    .concat();
    let nrrd_header = "NRRD0004\ntype: short\ndimension: 3\nsizes: 3 2 2\nendian: little\nencoding: raw\n\
                       space directions: (1,0,0) (0,1,0) (0,0,2)\nbyte skip: 0\n\n";
    let nrrd = [nrrd_header.as_bytes(), &i16_bytes(&(0..12).collect::<Vec<_>>(), false)].concat();
    let nrrdz = [
        nrrd_header.replace("encoding: raw", "encoding: gzip").as_bytes(),
        &gzip(&i16_bytes(&(0..12).collect::<Vec<_>>(), false)),
    ]
    .concat();
    vec![
        ("s.nii", nii.clone()),
        ("s.nii.gz", gzip(&nii)),
        ("s.mha", mha),
        ("z.mha", mhaz),
        ("s.nrrd", nrrd),
        ("z.nrrd", nrrdz),
    ]
}

/// 300 cases per property; `LOADERS_FUZZ_CASES=100000` for a longer run.
fn fuzz_cases() -> u32 {
    std::env::var("LOADERS_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300)
}

/// The seed files fuzzed: all six, or the one `LOADERS_FUZZ_SEED=N` names (0 s.nii, 1 s.nii.gz,
/// 2 s.mha, 3 z.mha, 4 s.nrrd, 5 z.nrrd), so that a long run can give each loader its own time.
fn fuzz_seeds() -> std::ops::Range<usize> {
    match std::env::var("LOADERS_FUZZ_SEED").ok().and_then(|v| v.parse::<usize>().ok()) {
        Some(i) if i < 6 => i..i + 1,
        _ => 0..6,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: fuzz_cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn corrupted_files_are_refused_or_loaded_never_panic(
        seed in fuzz_seeds(),
        edits in prop::collection::vec(edit_strategy(), 1..6),
        gzip_after in any::<bool>(),
    ) {
        let dir = TempDir::new("fuzz");
        let (name, bytes) = seeds().swap_remove(seed);
        let mut mutated = apply(bytes, &edits);
        // For the gzipped NIfTI, also mutate the content inside an intact stream.
        if name == "s.nii.gz" && gzip_after {
            let (_, plain) = seeds().swap_remove(0);
            mutated = gzip(&apply(plain, &edits));
        }
        let p = dir.file(name, &mutated);
        match load_file(&p) {
            Ok(v) => prop_assert_eq!(v.data.len() as u64, v.dims.as_u64vec3().element_product()),
            Err(e) => prop_assert!(e.is_user_input(), "{}", e),
        }
    }

    #[test]
    fn corrupted_detached_headers_never_panic(edits in prop::collection::vec(edit_strategy(), 1..6), mhd in any::<bool>()) {
        let dir = TempDir::new("fuzz-detached");
        dir.file("d.raw", &i16_bytes(&(0..12).collect::<Vec<_>>(), true));
        let (name, header) = if mhd {
            ("h.mhd", "NDims = 3\nDimSize = 3 2 2\nElementType = MET_SHORT\nBinaryDataByteOrderMSB = True\nElementDataFile = d.raw\n")
        } else {
            ("h.nhdr", "NRRD0004\ntype: short\ndimension: 3\nsizes: 3 2 2\nendian: big\nencoding: raw\ndata file: d.raw\n")
        };
        let p = dir.file(name, &apply(header.as_bytes().to_vec(), &edits));
        if let Err(e) = load_file(&p) {
            prop_assert!(e.is_user_input(), "{}", e);
        }
    }
}
