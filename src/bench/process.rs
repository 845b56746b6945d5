//! What the process pays, read from the kernel: peak resident set size (VmHWM in
//! /proc/self/status), which on lavapipe includes device memory (it is host memory there).

/// Resets the peak RSS to the current RSS (writing 5 to /proc/self/clear_refs, Linux 4.0 and
/// later), so that the next reading is the peak of what follows. False where not supported.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Peak resident set size since the process started or the last reset, bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_grows_with_touched_memory_and_resets() {
        let before = peak_rss_bytes().expect("VmHWM in /proc/self/status");
        let v = vec![1u8; 64 << 20];
        std::hint::black_box(&v);
        let during = peak_rss_bytes().unwrap();
        assert!(during >= before + (60 << 20), "{before} -> {during}");
        drop(v);
        if reset_peak_rss() {
            assert!(peak_rss_bytes().unwrap() + (32 << 20) < during);
        }
    }
}
