//! Timestamp queries.

use std::sync::Arc;

use ash::vk;

use super::context::{Context, Shared};
use crate::error::{Result, VkResultExt};

pub struct TimestampPool {
    shared: Arc<Shared>,
    pub(crate) raw: vk::QueryPool,
    count: u32,
}

impl TimestampPool {
    pub fn new(ctx: &Context, name: &str, count: u32) -> Result<Self> {
        let info = vk::QueryPoolCreateInfo::default().query_type(vk::QueryType::TIMESTAMP).query_count(count);
        // SAFETY: valid create info.
        let raw = unsafe { ctx.shared.device.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
        ctx.shared.namer.name(raw, name);
        Ok(Self { shared: ctx.shared.clone(), raw, count })
    }

    pub fn count(&self) -> u32 {
        self.count
    }

    /// Raw ticks of the first `n` queries (after the submission that wrote them has finished).
    pub fn ticks(&self, n: u32) -> Result<Vec<u64>> {
        let mut out = vec![0u64; n.min(self.count) as usize];
        // SAFETY: the queries were reset and written by a submission that was waited for.
        unsafe {
            self.shared.device.get_query_pool_results(
                self.raw,
                0,
                &mut out,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk("vkGetQueryPoolResults")?;
        let bits = self.shared.info.timestamp_valid_bits;
        if bits < 64 {
            let mask = (1u64 << bits) - 1;
            out.iter_mut().for_each(|t| *t &= mask);
        }
        Ok(out)
    }

    /// Milliseconds between consecutive pairs `(2i, 2i + 1)` of the first `2 * pairs` queries.
    pub fn pair_ms(&self, pairs: u32) -> Result<Vec<f64>> {
        let t = self.ticks(pairs * 2)?;
        let period = self.shared.info.timestamp_period_ns as f64;
        Ok(t.chunks(2).map(|p| p[1].wrapping_sub(p[0]) as f64 * period * 1e-6).collect())
    }

    /// Milliseconds between query `a` and query `b`.
    pub fn ms_between(ticks: &[u64], a: usize, b: usize, period_ns: f32) -> f64 {
        ticks[b].wrapping_sub(ticks[a]) as f64 * period_ns as f64 * 1e-6
    }
}

impl Drop for TimestampPool {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: no submission using it is in flight.
        unsafe { self.shared.device.destroy_query_pool(self.raw, None) };
    }
}
