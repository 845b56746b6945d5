//! What the process pays, read from the kernel: peak resident set size (VmHWM in
//! /proc/self/status), which on lavapipe includes device memory (it is host memory there).

/// Resets the peak RSS to the current RSS (writing 5 to /proc/self/clear_refs, Linux 4.0 and
/// later), so that the next reading is the peak of what follows. False where not supported.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Peak resident set size since the process started or the last reset, bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    status_kib("VmHWM:").map(|k| k * 1024)
}

/// Resident set size now, bytes.
pub fn rss_bytes() -> Option<u64> {
    status_kib("VmRSS:").map(|k| k * 1024)
}

fn status_kib(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the current RSS, not an earlier peak: other tests of this binary run in the
    /// same process and move both.
    #[test]
    fn the_peak_covers_touched_memory() {
        let v = vec![1u8; 64 << 20];
        std::hint::black_box(&v);
        let (rss, peak) = (rss_bytes().expect("VmRSS in /proc/self/status"), peak_rss_bytes().unwrap());
        assert!(rss >= 60 << 20 && peak >= rss, "rss {rss}, peak {peak}");
    }
}
