//! vkdeform: direct volume deformation on the GPU (Rößler, Wolff, Ertl), in hand-written Vulkan.
//!
//! The pipeline's stages live in [`stages`]; their CPU references in [`reference`]; the grid's
//! geometry and storage in [`grid`]; the Vulkan layer, which holds all `unsafe`, in [`vk`].

// `unsafe` lives in `vk` alone (its module allows it, with a SAFETY comment on every block).
#![deny(unsafe_code)]

pub mod bench;
pub mod demo;
pub mod device_settings;
pub mod engine;
pub mod error;
pub mod export;
pub mod files;
pub mod grid;
pub mod reference;
pub mod render;
pub mod scene;
pub mod stages;
pub mod viewer;
#[allow(unsafe_code)]
pub mod vk;
pub mod volume;

/// The SPIR-V of every shader in `shaders_glsl/`, compiled by build.rs.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));
}

pub use error::{Error, Result};
