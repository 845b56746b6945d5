//! The viewer under Xvfb on lavapipe: a replayed drag deforms the head phantom, the
//! screenshots before and after differ where the drag was (and not in the corners), the whole
//! session has zero validation and synchronization-validation messages, and recording during
//! the replay gives back the same input.
//!
//! Needs `xvfb-run` (Debian package xvfb) and the X client libraries winit loads
//! (libx11-xcb1, libxcursor1, libxrandr2, libxi6, libxkbcommon-x11-0); a missing one fails the
//! test with a message, never a skip.

use std::path::{Path, PathBuf};
use std::process::Command;

use vkdeform::viewer::replay::Replay;

/// Window 256², render 128²: window pixels are two render pixels.
const REPLAY: &str = r#"{ "format": "vkdeform-replay", "version": 1, "window": [256, 256],
  "events": [
    { "frame": 1, "kind": "key", "key": "S" },
    { "frame": 2, "kind": "cursor", "x": 128.0, "y": 136.0 },
    { "frame": 2, "kind": "button", "button": "left", "pressed": true },
    { "frame": 3, "kind": "cursor", "x": 140.0, "y": 136.0 },
    { "frame": 4, "kind": "cursor", "x": 152.0, "y": 136.0 },
    { "frame": 5, "kind": "button", "button": "left", "pressed": false },
    { "frame": 6, "kind": "key", "key": "S" },
    { "frame": 7, "kind": "key", "key": "Escape" }
  ] }"#;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vkdeform-view-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 temporary path")
}

/// Runs `vkdeform ARGS` under `xvfb-run` with validation on; asserts success and returns
/// stdout and stderr.
fn view_under_xvfb(args: &[&str]) -> (String, String) {
    let run = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 640x480x24", env!("CARGO_BIN_EXE_vkdeform")])
        .args(args)
        .env("VKDEFORM_VALIDATION", "1")
        .output()
        .unwrap_or_else(|e| panic!("cannot run xvfb-run ({e}): apt-get install xvfb"));
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "viewer failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

fn rgb(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn a_replayed_drag_deforms_the_head_where_it_was_dragged() {
    let dir = tmp("drag");
    let replay = dir.join("drag.json");
    std::fs::write(&replay, REPLAY).unwrap();
    let recorded = dir.join("recorded.json");
    let shots = dir.join("shots");
    let args = ["view", "--size", "128", "--replay", path(&replay), "--record", path(&recorded), "--out", path(&shots)];
    let (stdout, stderr) = view_under_xvfb(&args);
    assert!(stdout.contains("viewer: 7 frames (7 presented)"), "{stdout}");
    assert!(stdout.contains("validation messages: 0"), "{stdout}\n{stderr}");
    // Two drag steps (the cursor moved in frames 3 and 4) and ChainMail ran in both.
    assert!(stdout.contains(", 2 drag steps, "), "{stdout}");
    // Every frame of the replayed session ends with its links held.
    assert!(stdout.contains("links: 0 frames ended with a link over 1e-4 h"), "{stdout}");

    let (w, h, before) = rgb(&shots.join("screenshot-000.png"));
    let (w2, h2, after) = rgb(&shots.join("screenshot-001.png"));
    assert_eq!((w, h, w2, h2), (128, 128, 128, 128));
    let diff = |x0: u32, y0: u32, x1: u32, y1: u32| {
        let (mut sum, mut n) = (0.0f64, 0u32);
        for y in y0..y1 {
            for x in x0..x1 {
                let i = ((y * w + x) * 3) as usize;
                sum += (0..3).map(|c| (before[i + c] as f64 - after[i + c] as f64).abs()).sum::<f64>() / 3.0;
                n += 1;
            }
        }
        sum / n as f64
    };
    // The drag went from render pixel (64, 68) to (76, 68): around it the image changed...
    let near = diff(54, 58, 90, 80);
    assert!(near > 4.0, "mean change near the drag {near:.2} of 255");
    // ...and the head went the drag's way: its silhouette's centroid moved right (the drag was
    // 12 render pixels along +x; the nearly rigid skull carries most of the head along), not up
    // or down; the empty corners did not change at all.
    let centroid = |img: &[u8]| {
        let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                if img[i] as u32 + img[i + 1] as u32 + img[i + 2] as u32 > 30 {
                    (sx, sy, n) = (sx + x as f64, sy + y as f64, n + 1.0);
                }
            }
        }
        (sx / n, sy / n)
    };
    let ((bx, by), (ax, ay)) = (centroid(&before), centroid(&after));
    assert!(ax - bx > 2.0 && (ay - by).abs() < 0.5, "centroid ({bx:.2}, {by:.2}) -> ({ax:.2}, {ay:.2})");
    for (x, y) in [(0, 0), (w - 16, 0), (0, h - 16), (w - 16, h - 16)] {
        assert_eq!(diff(x, y, x + 16, y + 16), 0.0, "corner at ({x}, {y}) changed");
    }

    // Recording while replaying gives back the replay's input, frame for frame.
    let original = Replay::parse(REPLAY, "test").unwrap();
    let again = Replay::load(&recorded).unwrap();
    assert_eq!(again.events, original.events);
    assert_eq!(again.window, original.window);
}

#[test]
fn a_bad_replay_is_refused_before_any_window_opens() {
    let dir = tmp("bad");
    let replay = dir.join("bad.json");
    std::fs::write(&replay, REPLAY.replace("\"S\"", "\"Q\"")).unwrap();
    // No xvfb-run: the file is checked first, so no display is needed to refuse it.
    let run = Command::new(env!("CARGO_BIN_EXE_vkdeform"))
        .args(["view", "--replay"])
        .arg(&replay)
        .arg("--out")
        .arg(dir.join("shots"))
        .env_remove("DISPLAY")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--replay") && stderr.contains("unknown key `Q`"), "{stderr}");
    assert!(!dir.join("shots").exists(), "nothing written");
    // Without a display the viewer says what it needs.
    let run = Command::new(env!("CARGO_BIN_EXE_vkdeform")).args(["view"]).env_remove("DISPLAY").output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("xvfb-run"), "{stderr}");
}

/// A drag and an orbit (examples/view-session.json) with a frame budget no lavapipe frame can
/// hold: the frames during the input render below --size, the frame after it at --size, and
/// the title says which.
#[test]
fn frames_during_a_drag_and_an_orbit_drop_resolution_and_come_back_at_rest() {
    let dir = tmp("session");
    let shots = dir.join("shots");
    let replay = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/view-session.json");
    let args = ["view", "--size", "128", "--fps", "240", "--replay", replay, "--out", path(&shots)];
    let (stdout, stderr) = view_under_xvfb(&args);
    assert!(stdout.contains("interactive: 22 frames during drags and orbits"), "{stdout}\n{stderr}");
    let line = stdout.lines().find(|l| l.starts_with("interactive:")).unwrap();
    let sides: Vec<u32> = line
        .split("render sides ")
        .nth(1)
        .unwrap()
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|t| t.parse().ok())
        .collect();
    // min, max, last: below the full 128 while the input moved (240 fps is 4 ms a frame).
    assert!(sides.len() == 3 && sides[1] < 128 && sides[0] >= 32, "{line}");
    // The last frames rest (a screenshot, Esc): full resolution, not marked interactive.
    assert!(stdout.contains("at 128x128 | grid"), "{stdout}");
    assert!(stdout.contains("validation messages: 0"), "{stdout}\n{stderr}");
    let (w, h, _) = rgb(&shots.join("screenshot-000.png"));
    assert_eq!((w, h), (128, 128));
}

/// Every key, an orbit (right drag and Alt + left drag), the wheel, a resize and a grid change
/// on a bricked grid: the session runs through with zero validation messages, makes the
/// swapchain again for the new window size and reports each toggle.
#[test]
fn every_key_orbit_zoom_resize_and_grid_change_run_clean() {
    let dir = tmp("keys");
    let replay = dir.join("keys.json");
    std::fs::write(&replay, include_str!("data/viewer_all_keys.json")).unwrap();
    let shots = dir.join("shots");
    let args = ["--storage", "bricked", "view", "--size", "96", "--replay", path(&replay), "--out", path(&shots)];
    let (stdout, stderr) = view_under_xvfb(&args);
    for line in [
        "Backspace        reset the deformation",
        "illumination off",
        "render mode Slices",
        "relaxation off",
        "deformation reset",
        "grid 64^3",
        "relaxation on",
        "window 320x200",
        "viewer: 19 frames (19 presented), 2 drag steps, ",
        "1 swapchains made again",
        "validation messages: 0",
    ] {
        assert!(stdout.contains(line), "missing `{line}`:\n{stdout}\n{stderr}");
    }
    let (w, h, _) = rgb(&shots.join("screenshot-000.png"));
    assert_eq!((w, h), (96, 96));
}
