//! The command line: `run --export` writes the documented files; bad scenes are refused with
//! exit code 2, an error that names the key, and nothing written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn vkdeform(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vkdeform"))
        .args(args)
        .env("VKDEFORM_VALIDATION", "1")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run vkdeform")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vkdeform-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

#[test]
fn run_exports_the_documented_files() {
    let dir = tmp("export");
    let out_dir = dir.join("out");
    let o = vkdeform(&["run", "examples/head-grab.toml", "--export", out_dir.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("validation messages: 0"), "{stdout}");
    for figure in
        ["chainmail:", "relaxation:", "largest link violation", "residual p50", "p99", "not converged", "folded"]
    {
        assert!(stdout.contains(figure), "stdout lacks `{figure}`:\n{stdout}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("grid.json")).unwrap()).unwrap();
    assert_eq!(json["format"], "vkdeform-grid");
    assert_eq!(json["dims"], serde_json::json!([32, 32, 32]));
    assert_eq!(json["files"]["forward"], "forward.f32");
    assert_eq!(json["converged"], true);
    let passes = json["passes"].as_u64().unwrap();
    assert!(passes > 5);
    assert_eq!(json["moved_counts"].as_array().unwrap().len() as u64, passes);
    let n = 32 * 32 * 32;
    let fwd = read_f32(&out_dir.join("forward.f32"));
    let coeff = read_f32(&out_dir.join("coeff.f32"));
    let inv = read_f32(&out_dir.join("inverse.f32"));
    assert_eq!(fwd.len(), n * 4);
    assert_eq!(coeff.len(), n * 4);
    assert_eq!(json["inverse_dims"], serde_json::json!([32, 32, 32]));
    assert_eq!(json["files"]["inverse"], "inverse.f32");
    assert_eq!(inv.len(), n * 4);
    // Accuracy as data, per frame: the grab, then idle relaxation.
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0]["kind"], "grab");
    assert_eq!(frames[1]["kind"], "idle_relaxation");
    // relax_steps = 5: five red-black steps of two passes (one per colour).
    assert_eq!(frames[0]["relax"]["passes"], 10);
    assert_eq!(frames[1]["relax"]["converged"], true);
    let last = &frames[1]["inverse"];
    for key in ["p50_residual_h", "p99_residual_h", "max_residual_h", "not_converged"] {
        assert!(last[key].is_number(), "{key}");
    }
    assert!(frames[1]["violation"]["folded"].is_number());
    // inverse.f32: w is the residual in units of h; the exported maximum is the reported one.
    let max_w = inv.chunks_exact(4).map(|t| t[3]).fold(0.0f32, f32::max);
    assert_eq!(max_w, last["max_residual_h"].as_f64().unwrap() as f32);
    let tol = 1e-5f32;
    let not_converged = inv.chunks_exact(4).filter(|t| !(t[3] <= tol)).count();
    assert_eq!(not_converged as u64, last["not_converged"].as_u64().unwrap());
    // Each pinned element moved by exactly the scene's move (0, -0.06, 0) and carries the pin flag.
    let pinned = json["pinned"].as_array().unwrap();
    assert_eq!(pinned.len(), 8);
    for p in pinned {
        let [x, y, z] = [0, 1, 2].map(|i| p[i].as_u64().unwrap() as usize);
        let i = (z * 32 + y) * 32 + x;
        assert_eq!(&fwd[i * 4..i * 4 + 3], &[0.0, -0.06, 0.0]);
        assert_ne!(fwd[i * 4 + 3].to_bits() & 0x8000_0000, 0);
    }
    // Coefficients are one of the three materials, with the index in w.
    for t in coeff.chunks_exact(4) {
        assert!([0.0, 1.0, 2.0].contains(&t[3]));
        assert!(t[0] <= 1.0 && t[1] >= 1.0 && t[2] >= 0.0);
    }
    assert!(fwd.chunks_exact(4).filter(|t| t[1] < 0.0).count() > 100, "the grab spread");
    // Interchange: the deformed volume on the volume's grid, and the displacement in mm as a
    // NIfTI vector image that 3D Slicer and ITK read.
    let deformed = vkdeform::volume::nifti::load(&out_dir.join("deformed.nii.gz")).unwrap();
    assert_eq!(deformed.dims, glam::UVec3::splat(64));
    assert_eq!(deformed.spacing, glam::DVec3::ONE);
    let original = vkdeform::volume::phantom::generate("head", glam::UVec3::splat(64), glam::DVec3::ONE).unwrap();
    let changed = deformed.data.iter().zip(&original.data).filter(|(a, b)| (*a - *b).abs() > 1.0).count();
    assert!(changed > 100, "the deformed volume differs from the original in {changed} voxels");
    let transform = nifti::ReaderOptions::new().read_file(out_dir.join("transform.nii.gz")).unwrap();
    let t = nifti::NiftiObject::header(&transform);
    assert_eq!(t.intent_code, 1006, "NIFTI_INTENT_DISPVECT");
    assert_eq!(&t.dim[..6], &[5, 32, 32, 32, 1, 3], "the inverse grid's dims (the grid's by default)");
    assert!(out_dir.join("transform.mha").is_file());
    let head = nifti::ReaderOptions::new().read_file(out_dir.join("forward_displacement.nii.gz")).unwrap();
    let h = nifti::NiftiObject::header(&head);
    assert_eq!(h.intent_code, 1006, "NIFTI_INTENT_DISPVECT");
    assert_eq!(&h.dim[..6], &[5, 32, 32, 32, 1, 3]);
    assert_eq!(h.pixdim[1], 2.0, "32 elements over 64 mm");
    let bytes = nifti::NiftiObject::volume(&head).raw_data().to_vec();
    let comps: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    // Component-major: all x, then all y (mm), then all z, in RAS (NIfTI's world; the phantom's
    // frame is ITK's default, index axes along L, P, S): the pinned elements moved -0.06 * 64 mm
    // along index y, which is +P, so +0.06 * 64 mm towards A.
    let (p0, n) = (&pinned[0], 32 * 32 * 32);
    let i = (p0[2].as_u64().unwrap() as usize * 32 + p0[1].as_u64().unwrap() as usize) * 32
        + p0[0].as_u64().unwrap() as usize;
    assert!((comps[n + i] - 0.06 * 64.0).abs() < 1e-4, "{}", comps[n + i]);
    let _ = std::fs::remove_dir_all(&dir);
}

const BASE: &str = r#"
[volume]
source = "phantom:sphere"
size = [16, 16, 16]

[grid]
dims = [8, 8, 8]

[[material]]
amin = 0.8
amax = 1.2
shear = 0.1

[[interaction]]
kind = "grab"
at = [0.5, 0.5, 0.5]
move = [0.05, 0, 0]
"#;

fn refused(name: &str, scene: &str, expect: &[&str]) {
    let dir = tmp(name);
    let path = dir.join("scene.toml");
    std::fs::write(&path, scene).unwrap();
    let out_dir = dir.join("out");
    let o = vkdeform(&["run", path.to_str().unwrap(), "--export", out_dir.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{name}: {stderr}");
    for e in expect {
        assert!(stderr.contains(e), "{name}: expected `{e}` in: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    assert!(!out_dir.exists(), "{name}: nothing may be written");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_scenes_are_refused_by_key() {
    refused("unknown-key", &BASE.replace("dims = [8, 8, 8]", "dims = [8, 8, 8]\nsmoothing = 2"), &["smoothing"]);
    refused("amin", &BASE.replace("amin = 0.8", "amin = 1.1"), &["material[0].amin"]);
    refused("amax", &BASE.replace("amax = 1.2", "amax = 0.9"), &["material[0].amax"]);
    refused("shear", &BASE.replace("shear = 0.1", "shear = -0.5"), &["material[0].shear"]);
    refused("nan", &BASE.replace("amax = 1.2", "amax = nan"), &["material[0]", "finite"]);
    refused("nan-move", &BASE.replace("move = [0.05, 0, 0]", "move = [0.05, nan, 0]"), &["interaction[0].move"]);
    refused(
        "absurd-move",
        &BASE.replace("move = [0.05, 0, 0]", "move = [0.05, 1e30, 0]"),
        &["interaction[0].move", "absurd"],
    );
    refused("zero-dims", &BASE.replace("dims = [8, 8, 8]", "dims = [8, 0, 8]"), &["grid.dims"]);
    refused(
        "huge-dims",
        &BASE.replace("dims = [8, 8, 8]", "dims = [8, 100000, 8]"),
        &["grid.dims", "maxImageDimension3D"],
    );
    refused(
        "outside",
        &BASE.replace("at = [0.5, 0.5, 0.5]", "at = [0.5, 1.2, 0.5]"),
        &["interaction[0].at", "outside"],
    );
    refused(
        "negative-spacing",
        &BASE.replace("size = [16, 16, 16]", "size = [16, 16, 16]\nspacing = [1, -1, 1]"),
        &["volume.spacing"],
    );
    refused("broken-toml", "[volume\nsource = ", &["scene.toml"]);
    refused(
        "raw-missing",
        &BASE.replace("source = \"phantom:sphere\"\nsize = [16, 16, 16]", "source = \"nope.raw\""),
        &["volume.dims"],
    );
    refused(
        "raw-short",
        &BASE.replace(
            "source = \"phantom:sphere\"\nsize = [16, 16, 16]",
            "source = \"/dev/null\"\ndims = [4, 4, 4]\ntype = \"u16\"\nspacing = [1, 1, 1]",
        ),
        &["0 bytes", "need 128"],
    );
}

#[test]
fn a_missing_scene_file_is_exit_code_2() {
    let o = vkdeform(&["run", "does/not/exist.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("does/not/exist.toml"));
}

#[test]
fn info_lists_the_device_and_what_it_lacks() {
    let o = vkdeform(&["info"]);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{s}");
    assert!(s.contains("maxImageDimension3D") && s.contains("sparseResidencyImage3D"), "{s}");
    assert!(s.contains("required: all present"), "{s}");
}

#[test]
fn an_unknown_device_is_named() {
    let o = vkdeform(&["run", "examples/head-grab.toml", "--device", "no-such-gpu"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no device matches `no-such-gpu`"));
}

#[test]
fn a_missing_driver_or_layer_names_the_package_to_install() {
    let o = Command::new(env!("CARGO_BIN_EXE_vkdeform"))
        .args(["info"])
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("mesa-vulkan-drivers"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new(env!("CARGO_BIN_EXE_vkdeform"))
        .args(["--validation", "info"])
        .env("VK_LAYER_PATH", "/nonexistent")
        .env("XDG_DATA_DIRS", "/nonexistent")
        .env("XDG_CONFIG_DIRS", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("vulkan-validationlayers"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn demo_writes_before_and_after_images_and_the_stage_table() {
    let dir = tmp("demo");
    let out = dir.join("demo");
    let o = vkdeform(&["demo", "--out", out.to_str().unwrap(), "--size", "64", "--phantom-size", "48", "--grid", "12"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    for stage in [
        "1 manipulation",
        "2 ChainMail",
        "3 relaxation",
        "4 inversion",
        "5 rendering",
        "inverse residual",
        "validation messages: 0",
    ] {
        assert!(stdout.contains(stage), "`{stage}` missing:\n{stdout}");
    }
    assert!(stdout.contains("3 drags (3 hit tissue)"), "{stdout}");
    for f in ["before.png", "after.png", "displacement.png", "side_by_side.png"] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
    let read = |f: &str| {
        let d = png::Decoder::new(std::fs::File::open(out.join(f)).unwrap());
        let mut r = d.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    };
    let (w, h, before) = read("before.png");
    let (_, _, after) = read("after.png");
    assert_eq!((w, h), (64, 64));
    let differing = before.chunks(3).zip(after.chunks(3)).filter(|(a, b)| a != b).count();
    assert!(differing > 50, "the drags changed {differing} pixels");
    // Before with the drags' arrows | after | the displacement panel.
    let (sw, sh, side) = read("side_by_side.png");
    assert_eq!((sw, sh), (3 * 64, 64));
    let px = |x: u32, y: u32| &side[3 * (y * sw + x) as usize..3 * (y * sw + x) as usize + 3];
    // The arrows are yellow (255, 214, 0): on each drag's line in the left third, and nowhere
    // in the middle third (after, not annotated).
    let yellow = |p: &[u8]| p[0] > 200 && p[1] > 150 && p[2] < 80;
    for (from, to) in vkdeform::demo::drag_pixels(64, 64) {
        let on_line = (0..=8).any(|k| {
            let q = from + (to - from) * (k as f32 / 8.0);
            yellow(px(q.x as u32, q.y as u32))
        });
        assert!(on_line, "no arrow from {from} to {to}");
    }
    assert!((64..128).all(|x| (0..64).all(|y| !yellow(px(x, y)))), "the after half is annotated");
    // The panel: coloured where the head is (the map is viridis, never grey), black in the
    // corner, and the largest displacement printed in the table.
    let (pw, ph, panel) = read("displacement.png");
    assert_eq!((pw, ph), (64, 64));
    let centre = &panel[3 * (32 * 64 + 32)..3 * (32 * 64 + 32) + 3];
    assert!(centre.iter().any(|&c| c > 20) && centre != [centre[0]; 3], "head centre {centre:?}");
    let line = stdout.lines().find(|l| l.contains("surface displacement")).unwrap_or_else(|| panic!("{stdout}"));
    let mm: f64 = line.split("largest ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!(mm > 0.5 && mm < 30.0, "{line}");
    // How far the tissue seen at each drag's end pixel came on screen: printed per drag, never
    // further than the drag itself (plus a pixel), and the drags move something visibly. (The
    // "at least 8 px at 512²" of issue 17 is measured by the full-size demo, README; on this
    // 12³ grid a drag of 3.8 px is under one element, seen 1, 0, 2 px on lavapipe.)
    let moved: Vec<f32> = line
        .split("came ")
        .nth(1)
        .and_then(|r| r.split(" px").next())
        .unwrap_or_else(|| panic!("{line}"))
        .split(", ")
        .map(|v| v.parse().unwrap_or_else(|_| panic!("{line}")))
        .collect();
    assert_eq!(moved.len(), 3, "{line}");
    for (m, (from, to)) in moved.iter().zip(vkdeform::demo::drag_pixels(64, 64)) {
        let len = (to - from).length();
        assert!(*m >= 0.0 && *m <= len + 1.0, "a drag of {len} px moved tissue {m} px: {line}");
    }
    assert!(moved.iter().cloned().fold(0.0, f32::max) >= 1.5, "no drag moved tissue visibly: {line}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_refuses_a_broken_volume_with_exit_code_2() {
    let dir = tmp("demo-broken");
    let bad = dir.join("broken.mha");
    std::fs::write(
        &bad,
        "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\nabc",
    )
    .unwrap();
    let out = dir.join("out");
    let o = vkdeform(&["demo", "--volume", bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("broken.mha"), "{stderr}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bricked_runs_report_memory_and_the_budget_is_checked() {
    let dir = tmp("bricked");
    let out_dir = dir.join("out");
    let o =
        vkdeform(&["run", "examples/head-grab.toml", "--storage", "bricked", "--export", out_dir.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("forward grid: bricked 8^3,"), "{stdout}");
    assert!(stdout.contains("bricks resident (peak"), "{stdout}");
    assert!(stdout.contains("% of dense 1.50 MiB"), "{stdout}");
    assert!(stdout.contains("validation messages: 0"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("grid.json")).unwrap()).unwrap();
    let m = &json["memory"]["forward"];
    assert_eq!(m["storage"], "bricked");
    assert_eq!(m["bricks_total"], 64);
    let resident = m["bricks_resident"].as_u64().unwrap();
    assert!(resident > 0 && resident <= m["bricks_peak"].as_u64().unwrap());
    // Judged from outside: every 8^3 brick of the exported grid that holds a displaced element
    // must be among the resident ones (the memory report cannot claim fewer). Mutation seen to
    // fail (`bash scripts/mutants.sh memory-report-undercounts`): "64 bricks displaced, 32
    // resident"; the check this replaced (bytes == count x slot bytes) passed on it.
    let bytes = std::fs::read(out_dir.join("forward.f32")).unwrap();
    let mut displaced = std::collections::HashSet::new();
    for (i, t) in bytes.chunks_exact(16).enumerate() {
        if t[..12].iter().any(|&b| b != 0) {
            let (x, y, z) = (i % 32, (i / 32) % 32, i / 1024);
            displaced.insert((x / 8, y / 8, z / 8));
        }
    }
    assert!(
        !displaced.is_empty() && displaced.len() as u64 <= resident,
        "{} bricks displaced, {resident} resident",
        displaced.len()
    );
    assert!(m["reserved_bytes"].as_u64().unwrap() >= m["peak_bytes"].as_u64().unwrap());
    assert_eq!(m["dense_bytes"].as_u64().unwrap(), 32 * 32 * 32 * 16 * 3);
    // The same scene dense: the same deformation, all of it resident.
    let o = vkdeform(&["run", "examples/head-grab.toml", "--storage", "dense"]);
    let dense = String::from_utf8_lossy(&o.stdout);
    assert!(dense.contains("forward grid: dense, 1.50 MiB"), "{dense}");
    let moves = |s: &str| s.lines().filter(|l| l.contains("chainmail:")).map(str::to_string).collect::<Vec<_>>();
    let strip = |v: Vec<String>| {
        v.into_iter().map(|l| l.split(", equilibrium").next().unwrap().to_string()).collect::<Vec<_>>()
    };
    assert_eq!(strip(moves(&stdout)), strip(moves(&dense)));
    // A pool too small for the grab: the frame says so, the grab is undone, nothing fails.
    let o = vkdeform(&["run", "examples/head-grab.toml", "--storage", "bricked", "--memory-budget", "0.3"]);
    let small = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{small}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(small.contains("POOL FULL") && small.contains("the grab was undone"), "{small}");
    assert!(small.contains("INVERSE POOL FULL"), "{small}");
    assert!(small.contains("0 links over 1e-4 h") && small.contains("validation messages: 0"), "{small}");
    // `info --scene` builds the grids and reports them.
    let o = vkdeform(&["info", "--scene", "examples/head-grab.toml", "--storage", "bricked"]);
    let info = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && info.contains("forward grid: bricked") && info.contains("inverse grid: bricked"),
        "{info}"
    );
    // A budget below one brick, and a storage that does not exist, are input errors.
    for (args, key) in [
        (
            vec!["run", "examples/head-grab.toml", "--storage", "bricked", "--memory-budget", "0.01"],
            "grid.memory_budget",
        ),
        (vec!["run", "examples/head-grab.toml", "--storage", "sparse"], "--storage"),
        (vec!["run", "examples/head-grab.toml", "--memory-budget", "NaN"], "grid.memory_budget"),
    ] {
        let o = vkdeform(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(key), "{args:?}: {err}");
    }
}

#[test]
fn bench_refuses_absurd_sizes_with_exit_code_2() {
    let o = vkdeform(&["bench", "--bricks", "--sizes", "64,5000"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--sizes"));
}

#[test]
fn the_viewer_and_the_skipping_bench_refuse_bad_arguments_with_exit_code_2() {
    for (args, expect) in [
        (&["view", "--fps=-3"][..], "--fps: must be 0 (off) or lie in 0.5..=240, got -3"),
        (&["view", "--fps", "NaN"][..], "--fps"),
        (&["view", "--mode", "voxels"][..], "--mode: `voxels` is not slices or raycast"),
        (&["bench", "--skipping", "--viewports", "256,5"][..], "--viewports: viewport sizes must lie in 16..=4096"),
        (&["bench", "--skipping", "--iterations", "0"][..], "--iterations: must lie in 1..=100"),
        (
            &["bench", "--skipping", "--table1"][..],
            "choose one of --table1, --bricks, --soak, --skipping and --layouts",
        ),
        (&["bench", "--layouts", "--bricks"][..], "choose one of --table1, --bricks, --soak, --skipping and --layouts"),
        (&["bench", "--schedule", "sideways"][..], "--schedule: `sideways` is not block or global"),
        (&["bench", "--local-cap", "0"][..], "--local-cap: must lie in 2..=4096, got 0"),
        (&["bench", "--local-cap", "5000"][..], "--local-cap: must lie in 2..=4096, got 5000"),
        (
            &["bench", "--relax-schedule", "diagonal"][..],
            "--relax-schedule: `diagonal` is not red_black, block or jacobi",
        ),
    ] {
        let o = vkdeform(args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
    }
}

#[test]
fn bench_skipping_writes_its_files_and_the_skipped_images_agree() {
    let dir = tmp("skipping");
    let out = dir.join("out");
    let o = vkdeform(&[
        "bench",
        "--skipping",
        "--viewports",
        "48",
        "--iterations",
        "1",
        "--grid",
        "8",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("skipping.json")).unwrap()).unwrap();
    let rows = doc["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "rest and deformed, two modes, one viewport");
    for r in rows {
        // An infinite PSNR (identical images) is JSON null.
        let psnr = r["psnr_db"].as_f64().unwrap_or(f64::INFINITY);
        assert!(psnr >= 60.0, "{r}");
        let (on, off) = (r["on"]["samples"].as_u64().unwrap(), r["off"]["samples"].as_u64().unwrap());
        assert!(on < off && r["on"]["empty_cells"].as_u64().unwrap() > 0, "{r}");
    }
    let md = std::fs::read_to_string(out.join("skipping.md")).unwrap();
    assert!(md.contains("| deformed | raycast | 48² |"), "{md}");
    assert!(doc["provenance"]["device"].as_str().is_some());
}

#[test]
fn bench_profile_table1_and_bricks_write_their_files() {
    let dir = tmp("bench");
    let out = dir.join("out");
    let o = vkdeform(&["bench", "--size", "32", "--iterations", "2", "--grid", "12", "--out", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("validation messages: 0"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    for key in ["device", "driver", "profile", "command"] {
        assert!(json["provenance"][key].as_str().is_some_and(|s| !s.is_empty()), "provenance.{key}: {json}");
    }
    let stages = json["stages"].as_array().unwrap();
    let names: Vec<&str> = stages.iter().map(|s| s["stage"].as_str().unwrap()).collect();
    for n in ["1 manipulation (pick + grab)", "2 ChainMail", "3 relaxation", "4 inversion", "5 rendering"] {
        assert!(names.contains(&n), "{names:?}");
    }
    let cm = &stages[1];
    assert!(cm["passes"].as_u64().unwrap() > 1 && cm["elements"].as_u64().unwrap() > 8);
    assert!(cm["bytes_read"].as_u64().unwrap() > cm["bytes_written"].as_u64().unwrap());
    assert!(json["copy"]["gbps"].as_f64().unwrap() > 0.0);
    // The verified warm-up: equal results, and a CPU time to compare with.
    assert!(json["cpu"]["forward_max_diff_h"].as_f64().unwrap() <= 1e-5);
    assert!(json["cpu"]["chainmail_cpu_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(json["frame_ms"].as_array().unwrap().len(), 2);
    let csv = std::fs::read_to_string(out.join("bench.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + stages.len());
    assert!(csv.lines().next().unwrap().starts_with("device,driver,profile,command,"));

    let o = vkdeform(&[
        "bench",
        "--table1",
        "--grids",
        "8,12",
        "--size",
        "32",
        "--iterations",
        "1",
        "--cranium",
        "/nonexistent.mha",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    for row in ["| ChainMail |", "| CM + Relaxation |", "| CM + Re. + Illum. |", "8³", "12³", "GeForce 8800 GTX"] {
        assert!(md.contains(row), "table1.md lacks `{row}`:\n{md}");
    }
    assert!(md.contains("Cranium CT skipped"), "{md}");
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table1.json")).unwrap()).unwrap();
    // Rendering only, twice (with and without illumination: three row entries), then 3 rows x 2 grids.
    assert_eq!(t["cells"].as_array().unwrap().len(), 3 + 6);
    assert!(t["cells"].as_array().unwrap().iter().all(|c| c["fps"].as_f64().unwrap() > 0.0));
    let csv = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 9);

    let o = vkdeform(&["bench", "--bricks", "--sizes", "16,32", "--dense-up-to", "16", "--out", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("bricks.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    assert!(std::fs::read_to_string(out.join("bricks.md")).unwrap().contains("| 32^3 | bricked |"));
    // What the process paid, per run: setup time, peak RSS (VmHWM) and device memory reserved.
    let mut rows = csv::Reader::from_reader(csv.as_bytes());
    let head = rows.headers().unwrap().clone();
    let col = |name: &str| head.iter().position(|h| h == name).unwrap_or_else(|| panic!("no {name} in {head:?}"));
    for row in rows.records().map(Result::unwrap) {
        let reserved: u64 = row[col("reserved_bytes")].parse().unwrap();
        let setup: f64 = row[col("setup_s")].parse().unwrap();
        assert!(reserved > 0 && setup > 0.0, "{row:?}");
        // Empty where /proc/self/clear_refs cannot be written (then no peak is claimed).
        if !row[col("peak_rss_bytes")].is_empty() {
            let rss: u64 = row[col("peak_rss_bytes")].parse().unwrap();
            assert!(rss > 16 << 20, "{row:?}");
        }
    }
}

#[test]
fn tradeoff_writes_csv_json_and_a_plot_with_the_pareto_front() {
    let dir = tmp("tradeoff");
    let out = dir.join("out");
    let o = vkdeform(&[
        "tradeoff",
        "--grids",
        "8,12",
        "--relax",
        "0,5",
        "--iterations",
        "1,8",
        "--precision",
        "f32,f16",
        "--filter",
        "hardware,manual",
        "--size",
        "32",
        "--frames",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("validation messages: 0"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("tradeoff.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let rows: Vec<Vec<String>> = lines.map(|l| l.split(',').map(str::to_string).collect()).collect();
    assert_eq!(rows.len(), 2 * 2 * 2 * 2 * 2, "one row per configuration");
    let num = |r: &Vec<String>, c: &str| r[col(c)].parse::<f64>().unwrap_or(f64::INFINITY);
    // Exactly one reference (12^3, 5 steps, 8 iterations, f32, manual) with RMSE 0.
    let refs: Vec<&Vec<String>> = rows.iter().filter(|r| r[col("reference")] == "true").collect();
    assert_eq!(refs.len(), 1);
    let r = refs[0];
    assert_eq!((&*r[col("grid")], &*r[col("relax_steps")], &*r[col("invert_iterations")]), ("12", "5", "8"));
    assert_eq!((&*r[col("precision")], &*r[col("filter")]), ("f32", "manual"));
    assert_eq!(num(r, "rmse"), 0.0);
    assert_eq!(r[col("psnr_db")], "inf");
    // The Pareto front: non-empty, and no row on it is dominated by any other row. Judged on
    // tradeoff.json's exact values: the CSV rounds frame_ms to 3 decimals and RMSE to 6, and
    // rounding can make two distinct points look as if one dominated the other (a restricted
    // CI run failed so, 2026-12-16).
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("tradeoff.json")).unwrap()).unwrap();
    let exact: Vec<(f64, f64, bool)> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["frame_ms"].as_f64().unwrap(), r["rmse"].as_f64().unwrap(), r["pareto"].as_bool().unwrap()))
        .collect();
    assert_eq!(exact.iter().filter(|r| r.2).count(), front_count(&rows, col("pareto")));
    assert!(exact.iter().any(|r| r.2));
    for &(t, e, _) in exact.iter().filter(|r| r.2) {
        assert!(!exact.iter().any(|&(to, eo, _)| to <= t && eo <= e && (to < t || eo < e)), "({t}, {e}) is dominated");
    }
    // ... and every row off it is dominated by one on it (the front is not too small).
    for &(t, e, _) in exact.iter().filter(|r| !r.2) {
        assert!(
            exact.iter().any(|&(to, eo, on)| on && to <= t && eo <= e && (to < t || eo < e)),
            "({t}, {e}) off the front"
        );
    }
    for row in &rows {
        assert!(num(row, "frame_ms") > 0.0 && num(row, "rmse").is_finite());
        assert!(num(row, "inverse_p99_h").is_finite() && num(row, "max_violation_h").is_finite());
    }
    // f16 costs inverse accuracy: at 8 iterations its p99 residual is above f32's.
    let p99 = |prec: &str| {
        rows.iter()
            .filter(|r| r[col("precision")] == prec && r[col("invert_iterations")] == "8" && r[col("grid")] == "12")
            .map(|r| num(r, "inverse_p99_h"))
            .fold(0.0, f64::max)
    };
    assert!(p99("f16") > p99("f32"), "f16 {} vs f32 {}", p99("f16"), p99("f32"));
    let png = std::fs::read(out.join("tradeoff.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 10_000, "a plot, not an empty image: {} bytes", png.len());
    assert_eq!(json["rows"].as_array().unwrap().len(), rows.len());
    assert!(json["provenance"]["command"].as_str().unwrap().contains("tradeoff"));

    // Bad sweeps are refused before any work, naming the flag, exit code 2, nothing written.
    for (args, flag) in [
        (vec!["--precision", "f8"], "--precision"),
        (vec!["--filter", "cubic"], "--filter"),
        (vec!["--grids", "1"], "--grids"),
        (vec!["--iterations", "0"], "--iterations"),
    ] {
        let bad = dir.join("bad");
        let mut a = vec!["tradeoff", "--out", bad.to_str().unwrap()];
        a.extend(args);
        let o = vkdeform(&a);
        assert_eq!(o.status.code(), Some(2), "{a:?}");
        assert!(String::from_utf8_lossy(&o.stderr).contains(flag), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(!bad.exists(), "nothing written for {a:?}");
    }
}

#[test]
fn info_reports_the_settings_chosen_and_restricted_mode_forces_them() {
    let o =
        Command::new(env!("CARGO_BIN_EXE_vkdeform")).args(["info"]).env_remove("VKDEFORM_RESTRICTED").output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}");
    for line in ["settings chosen", "inverse grid f", "workgroup ", "bricks: ", "memory budget ", "Vulkan 1.3 ("] {
        assert!(stdout.contains(line), "info lacks `{line}`:\n{stdout}");
    }
    // 16 on a CPU device (lavapipe), 64 on a GPU.
    assert!(
        stdout.contains("block ChainMail 16 invocations per 8³ block: a CPU device")
            || stdout.contains("block ChainMail 64 invocations per 8³ block: a GPU"),
        "{stdout}"
    );
    let o = vkdeform(&["--restricted", "info"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}");
    for line in [
        "settings chosen (restricted (forced)",
        "inverse grid f16",
        "workgroup 2x4x8",
        "block ChainMail 64 invocations per 8³ block: restricted mode",
        "8³ bricks",
        "memory budget 64 MiB",
        "Vulkan 1.1, no optional features",
        "restricted mode (a Vulkan 1.1 instance)",
    ] {
        assert!(stdout.contains(line), "restricted info lacks `{line}`:\n{stdout}");
    }
    for bad in ["16x2x2", "4x4", "4x4x2", "axbxc"] {
        let o = vkdeform(&["--workgroup", bad, "info"]);
        assert_eq!(o.status.code(), Some(2), "--workgroup {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--workgroup"));
    }
    for bad in ["0", "513"] {
        let o = vkdeform(&["--block-workgroup", bad, "info"]);
        assert_eq!(o.status.code(), Some(2), "--block-workgroup {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--block-workgroup"));
    }
    let o = vkdeform(&["--block-workgroup", "32", "info"]);
    assert!(String::from_utf8_lossy(&o.stdout)
        .contains("block ChainMail 32 invocations per 8³ block: set by --block-workgroup"));
}

/// A submission that outruns the fence timeout ends the run with a clear error and exit code 1:
/// no signal (nothing the device may still use is freed), nothing written, and the message says
/// which submission and how to raise the limit. A nonsensical timeout is refused with code 2.
#[test]
fn a_fence_timeout_ends_the_run_cleanly_and_bad_timeouts_are_refused() {
    let out = tmp("fence-timeout");
    let o = vkdeform(&["--fence-timeout", "0.01", "demo", "--grid", "32", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "a timeout is a runtime failure, not a crash: {stderr}");
    assert!(stderr.contains("timed out after 0.01 s waiting for submission `"), "{stderr}");
    assert!(stderr.contains("raise --fence-timeout"), "{stderr}");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "nothing written after a timeout");
    for bad in ["0", "-3", "nan", "inf", "1e9", "soon"] {
        let o = vkdeform(&[&format!("--fence-timeout={bad}"), "info"]);
        assert_eq!(o.status.code(), Some(2), "--fence-timeout {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("fence-timeout"), "{bad}");
    }
}

/// A short soak writes its files and holds its checks; nonsense counts are refused.
#[test]
fn a_short_soak_holds_its_checks_and_writes_its_files() {
    let out = tmp("soak");
    let o = vkdeform(&["bench", "--soak", "12", "--grid", "8", "--out", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("soak: 12 grabs in "), "{stdout}");
    assert!(stdout.contains("0 frames with NaN/Inf, 0 at the pass cap"), "{stdout}");
    assert!(stdout.contains("device memory +0 bytes after the warm-up"), "{stdout}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("soak.json")).unwrap()).unwrap();
    assert_eq!(json["drags"], 12);
    assert!(json["chainmail_passes_total"].as_u64().unwrap() > 0);
    assert_eq!(json["failures"].as_array().unwrap().len(), 0);
    let csv = std::fs::read_to_string(out.join("soak.csv")).unwrap();
    assert!(csv.starts_with("device,driver,profile,command,drag,host_rss_mib"), "{csv}");
    for bad in ["0", "-1", "x"] {
        let o = vkdeform(&["bench", "--soak", bad, "--out", out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "--soak {bad}");
    }
    // The soak honours --storage and --memory-budget (bricked, with resident bricks sampled),
    // --grid up to 256 and --volume.
    let o = vkdeform(&[
        "--storage",
        "bricked",
        "--memory-budget",
        "4",
        "bench",
        "--soak",
        "6",
        "--grid",
        "16",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("0 with a link over tolerance, 0 with a fold"), "{stdout}");
    assert!(stdout.contains("(bricked grid)"), "{stdout}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("soak.json")).unwrap()).unwrap();
    assert_eq!(json["storage"], "bricked");
    assert!(json["samples"][0]["forward_bricks_resident"].as_u64().unwrap() > 0, "{json}");
    let o = vkdeform(&["bench", "--soak", "5", "--grid", "257", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("2..=256"));
    let missing = out.join("no-such-volume.nii");
    let o = vkdeform(&["bench", "--soak", "5", "--volume", missing.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-volume.nii"));
}

/// Rows the CSV marks as on the Pareto front.
fn front_count(rows: &[Vec<String>], pareto: usize) -> usize {
    rows.iter().filter(|r| r[pareto] == "true").count()
}

#[test]
fn the_demo_says_which_preset_it_chose_and_why_and_preset_overrides() {
    let dir = tmp("preset");
    let out = dir.join("out");
    let args = |extra: &[&str]| {
        let mut a = vec!["demo", "--volume", "phantom:mri-head", "--out", out.to_str().unwrap()];
        a.extend(["--size", "48", "--phantom-size", "32", "--grid", "8"]);
        a.extend(extra);
        vkdeform(&a)
    };
    let o = args(&[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let line = stdout.lines().find(|l| l.starts_with("transfer function:")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(line.contains("mri-head") && line.contains("not Hounsfield units") && line.contains("Otsu"), "{line}");
    let o = args(&["--preset", "ct-head"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("transfer function: ct-head (requested)"), "{stdout}");
    let o = args(&["--preset", "pet"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("unknown preset `pet`") && stderr.contains("mri-head"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
