//! The process's peak resident memory, as the build report (per stage) and the replay report
//! (the runtime process) state it. Linux only: read from `/proc/self/status` (`VmHWM`), reset
//! by writing `5` to `/proc/self/clear_refs` (Linux >= 4.0). Elsewhere, or where `/proc` is
//! not readable, the values are `None` and nothing fails.

/// The peak resident set size of this process since it started or since the last
/// [`reset_peak_rss`], in MiB.
pub fn peak_rss_mib() -> Option<f64> {
    status_kib("VmHWM:").map(|kib| kib as f64 / 1024.0)
}

/// The resident set size now, in MiB.
pub fn rss_mib() -> Option<f64> {
    status_kib("VmRSS:").map(|kib| kib as f64 / 1024.0)
}

/// Starts a new peak: the next [`peak_rss_mib`] is the peak from now on (the kernel sets the
/// mark to the current resident size). Returns whether the kernel took the reset; without it
/// the peak stays the process's whole-life peak.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn status_kib(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_status_kib(&status, field)
}

/// `field` of a `/proc/PID/status` text, in kB (`VmHWM:    12345 kB`).
fn parse_status_kib(status: &str, field: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with(field))?;
    let mut words = line[field.len()..].split_whitespace();
    let value = words.next()?.parse().ok()?;
    (words.next() == Some("kB")).then_some(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_fields_parse_and_odd_lines_do_not() {
        let text = "Name:\tplumb-run\nVmHWM:\t  123456 kB\nVmRSS:\t   2048 kB\nVmOdd:\t 12 pages\n";
        assert_eq!(parse_status_kib(text, "VmHWM:"), Some(123456));
        assert_eq!(parse_status_kib(text, "VmRSS:"), Some(2048));
        assert_eq!(parse_status_kib(text, "VmOdd:"), None);
        assert_eq!(parse_status_kib(text, "VmSwap:"), None);
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn peak_covers_a_large_allocation_and_reset_lowers_it() {
        let before = peak_rss_mib().expect("Linux has /proc/self/status");
        // 256 MiB touched page by page: resident, so the peak must rise by about that much.
        let mut big = vec![0u8; 256 << 20];
        for i in (0..big.len()).step_by(4096) {
            big[i] = 1;
        }
        let peak = peak_rss_mib().unwrap();
        assert!(peak >= before.max(rss_mib().unwrap() - 1.0), "peak {peak} MiB, before {before} MiB");
        assert!(peak - before >= 200.0 || before >= 256.0, "peak {peak} MiB did not see the 256 MiB buffer (before {before} MiB)");
        std::hint::black_box(&big);
        drop(big);
        if reset_peak_rss() {
            let after = peak_rss_mib().unwrap();
            assert!(after < peak - 200.0, "reset left the peak at {after} MiB (was {peak} MiB)");
        }
    }
}
