//! The bad-input table: each row is an input a user might give `vkdeform run` and the exact
//! error they see. Every row exits with code 2 and writes nothing (the export folder stays
//! empty: outputs are written through a temporary file and a rename, and only after the run).
//! docs/ROBUSTNESS.md shows the same table.

use std::path::{Path, PathBuf};
use std::process::Command;

const BASE: &str = include_str!("../examples/head-grab.toml");
const PHANTOM: &str = "source = \"phantom:head\"\nsize = [64, 64, 64]\nspacing = [1.0, 1.0, 1.0]";

struct Dir(PathBuf);

impl Dir {
    fn new() -> Self {
        let d = std::env::temp_dir().join(format!("vkdeform-bad-input-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
    fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn mha(dims: &str, spacing: &str, data_bytes: usize) -> Vec<u8> {
    let mut b = format!(
        "ObjectType = Image\nNDims = 3\nDimSize = {dims}\nElementType = MET_SHORT\nElementSpacing = {spacing}\nElementDataFile = LOCAL\n"
    )
    .into_bytes();
    b.resize(b.len() + data_bytes, 0);
    b
}

/// A NIfTI-1 single file (`n+1`) of 8³ voxels with `datatype`/`bitpix` and `data_bytes` of data.
fn nifti(datatype: i16, bitpix: i16, data_bytes: usize) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, v) in [3i16, 8, 8, 8, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    for i in 0..8 {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&1.0f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352.0f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.resize(352 + data_bytes, 0);
    h
}

fn with_volume(file: &str) -> String {
    BASE.replace(PHANTOM, &format!("source = \"{file}\""))
}

fn run(scene: &Path, export: &Path) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_vkdeform"))
        .arg("run")
        .arg(scene)
        .arg("--export")
        .arg(export)
        .env("VKDEFORM_VALIDATION", "1")
        .output()
        .unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn every_bad_input_gets_its_exact_error_exit_code_2_and_nothing_written() {
    assert!(BASE.contains(PHANTOM), "examples/head-grab.toml changed: update PHANTOM");
    let d = Dir::new();
    d.write("truncated.mha", &mha("8 8 8", "1 1 1", 200));
    d.write("overflow.mha", &mha("4000000000 4000000000 4000000000", "1 1 1", 0));
    d.write("negative.mha", &mha("8 8 8", "1 -1 1", 1024));
    d.write("nan.mha", &mha("8 8 8", "1 nan 1", 1024));
    d.write("truncated.nii", &nifti(4, 16, 100));
    d.write("complex.nii", &nifti(32, 64, 8 * 8 * 8 * 8));
    let rows: Vec<(&str, String, &str)> = vec![
        (
            "truncated MetaImage",
            with_volume("truncated.mha"),
            "error: volume: truncated.mha: header says DimSize 8x8x8 MET_SHORT (1024 bytes) but the file holds 200 bytes of data",
        ),
        (
            "truncated NIfTI",
            with_volume("truncated.nii"),
            "error: volume: truncated.nii: header says 8x8x8 int16 (1024 bytes at offset 352) but the file holds 100 bytes after the header",
        ),
        (
            "dims whose product overflows",
            with_volume("overflow.mha"),
            "error: volume: overflow.mha: DimSize 4000000000x4000000000x4000000000 has too many voxels",
        ),
        (
            "negative spacing",
            with_volume("negative.mha"),
            "error: volume: negative.mha: ElementSpacing is `1 -1 1`; spacing must be finite and positive",
        ),
        (
            "NaN spacing",
            with_volume("nan.mha"),
            "error: volume: nan.mha: ElementSpacing is `1 nan 1`; spacing must be finite and positive",
        ),
        (
            "NIfTI with an unsupported datatype",
            with_volume("complex.nii"),
            "error: volume: complex.nii: datatype 32 (Complex64) is not supported; use uint8, int8, int16, uint16, int32, uint32, float32 or float64",
        ),
        (
            "a grab outside the box",
            BASE.replace("at = [0.5, 0.9, 0.46]", "at = [0.5, 1.9, 0.46]"),
            "error: interaction[0].at: grab point [0.5, 1.9, 0.46] lies outside the model box [0, [1, 1, 1]]",
        ),
        (
            "a NaN move",
            BASE.replace("move = [0.0, -0.06, 0.0]", "move = [0.0, nan, 0.0]"),
            "error: interaction[0].move: must be finite numbers, got [0, NaN, 0]",
        ),
        (
            "TF points out of order",
            format!("{BASE}\n[transfer_function]\npoints = [[0.5, 1.0, 0.0, 0.0, 0.5], [0.2, 0.0, 1.0, 0.0, 0.5]]\n"),
            "error: transfer_function.points[1]: points must be in increasing order of value: 0.2 follows 0.5",
        ),
        (
            "a material with amin > amax",
            BASE.replace("amin = 0.8\namax = 1.25", "amin = 0.9\namax = 0.5"),
            // amin <= 1 <= amax, so amin > amax always breaks one bound; the error names it.
            "error: material[1].amax: must be at least 1 (a link must be able to keep its rest length), got 0.5",
        ),
        (
            "grid dims above the device's limit",
            BASE.replace("dims = [32, 32, 32]", "dims = [5000, 8, 8]"),
            "error: grid.dims: [5000, 8, 8] exceeds the device's maxImageDimension3D of",
        ),
        (
            "a ChainMail local iteration cap of 0",
            BASE.replace("max_passes = 2000", "max_passes = 2000\nchainmail_local_cap = 0"),
            "error: pipeline.chainmail_local_cap: must be between 2 and 4096, got 0",
        ),
        (
            "a ChainMail local iteration cap of 1 (red-black needs one iteration per colour)",
            BASE.replace("max_passes = 2000", "max_passes = 2000\nchainmail_local_cap = 1"),
            "error: pipeline.chainmail_local_cap: must be between 2 and 4096, got 1",
        ),
        (
            "an unknown ChainMail schedule",
            BASE.replace("max_passes = 2000", "max_passes = 2000\nchainmail_schedule = \"diagonal\""),
            "unknown variant `diagonal`, expected `block` or `global`",
        ),
        (
            "a memory budget below one brick",
            BASE.replace("dims = [32, 32, 32]", "dims = [32, 32, 32]\nstorage = \"bricked\"\nmemory_budget = 0.001"),
            "error: grid.memory_budget: 0.001 MiB is below one brick per pool (0.034 MiB for 8³ bricks); raise it or use storage = \"dense\"",
        ),
    ];
    for (i, (what, scene, want)) in rows.iter().enumerate() {
        let scene_path = d.write(&format!("row{i}.toml"), scene.as_bytes());
        let export = d.0.join(format!("export{i}"));
        let (code, stderr) = run(&scene_path, &export);
        // Volume paths are shown as the scene resolved them; the table shows them relative.
        let stderr = stderr.replace(&format!("{}/", d.0.display()), "");
        assert_eq!(code, Some(2), "{what}: exit code\n{stderr}");
        assert!(stderr.contains(want), "{what}: expected `{want}`, got:\n{stderr}");
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        assert!(!export.exists(), "{what}: {} was created", export.display());
    }
    // Sanity: the unmodified scene runs and exports (so the rows fail for their own reason).
    let ok = d.write("ok.toml", BASE.as_bytes());
    let export = d.0.join("export-ok");
    let (code, stderr) = run(&ok, &export);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(export.join("grid.json").is_file());
}
