//! CPU time per thread and peak memory of this process, from Linux's `/proc` (zero or `None`
//! elsewhere).

/// CPU time (user and system, ns) of this process's threads whose name starts with `prefix`,
/// plus SQLite worker threads (`sqlx-sqlite-wor…`), which belong to the aggregator.
pub fn thread_cpu_ns(prefix: &str) -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    let mut total = 0;
    for task in tasks.flatten() {
        let dir = task.path();
        let comm = std::fs::read_to_string(dir.join("comm")).unwrap_or_default();
        let comm = comm.trim();
        if !(comm.starts_with(prefix) || comm.starts_with("sqlx-sqlite")) {
            continue;
        }
        // schedstat's first field is the time on the CPU in ns.
        if let Some(ns) = std::fs::read_to_string(dir.join("schedstat"))
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        {
            total += ns;
        }
    }
    total
}

/// Peak resident set size of this process (`VmHWM`), MB.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
