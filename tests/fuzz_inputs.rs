//! Fuzzing (proptest-driven; cargo fuzz needs a nightly toolchain this project does not use):
//! the scene parser and the viewer's replay parser get corrupted copies of real files (the
//! example scenes, the example replay) and must either accept them or refuse them as bad user
//! input (exit code 2 class), never panic. The volume loaders' targets are in tests/loaders.rs.
//! 300 cases per target by default; `VKDEFORM_FUZZ_CASES=N` for a long run (docs/ROBUSTNESS.md).

mod common;

use common::fuzz::{apply, edit_strategy};
use proptest::prelude::*;
use vkdeform::scene::Scene;
use vkdeform::viewer::replay::Replay;

fn cases() -> u32 {
    std::env::var("VKDEFORM_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300)
}

const SCENES: [&str; 3] = [
    include_str!("../examples/head-grab.toml"),
    include_str!("../examples/sphere-two-grabs.toml"),
    include_str!("../examples/slab-opposing-pins.toml"),
];
const REPLAYS: [&str; 2] = [include_str!("../examples/view-drag.json"), include_str!("data/viewer_all_keys.json")];

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn corrupted_scenes_are_refused_by_key_or_parsed_never_panic(
        seed in 0usize..SCENES.len(),
        edits in prop::collection::vec(edit_strategy(), 1..6),
    ) {
        let bytes = apply(SCENES[seed].as_bytes().to_vec(), &edits);
        let text = String::from_utf8_lossy(&bytes);
        match Scene::parse(&text, "fuzz.toml") {
            // A scene that parses must also validate or be refused as input, not crash later.
            Ok(s) => {
                if let Err(e) = s.validate() {
                    prop_assert!(e.is_user_input(), "{}", e);
                }
            }
            Err(e) => prop_assert!(e.is_user_input(), "{}", e),
        }
    }

    #[test]
    fn corrupted_replays_are_refused_or_parsed_never_panic(
        seed in 0usize..REPLAYS.len(),
        edits in prop::collection::vec(edit_strategy(), 1..6),
    ) {
        let bytes = apply(REPLAYS[seed].as_bytes().to_vec(), &edits);
        let text = String::from_utf8_lossy(&bytes);
        match Replay::parse(&text, "fuzz.json") {
            Ok(r) => {
                // Whatever parses round-trips and keeps the checked invariants.
                prop_assert!(r.events.windows(2).all(|w| w[0].frame <= w[1].frame));
                let again = Replay::parse(std::str::from_utf8(&r.to_json().unwrap()).unwrap(), "again").unwrap();
                prop_assert_eq!(again, r);
            }
            Err(e) => prop_assert!(e.is_user_input() && e.to_string().starts_with("--replay"), "{}", e),
        }
    }
}
