//! A derived barrier allocates nothing once a recording has made its first (issue 19: "no
//! allocation per barrier"): the recorder keeps its barrier vectors and its pending uses across
//! calls, and notes each resource's track once per recording. Counted with
//! a global allocator that counts this process's Rust allocations (the driver and the layer
//! allocate through C and are not counted), on both barrier paths (synchronization2 and the
//! Vulkan 1.0 form of restricted mode), with validation on.
//!
//! Mutation seen to fail: the old `barrier` (a `Vec` of plans and a `Vec` per barrier kind,
//! every call) fails with "10 barrier calls allocated 20 times".

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use vkdeform::vk::{vk, Context, ContextOptions, Image};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (above).
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Rust allocations made while recording `calls` copies between two images into one
/// submission, each after the barrier the recorder derives (both images change layout every
/// time), counted inside the recording only.
fn allocations_for(ctx: &Context, images: &[Image; 2], calls: usize) -> u64 {
    let mut counted = 0;
    ctx.submit("barrier allocation count", |rec| {
        // The first calls may size the recorder's vectors and note each resource's track before
        // the recording (once per resource): not counted.
        rec.copy_image(&images[0], &images[1]);
        rec.copy_image(&images[1], &images[0]);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for k in 0..calls {
            let (src, dst) = if k % 2 == 0 { (&images[1], &images[0]) } else { (&images[0], &images[1]) };
            rec.copy_image(src, dst);
        }
        counted = ALLOCATIONS.load(Ordering::Relaxed) - before;
        Ok(())
    })
    .unwrap();
    counted
}

fn check(ctx: &Context) {
    let f = vk::Format::R32G32B32A32_SFLOAT;
    let images = [
        Image::storage_3d(ctx, "barrier test A", [4, 4, 4], f).unwrap(),
        Image::storage_3d(ctx, "barrier test B", [4, 4, 4], f).unwrap(),
    ];
    ctx.submit("images written", |rec| {
        for img in &images {
            rec.clear_image(img, [0.0; 4]);
        }
        Ok(())
    })
    .unwrap();
    let few = allocations_for(ctx, &images, 10);
    let many = allocations_for(ctx, &images, 1000);
    assert_eq!(few, 0, "10 derived barriers allocated {few} times");
    assert_eq!(many, 0, "1000 derived barriers allocated {many} times");
    common::assert_clean(ctx);
}

#[test]
fn barrier_calls_allocate_nothing_on_either_path() {
    check(&common::gpu());
    let restricted = ContextOptions { validation: true, restricted: true, ..Default::default() };
    check(&Context::new(&restricted).unwrap());
}
