//! The validation canary: proves that the validation layer and synchronization validation are
//! really on in tests, so that "zero messages" in the other tests means something.

mod common;

use vkdeform::vk::Buffer;

#[test]
fn clean_work_gives_no_messages() {
    let ctx = common::gpu();
    let buf = Buffer::storage(&ctx, "canary clean", 256).unwrap();
    ctx.submit("canary clean", |rec| {
        // The barrier between the two writes is derived by the recorder (nothing written here).
        rec.fill_buffer(&buf, 1);
        rec.fill_buffer(&buf, 2);
        Ok(())
    })
    .unwrap();
    let words: Vec<u32> = ctx.read_buffer(&buf).unwrap();
    assert_eq!(words, vec![2u32; 64]);
    common::assert_clean(&ctx);
}

#[test]
fn a_missing_barrier_is_caught_by_synchronization_validation() {
    let ctx = common::gpu();
    let buf = Buffer::storage(&ctx, "canary hazard", 256).unwrap();
    ctx.submit("canary hazard", |rec| {
        rec.fill_buffer(&buf, 1);
        // A fill that declares nothing, so no barrier is derived: write-after-write hazard.
        rec.fill_buffer_undeclared(&buf, 2);
        Ok(())
    })
    .unwrap();
    ctx.wait_idle().unwrap();
    let msgs = ctx.validation_messages();
    assert!(
        msgs.iter().any(|m| m.contains("SYNC-HAZARD-WRITE-AFTER-WRITE")),
        "expected a WAW hazard report, got {msgs:?}"
    );
    // The message names the buffer by its debug name.
    assert!(msgs.iter().any(|m| m.contains("canary hazard")), "{msgs:?}");
}
