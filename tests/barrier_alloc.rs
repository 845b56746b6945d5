//! A barrier call allocates nothing once a recording has made its first (issue 19: "no
//! allocation per barrier"): the recorder keeps its barrier vectors across calls. Counted with
//! a global allocator that counts this process's Rust allocations (the driver and the layer
//! allocate through C and are not counted), on both barrier paths (synchronization2 and the
//! Vulkan 1.0 form of restricted mode), with validation on.
//!
//! Mutation seen to fail: the old `barrier` (a `Vec` of plans and a `Vec` per barrier kind,
//! every call) fails with "10 barrier calls allocated 20 times".

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use vkdeform::vk::{vk, Access, Barrier, Context, ContextOptions, Image};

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

/// Rust allocations made while recording `calls` barrier calls (two images each) into one
/// submission, counted inside the recording only.
fn allocations_for(ctx: &Context, images: &[Image; 2], calls: usize) -> u64 {
    let mut counted = 0;
    ctx.submit("barrier allocation count", |rec| {
        // The first call may size the recorder's vectors: it is not counted.
        rec.barrier(&[
            Barrier::Image { image: &images[0], from: &[Access::ComputeWrite], to: &[Access::ComputeRead] },
            Barrier::Image { image: &images[1], from: &[Access::ComputeWrite], to: &[Access::ComputeRead] },
        ]);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for k in 0..calls {
            let (from, to) = if k % 2 == 0 {
                (Access::ComputeRead, Access::ComputeWrite)
            } else {
                (Access::ComputeWrite, Access::ComputeRead)
            };
            rec.barrier(&[
                Barrier::Image { image: &images[0], from: &[from], to: &[to] },
                Barrier::Image { image: &images[1], from: &[from], to: &[to] },
            ]);
        }
        counted = ALLOCATIONS.load(Ordering::Relaxed) - before;
        // Back to where the images rest (calls is even, so they end in ComputeRead).
        rec.barrier(&[
            Barrier::Image { image: &images[0], from: &[Access::ComputeRead], to: &[Access::ComputeWrite] },
            Barrier::Image { image: &images[1], from: &[Access::ComputeRead], to: &[Access::ComputeWrite] },
        ]);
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
    ctx.submit("images to rest", |rec| {
        for img in &images {
            rec.image_barrier(img, &[Access::Nothing], &[Access::ComputeWrite]);
        }
        Ok(())
    })
    .unwrap();
    let few = allocations_for(ctx, &images, 10);
    let many = allocations_for(ctx, &images, 1000);
    assert_eq!(few, 0, "10 barrier calls allocated {few} times");
    assert_eq!(many, 0, "1000 barrier calls allocated {many} times");
    common::assert_clean(ctx);
}

#[test]
fn barrier_calls_allocate_nothing_on_either_path() {
    check(&common::gpu());
    let restricted = ContextOptions { validation: true, restricted: true, ..Default::default() };
    check(&Context::new(&restricted).unwrap());
}
