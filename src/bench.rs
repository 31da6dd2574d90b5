//! `flowshadow bench`: the service's latency, CPU and memory, measured.
//!
//! 1. **Latency**: the service in this process against the simulated vehicle
//!    over loopback UDP; for every WIND_COV, the time from the acquisition of
//!    the array frame it carries to its hand-over to the link (the filter
//!    window's own delay excluded: that is the signal, not the software).
//! 2. **CPU and peak RSS**: `flowshadow run` as a child process (this very
//!    binary) with the sim source at 100 Hz, against the simulated vehicle
//!    streaming telemetry at 50 Hz; CPU from `/proc/PID/stat` (utime+stime)
//!    over the run, peak RSS from `/proc/PID/status` (VmHWM).

use crate::config::{Config, SimMode};
use crate::service::{self, CancellationToken, Clock};
use crate::vehicle::{self, VehicleConfig};
use std::time::Duration;

/// What was measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    /// WIND_COVs whose latency was measured.
    pub samples: usize,
    /// Median latency, us.
    pub latency_p50_us: u64,
    /// 99th percentile latency, us.
    pub latency_p99_us: u64,
    /// CPU of the child `run`, percent of one core.
    pub cpu_percent: Option<f64>,
    /// Peak RSS of the child `run`, MB.
    pub peak_rss_mb: Option<f64>,
    /// Seconds measured.
    pub seconds: f64,
    /// The sim source's mode: `flight` or `two_sources`.
    pub mode: &'static str,
    /// The method the service had in use at the end of the latency part.
    pub method: Option<&'static str>,
}

fn pct(v: &mut [u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn proc_cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the ")" of the command name: utime is 14th, stime 15th overall.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

fn proc_hwm_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let l = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    l.split_whitespace().nth(1)?.parse().ok()
}

/// Run the benchmark for `seconds` each part.
/// `mode` is the sim source's: one air mass (`flight`, the triangle under
/// `auto`) or two sources (`two_sources`, fit1 every frame).
pub async fn run(
    seconds: f64,
    exe: Option<std::path::PathBuf>,
    mode: SimMode,
) -> std::io::Result<BenchReport> {
    let mode_name = match mode {
        SimMode::Flight => "flight",
        SimMode::TwoSources => "two_sources",
    };
    let shutdown = CancellationToken::new();
    let mut vcfg = VehicleConfig::default();
    if mode == SimMode::TwoSources {
        // Flying the whole time, 6 m/s north across the wind toward the east:
        // two sources from the start, fit1 every frame.
        vcfg.legs = vec![vehicle::Leg {
            course_deg: 0.0,
            speed_mps: 6.0,
            seconds: 3600.0,
        }];
    }
    let v = vehicle::spawn("127.0.0.1:0", vcfg.clone(), shutdown.clone()).await?;
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpout:{}", v.addr);
    config.file.link.stream_hz = 50.0;
    config.file.sim.wind_ned = vcfg.wind_ned;
    config.file.sim.mode = mode;
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), None)
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let snap = running.snapshot.clone();
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    let mut lat = snap.borrow().latencies_us.clone();
    // The first second holds the start-up.
    let skip = lat.len().min(5);
    lat.drain(..skip);
    let method = snap.borrow().in_use.map(|m| m.name());
    shutdown.cancel();
    running.join().await;
    drop(v);

    let (mut cpu, mut rss) = (None, None);
    if let Some(exe) = exe {
        let sd = CancellationToken::new();
        let v = vehicle::spawn("127.0.0.1:0", vcfg.clone(), sd.clone()).await?;
        let dir = std::env::temp_dir().join(format!("flowshadow-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let cfg = dir.join("bench.toml");
        std::fs::write(
            &cfg,
            format!("[link]\nconnect = \"udpout:{}\"\nstream_hz = 50.0\n[source]\nkind = \"sim\"\nrate_hz = 100.0\n[sim]\nwind_ned = [0.0, 5.0]\nmode = \"{mode_name}\"\n", v.addr),
        )?;
        let mut child = tokio::process::Command::new(exe)
            .args(["run", "--config"])
            .arg(&cfg)
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()?;
        let pid = child.id().unwrap_or(0);
        // Let it start (calibrating the simulated array), then measure.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let t0 = std::time::Instant::now();
        let c0 = proc_cpu_ticks(pid);
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        let c1 = proc_cpu_ticks(pid);
        let dt = t0.elapsed().as_secs_f64();
        // SAFETY-free: ticks per second on Linux is 100 unless configured otherwise.
        let hz = 100.0;
        if let (Some(a), Some(b)) = (c0, c1) {
            cpu = Some((b - a) as f64 / hz / dt * 100.0);
        }
        rss = proc_hwm_kb(pid).map(|k| k as f64 / 1024.0);
        let _ = child.kill().await;
        sd.cancel();
        let _ = std::fs::remove_dir_all(&dir);
    }
    let samples = lat.len();
    Ok(BenchReport {
        samples,
        latency_p50_us: pct(&mut lat, 0.5),
        latency_p99_us: pct(&mut lat, 0.99),
        cpu_percent: cpu,
        peak_rss_mb: rss,
        seconds,
        mode: mode_name,
        method,
    })
}
