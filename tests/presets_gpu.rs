//! Any head volume gets transfer functions that show it: `auto` picks `ct-head` for Hounsfield
//! units and fits `mri-head` to the histogram of anything else (u8 or u16 MRI, no negatives).
//! Judged on the render: the head's silhouette covers a plausible share of the image, the
//! background around it stays dark, and the head is not black. The same judgement fails the
//! CT preset on an MRI volume (the almost black image a new user saw), so it can fail.

mod common;

use glam::{DVec3, UVec3, Vec2};
use vkdeform::demo::{self, DemoOptions};
use vkdeform::engine::Engine;
use vkdeform::render::png::RgbaImage;
use vkdeform::volume::{phantom, Volume};

/// What the render shows: (share of pixels with luminance over 0.05, mean luminance of the
/// outer 8-pixel ring, mean luminance over the silhouette).
fn judge(img: &RgbaImage) -> (f64, f64, f64) {
    let lum = |p: &[f32; 4]| (0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]) as f64;
    let (w, h) = (img.width as usize, img.height as usize);
    let (mut lit, mut lit_sum, mut ring, mut ring_n) = (0usize, 0.0, 0.0, 0usize);
    for y in 0..h {
        for x in 0..w {
            let l = lum(&img.pixels[y * w + x]);
            if l > 0.05 {
                lit += 1;
                lit_sum += l;
            }
            if x < 8 || y < 8 || x + 8 >= w || y + 8 >= h {
                ring += l;
                ring_n += 1;
            }
        }
    }
    (lit as f64 / (w * h) as f64, ring / ring_n as f64, lit_sum / lit.max(1) as f64)
}

fn shows_the_head(j: (f64, f64, f64)) -> bool {
    let (silhouette, ring, head) = j;
    (0.2..=0.85).contains(&silhouette) && ring < 0.01 && head > 0.15
}

/// Renders `volume` through the demo's scene with `preset` at 96², and drags once.
fn render(ctx: &vkdeform::vk::Context, volume: Volume, preset: &str) -> (Engine, RgbaImage) {
    let o = DemoOptions {
        width: 96,
        height: 96,
        grid: 16,
        progress: false,
        preset: Some(preset.into()),
        ..Default::default()
    };
    let mut scene = demo::scene_for(&o);
    scene.interactions.clear();
    let mut e = Engine::with_volume(ctx.clone(), scene, volume, false).unwrap();
    let (cam, rs) = (e.scene.camera, e.scene.render.settings());
    let (img, _) = e.render(&cam, &rs).unwrap();
    (e, img)
}

/// The name of the material of grid element `el`.
fn material_at(e: &Engine, el: UVec3) -> String {
    let (_, materials) = e.scene.transfer_functions().unwrap();
    let m = e.read_tissue().unwrap().material[e.geometry.index(el)];
    materials[m as usize].name.clone()
}

/// Elements whose centre lies inside the phantom's head (its ellipsoid, level 0.95; see
/// src/volume/phantom.rs) but which were classified as the air around it.
fn air_inside_the_head(e: &Engine) -> usize {
    let (_, materials) = e.scene.transfer_functions().unwrap();
    let tissue = e.read_tissue().unwrap();
    let g = e.geometry;
    let (c, radii) = (glam::Vec3::new(0.5, 0.48, 0.5), glam::Vec3::new(0.36, 0.42, 0.40));
    (0..g.len())
        .filter(|&i| {
            let p = (g.coord(i).as_vec3() + 0.5) / g.dims.as_vec3();
            ((p - c) / radii).length() < 0.95 && materials[tissue.material[i] as usize].name == "background"
        })
        .count()
}

/// The MRI phantom on a u16 scale: the same head, intensities times 16 (0 to 3552).
fn mri_u16(dims: UVec3) -> Volume {
    let mut v = phantom::generate("mri-head", dims, DVec3::ONE).unwrap();
    v.data.iter_mut().for_each(|x| *x *= 16.0);
    v
}

#[test]
fn an_mri_head_gets_the_fitted_preset_and_shows_the_head() {
    let ctx = common::gpu();
    let dims = UVec3::splat(64);
    for (label, volume) in [("u8", phantom::generate("mri-head", dims, DVec3::ONE).unwrap()), ("u16", mri_u16(dims))] {
        let (mut e, img) = render(&ctx, volume.clone(), "auto");
        let c = e.preset.clone().expect("auto resolves");
        assert_eq!(c.name, "mri-head", "{label}: {}", c.reason);
        assert!(c.reason.contains("not Hounsfield units"), "{}", c.reason);
        let j = judge(&img);
        eprintln!("{label} MRI, auto -> mri-head: silhouette {:.3}, ring {:.4}, head {:.3}", j.0, j.1, j.2);
        assert!(shows_the_head(j), "{label}: the fitted preset does not show the head: {j:?}");
        // The fitted materials deform it: a drag on the head hits tissue and moves it.
        let f = e.drag(Vec2::new(48.0, 52.0), Vec2::new(54.0, 52.0), false).unwrap();
        assert!(f.pick.as_ref().unwrap().hit && f.chainmail.moved_total > 8, "{label}: {:?}", f.chainmail);
        assert_eq!(material_at(&e, UVec3::ZERO), "background", "{label}: the air around the head");
        assert_ne!(material_at(&e, UVec3::splat(8)), "background", "{label}: the head's centre");
        // Inside the head nothing deforms like air, though the skull and the eyes are as dark
        // as air in T1 (mutation seen to fail: `bash scripts/mutants.sh
        // mri-background-below-otsu`, everything below Otsu's threshold called air).
        let inside_as_air = air_inside_the_head(&e);
        assert_eq!(inside_as_air, 0, "{label}: elements inside the head classified as background");
        // The CT preset on the same volume. On the u16 scale the background noise (0 to 192)
        // lands in the CT ramp above 150 HU: the glowing box a new user saw, and the judgement
        // fails, so it can fail (seen: silhouette 0.638, ring 0.029). On the u8 scale this
        // phantom's fat (210) falls in the CT bone ramp and the head shows (silhouette 0.286,
        // head 0.549 against 0.721); there the materials are what is wrong: the air around the
        // head is soft tissue.
        let (ct_engine, ct) = render(&ctx, volume, "ct-head");
        let j = judge(&ct);
        eprintln!("{label} MRI, ct-head forced: silhouette {:.3}, ring {:.4}, head {:.3}", j.0, j.1, j.2);
        if label == "u16" {
            assert!(!shows_the_head(j), "{label}: ct-head on MRI intensities passed the judgement: {j:?}");
        }
        assert_eq!(
            material_at(&ct_engine, UVec3::ZERO),
            "skin and soft tissue",
            "{label}: ct-head's air range misses MRI air"
        );
    }
    common::assert_clean(&ctx);
}

#[test]
fn a_ct_head_keeps_the_ct_preset() {
    let ctx = common::gpu();
    let (e, img) = render(&ctx, phantom::generate("head", UVec3::splat(64), DVec3::ONE).unwrap(), "auto");
    let c = e.preset.clone().expect("auto resolves");
    assert_eq!(c.name, "ct-head", "{}", c.reason);
    assert!(c.reason.contains("Hounsfield units"), "{}", c.reason);
    let j = judge(&img);
    eprintln!("CT, auto -> ct-head: silhouette {:.3}, ring {:.4}, head {:.3}", j.0, j.1, j.2);
    assert!(shows_the_head(j), "{j:?}");
    common::assert_clean(&ctx);
}
