//! The renderer's host side: camera, proxy slices, render settings. The GPU passes live in
//! `stages::render` (slices), `stages::raycast`, `stages::preintegrate` and `stages::pick`.

pub mod annotate;
pub mod camera;
pub mod png;
pub mod slices;

pub use camera::Camera;
