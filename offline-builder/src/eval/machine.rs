//! Where a report was made: the commit plumb-build was built from and the machine it ran on,
//! read from /proc (no extra dependency; fields the system does not give are "unknown").

use serde::Serialize;

/// The machine an evaluation ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub hostname: String,
    pub cpu: String,
    /// Cores this process may use.
    pub cores: usize,
    pub memory_gib: f64,
    pub kernel: String,
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
}

impl Machine {
    pub fn this() -> Self {
        let cpu = read("/proc/cpuinfo")
            .and_then(|c| c.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string()));
        let mem_kib = read("/proc/meminfo")
            .and_then(|m| m.lines().find(|l| l.starts_with("MemTotal:")).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse::<f64>().ok()));
        Machine {
            hostname: read("/proc/sys/kernel/hostname").unwrap_or_else(|| "unknown".into()),
            cpu: cpu.unwrap_or_else(|| "unknown".into()),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            memory_gib: mem_kib.map_or(0.0, |k| k / (1024.0 * 1024.0)),
            kernel: read("/proc/sys/kernel/osrelease").unwrap_or_else(|| "unknown".into()),
        }
    }

    /// One line for the report's provenance.
    pub fn summary(&self) -> String {
        format!("{} ({} cores, {:.0} GiB, Linux {}), host {}", self.cpu, self.cores, self.memory_gib, self.kernel, self.hostname)
    }
}

/// The commit plumb-build was built from (build.rs), or "unknown".
pub const COMMIT: &str = env!("PLUMB_COMMIT");
