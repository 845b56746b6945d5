//! A descriptor set kept while its resources stay the same.
//!
//! The renderer and the picker bind the same resources frame after frame (parameters, volume,
//! inverse grid, tables); making a descriptor pool and set for each frame, as they did, is an
//! allocation per frame for nothing. A [`SetCache`] keeps the last set with the ids of what it
//! binds ([`Buffer::id`], [`Image::id`], [`Sampler::id`]: never reused, unlike Vulkan handles)
//! and makes a new one only when one of them differs. A set is only dropped after the
//! submissions that used it have been waited for (`Context::submit` waits), so replacing it is
//! safe.

use super::context::Context;
use super::graphics::GraphicsPipeline;
use super::pipeline::{Bound, ComputePipeline, DescriptorSet, Named};
use crate::error::Result;

/// The last descriptor set of one use site, with the ids it was made for.
#[derive(Default)]
pub struct SetCache {
    key: Vec<u64>,
    set: Option<DescriptorSet>,
    made: u64,
}

/// The ids a set binds, in the order given (a sampled image gives two).
fn key_of(bound: &[Named<'_>]) -> Vec<u64> {
    let mut key = Vec::with_capacity(bound.len() + 2);
    for (_, b) in bound {
        match b {
            Bound::StorageImage(i) => key.push(i.id()),
            Bound::SampledImage(i, s) => key.extend([i.id(), s.id()]),
            Bound::StorageBuffer(b) | Bound::UniformBuffer(b) => key.push(b.id()),
        }
    }
    key
}

impl SetCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// The set of `pipeline` binding `bound`: the cached one if it binds the same resources.
    pub fn compute(
        &mut self,
        ctx: &Context,
        pipeline: &ComputePipeline,
        name: &str,
        bound: &[Named<'_>],
    ) -> Result<&DescriptorSet> {
        self.get(bound, || DescriptorSet::new(ctx, pipeline, name, bound))
    }

    /// As [`Self::compute`], for a graphics pipeline.
    pub fn graphics(
        &mut self,
        ctx: &Context,
        pipeline: &GraphicsPipeline,
        name: &str,
        bound: &[Named<'_>],
    ) -> Result<&DescriptorSet> {
        self.get(bound, || DescriptorSet::for_graphics(ctx, pipeline, name, bound))
    }

    /// How many sets this cache has made (one, as long as the resources stay the same).
    pub fn made(&self) -> u64 {
        self.made
    }

    fn get(&mut self, bound: &[Named<'_>], make: impl FnOnce() -> Result<DescriptorSet>) -> Result<&DescriptorSet> {
        let key = key_of(bound);
        if self.set.is_none() || self.key != key {
            // The old set first: its pool is freed before the new one is made.
            self.set = None;
            self.set = Some(make()?);
            self.key = key;
            self.made += 1;
        }
        Ok(self.set.as_ref().expect("made above"))
    }
}
