//! The binding tables build.rs reflects from each shader's SPIR-V (issue 19): checked against
//! the GLSL by hand for a few shaders (names, kinds, accesses), resources bound by name in any
//! order, and a descriptor set that does not match its shader is refused naming the GLSL binding.
//!
//! Mutation seen to fail: reflecting the optimised SPIR-V instead of the unoptimised one (the
//! optimiser drops names and unused bindings) fails the build itself: "shaders_glsl/pick.comp
//! (pick.comp): bindings must be numbered 0, 1, 2, ...: `binding4` is binding 4, expected 3"
//! (and `tables_match_the_glsl` checks the names that version loses).

mod common;

use vkdeform::shaders::{self, Binding, BindingAccess, BindingKind};
use vkdeform::vk::{vk, Bound, ComputePipeline, DescriptorSet, Image};

fn table(bindings: &[Binding]) -> Vec<(u32, &str, BindingKind)> {
    bindings.iter().map(|b| (b.binding, b.name, b.kind)).collect()
}

#[test]
fn tables_match_the_glsl() {
    use BindingKind::*;
    // copy.comp: `binding = 0 ... image3D src`, `binding = 1 ... image3D dst`.
    assert_eq!(table(shaders::COPY_COMP.bindings), [(0, "src", StorageImage), (1, "dst", StorageImage)]);
    // pick.comp: render_common.glsl's uniform block P and three samplers, the TF and the result;
    // preint_tex is unused by pick but declared, so the layout must hold it.
    assert_eq!(
        table(shaders::PICK_COMP.bindings),
        [
            (0, "P", UniformBuffer),
            (1, "volume_tex", SampledImage),
            (2, "inverse_tex", SampledImage),
            (3, "preint_tex", SampledImage),
            (4, "Tf", StorageBuffer),
            (5, "result", StorageBuffer),
        ]
    );
    // The bricked variant adds the page table after the dense bindings.
    let bricked = table(shaders::PICK_BRICKED_COMP.bindings);
    assert_eq!(&bricked[..6], &table(shaders::PICK_COMP.bindings)[..]);
    assert_eq!(bricked.len(), 7);
    assert_eq!(bricked[6].2, StorageImage);
    // Every table numbers its bindings 0, 1, 2, ... and names each.
    for s in [shaders::CHAINMAIL_COMP, shaders::INVERT_BRICKED_COMP, shaders::SLICE_FRAG, shaders::BRICK_INIT_COMP] {
        for (i, b) in s.bindings.iter().enumerate() {
            assert_eq!(b.binding, i as u32, "{}", s.name);
            assert!(!b.name.is_empty() && !b.name.starts_with("binding"), "{}: unnamed binding {}", s.name, b.binding);
        }
    }
}

/// Each binding's access, which every dispatch declares and every derived barrier follows.
#[test]
fn accesses_match_the_glsl_qualifiers() {
    use BindingAccess::*;
    let access = |bindings: &[Binding]| bindings.iter().map(|b| (b.name, b.access)).collect::<Vec<_>>();
    // chainmail.comp: `readonly image3D src`, `writeonly image3D dst`, the tissue sampler,
    // `coherent buffer State` (read and written), `image3D start` (neither qualifier),
    // tissue.glsl's `readonly buffer MaterialTable`, its `readonly uimage3D
    // material_neighbours` (the packed materials of a dense grid) and its uniform block
    // MaterialCoefficients (read).
    assert_eq!(
        access(shaders::CHAINMAIL_COMP.bindings),
        [
            ("src", Read),
            ("dst", Write),
            ("material_index", Read),
            ("State", ReadWrite),
            ("start", ReadWrite),
            ("MaterialTable", Read),
            ("material_neighbours", Read),
            ("MaterialCoefficients", Read)
        ]
    );
    // pick.comp: the uniform block and the samplers are read, `readonly buffer Tf` too, and
    // `writeonly buffer Hit { ... } result` written (each member NonReadable in the SPIR-V).
    assert_eq!(
        access(shaders::PICK_COMP.bindings),
        [
            ("P", Read),
            ("volume_tex", Read),
            ("inverse_tex", Read),
            ("preint_tex", Read),
            ("Tf", Read),
            ("result", Write)
        ]
    );
    assert_eq!(access(shaders::COPY_COMP.bindings), [("src", Read), ("dst", Write)]);
    // A fragment shader's bindings are all read: a draw may not write (DescriptorSet refuses it).
    assert!(
        shaders::SLICE_FRAG.bindings.iter().all(|b| b.access == Read),
        "{:?}",
        access(shaders::SLICE_FRAG.bindings)
    );
}

#[test]
fn a_set_that_does_not_match_its_shader_names_the_binding() {
    let ctx = common::gpu();
    let f = vk::Format::R32G32B32A32_SFLOAT;
    let a = Image::storage_3d(&ctx, "reflect test image", [2, 2, 2], f).unwrap();
    let b = Image::storage_3d(&ctx, "reflect test image B", [2, 2, 2], f).unwrap();
    let buf = vkdeform::vk::Buffer::storage(&ctx, "reflect test buffer", 16).unwrap();
    let pipeline = ComputePipeline::new(&ctx, "reflect test copy", &shaders::COPY_COMP, 16, &ctx.workgroup()).unwrap();
    let refused = |name: &str, bound: &[vkdeform::vk::Named<'_>]| {
        DescriptorSet::new(&ctx, &pipeline, name, bound).err().expect("must be refused").to_string()
    };
    let e = refused("bad copy set", &[("src", Bound::StorageImage(&a)), ("dst", Bound::StorageBuffer(&buf))]);
    assert!(e.contains("binding 1 `dst` is a StorageImage, given a StorageBuffer"), "{e}");
    let e = refused("short copy set", &[("src", Bound::StorageImage(&a))]);
    assert!(e.contains("binding 1 `dst` is not given (the shader's bindings: 0 `src`, 1 `dst`)"), "{e}");
    let e = refused("misnamed copy set", &[("src", Bound::StorageImage(&a)), ("dest", Bound::StorageImage(&b))]);
    assert!(e.contains("the shader has no binding `dest` (its bindings: 0 `src`, 1 `dst`)"), "{e}");
    let e = refused("twice", &[("src", Bound::StorageImage(&a)), ("src", Bound::StorageImage(&b))]);
    assert!(e.contains("binding `src` given twice"), "{e}");
    // By name, in any order: `dst` given first still binds at 1. The copy then moves a's texels
    // into b (so the order reached the GPU), which the read-back shows.
    let set = DescriptorSet::new(
        &ctx,
        &pipeline,
        "good copy set",
        &[("dst", Bound::StorageImage(&b)), ("src", Bound::StorageImage(&a))],
    )
    .unwrap();
    ctx.upload_image(&a, &[[1.0f32, 2.0, 3.0, 4.0]; 8]).unwrap();
    ctx.upload_image(&b, &[[0.0f32; 4]; 8]).unwrap();
    ctx.submit("copy by name", |rec| {
        rec.bind_compute(&pipeline, &set);
        rec.push(&pipeline, &[2i32, 2, 2, 0]);
        rec.dispatch([1, 1, 1]);
        Ok(())
    })
    .unwrap();
    let out: Vec<[f32; 4]> = ctx.read_image(&b).unwrap();
    assert_eq!(out, vec![[1.0, 2.0, 3.0, 4.0]; 8]);
    common::assert_clean(&ctx);
}
