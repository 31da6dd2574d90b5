//! `flowshadow bench`: the service's latency, CPU and memory, or a soak.

use super::{runtime, BenchArgs, CliError};

/// `flowshadow bench`.
pub fn bench(a: BenchArgs) -> Result<(), CliError> {
    if !(a.seconds.is_finite() && a.seconds >= 1.0) {
        return Err(CliError::Usage("--seconds must be at least 1".into()));
    }
    if a.blind_after.is_some_and(|b| !(b.is_finite() && b >= 0.0)) {
        return Err(CliError::Usage("--blind-after must be 0 or more seconds".into()));
    }
    let exe = std::env::current_exe().ok();
    if let Some(secs) = a.soak {
        return soak(secs, a.every, a.json, exe);
    }
    let mode = match a.mode.as_str() {
        "two_sources" => crate::io::config::SimMode::TwoSources,
        _ => crate::io::config::SimMode::Flight,
    };
    let r = runtime()?
        .block_on(crate::bench::run(a.seconds, exe, mode, a.blind_after))
        .map_err(|source| CliError::Io {
            path: "bench".into(),
            source,
        })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r).expect("serialises"));
        return Ok(());
    }
    let opt = |v: Option<f64>, unit: &str| {
        v.map(|x| format!("{x:.2} {unit}"))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "flowshadow bench ({} s per part, sim mode {}, method in use {})",
        a.seconds,
        r.mode,
        r.method.unwrap_or("none")
    );
    println!(
        "  latency, array frame to WIND_COV: p50 {} us, p99 {} us over {} WIND_COVs (target < 1000 us)",
        r.latency_p50_us, r.latency_p99_us, r.samples
    );
    println!(
        "  `run` with the sim source at 100 Hz, telemetry at 50 Hz: CPU {} of one core (target < 2 %), peak RSS {} (target < 20 MB)",
        opt(r.cpu_percent, "%"),
        opt(r.peak_rss_mb, "MB")
    );
    Ok(())
}

fn soak(secs: f64, every: f64, json: bool, exe: Option<std::path::PathBuf>) -> Result<(), CliError> {
    if !(secs.is_finite() && secs >= 10.0) {
        return Err(CliError::Usage("--soak must be at least 10 seconds".into()));
    }
    if !(every.is_finite() && every >= 1.0) {
        return Err(CliError::Usage("--every must be at least 1 second".into()));
    }
    let exe = exe.ok_or_else(|| CliError::Usage("cannot find this executable to run as the child".into()))?;
    if !json {
        println!("flowshadow bench --soak {secs}: `run` with the sim source at 100 Hz, telemetry at 50 Hz, readings every {every} s");
        println!(
            "{:>8}  {:>9}  {:>6}  {:>9}  {:>11}",
            "t (s)", "RSS (kB)", "CPU %", "WIND_COVs", "max gap (s)"
        );
    }
    let r = runtime()?
        .block_on(crate::bench::soak(secs, every, exe, |s| {
            if !json {
                println!(
                    "{:>8.0}  {:>9}  {:>6.2}  {:>9}  {:>11.3}",
                    s.t_s, s.rss_kb, s.cpu_percent, s.wind_covs, s.max_gap_s
                );
            }
        }))
        .map_err(|source| CliError::Io {
            path: "bench --soak".into(),
            source,
        })?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r).expect("serialises"));
        return Ok(());
    }
    let verdict = |ok: bool| if ok { "ok" } else { "OVER TARGET" };
    let last = r.samples.last().map_or(0.0, |s| s.t_s);
    let growth = if last >= 3600.0 {
        let per_h = r.rss_growth_mb / (last / 3600.0);
        format!("{per_h:+.3} MB/h (target < 1: {})", verdict(per_h < 1.0))
    } else {
        "(run --soak 3600 to judge the 1 MB/h target)".to_string()
    };
    println!(
        "  RSS {:+.3} MB from the first reading to the last {growth}; over the second half {:+.3} MB/h",
        r.rss_growth_mb, r.rss_slope_mb_per_h
    );
    println!(
        "  largest WIND_COV gap {:.3} s (target <= 0.5: {}); WIND_COV {:.2} Hz",
        r.max_gap_s,
        verdict(r.max_gap_s <= 0.5),
        r.wind_cov_hz
    );
    Ok(())
}
