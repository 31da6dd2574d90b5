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

use crate::io::config::{Config, SimMode};
use crate::service::{self, CancellationToken, Clock};
use crate::sim::vehicle::{self, VehicleConfig};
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

/// A `kB` line of `/proc/PID/status` (`VmHWM`, `VmRSS`).
fn proc_status_kb(pid: u32, key: &str) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let l = s
        .lines()
        .find(|l| l.strip_prefix(key).is_some_and(|r| r.starts_with(':')))?;
    l.split_whitespace().nth(1)?.parse().ok()
}

/// `flowshadow run` (this binary, `exe`) as a child, the sim source at
/// 100 Hz in `mode`, against the vehicle at `vehicle`, its config in `dir`.
fn spawn_run(
    exe: &std::path::Path,
    vehicle: std::net::SocketAddr,
    mode: &str,
    dir: &std::path::Path,
) -> std::io::Result<tokio::process::Child> {
    std::fs::create_dir_all(dir)?;
    let cfg = dir.join("bench.toml");
    std::fs::write(
        &cfg,
        format!("[link]\nconnect = \"udpout:{vehicle}\"\nstream_hz = 50.0\n[source]\nkind = \"sim\"\nrate_hz = 100.0\n[sim]\nwind_ned = [0.0, 5.0]\nmode = \"{mode}\"\n"),
    )?;
    tokio::process::Command::new(exe)
        .args(["run", "--config"])
        .arg(&cfg)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
}

/// `after` seconds from now the vehicle stops sending its velocity (a
/// GNSS outage); returns a second after that, the change settled.
async fn lose_velocity(v: &vehicle::VehicleHandle, after: f64) {
    tokio::time::sleep(Duration::from_secs_f64(after)).await;
    v.control.send_modify(|c| c.no_velocity = true);
    tokio::time::sleep(Duration::from_secs(1)).await;
}

/// Run the benchmark for `seconds` each part.
/// `mode` is the sim source's: one air mass (`flight`, the triangle under
/// `auto`) or two sources (`two_sources`, fit1 every frame).
///
/// `blind_after`: the vehicle stops sending its velocity (a GNSS outage)
/// this many seconds into each part, which then measures `seconds` after
/// it: the service's blind fallback (`track2` under two sources).
pub async fn run(
    seconds: f64,
    exe: Option<std::path::PathBuf>,
    mode: SimMode,
    blind_after: Option<f64>,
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
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default())
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let snap = running.snapshot.clone();
    let mut skip = 5;
    if let Some(b) = blind_after {
        // What came before, and the second of the change, is not measured.
        lose_velocity(&v, b).await;
        skip = snap.borrow().latencies_us.len();
    }
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    let mut lat = snap.borrow().latencies_us.clone();
    // The first second holds the start-up.
    let skip = lat.len().min(skip);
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
        let mut child = spawn_run(&exe, v.addr, mode_name, &dir)?;
        let pid = child.id().unwrap_or(0);
        // Let it start (calibrating the simulated array), then measure.
        tokio::time::sleep(Duration::from_secs(2)).await;
        if let Some(b) = blind_after {
            lose_velocity(&v, b).await;
        }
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
        rss = proc_status_kb(pid, "VmHWM").map(|k| k as f64 / 1024.0);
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

/// One reading of `bench --soak`.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct SoakSample {
    /// Seconds since the measurement began.
    pub t_s: f64,
    /// Resident memory of the child `run` (VmRSS), kB.
    pub rss_kb: u64,
    /// CPU of the child since the previous reading, percent of one core.
    pub cpu_percent: f64,
    /// WIND_COVs the vehicle received so far.
    pub wind_covs: u64,
    /// The largest gap between two WIND_COVs so far, s.
    pub max_gap_s: f64,
}

/// What `bench --soak` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SoakReport {
    /// Every reading: at the start, each `every_s`, at the end.
    pub samples: Vec<SoakSample>,
    /// RSS growth from the first reading to the last, MB.
    pub rss_growth_mb: f64,
    /// RSS growth over the second half of the run, MB per hour (the slope,
    /// with the start-up's allocations behind it).
    pub rss_slope_mb_per_h: f64,
    /// The largest WIND_COV gap, s.
    pub max_gap_s: f64,
    /// WIND_COVs per second over the run.
    pub wind_cov_hz: f64,
}

/// `flowshadow bench --soak`: `flowshadow run` (the binary `exe`) as a child
/// with the sim source at 100 Hz, against the simulated vehicle streaming at
/// 50 Hz over loopback UDP, for `seconds`; its RSS, its CPU and the largest
/// gap between the WIND_COVs the vehicle receives, read at the start, every
/// `every_s` and at the end (`on_sample` sees each as it is taken).
pub async fn soak(
    seconds: f64,
    every_s: f64,
    exe: std::path::PathBuf,
    mut on_sample: impl FnMut(&SoakSample),
) -> std::io::Result<SoakReport> {
    let sd = CancellationToken::new();
    let _stop = sd.clone().drop_guard();
    let mut v = vehicle::spawn("127.0.0.1:0", VehicleConfig::default(), sd.clone()).await?;
    let dir = std::env::temp_dir().join(format!("flowshadow-soak-{}", std::process::id()));
    let mut child = spawn_run(&exe, v.addr, "flight", &dir)?;
    let pid = child.id().unwrap_or(0);
    let hz = 100.0; // USER_HZ on Linux
    let gone = || std::io::Error::other("the child `run` ended during the soak");

    // Wait for the first WIND_COV (start-up, the simulated array's
    // calibration), then measure.
    let first = tokio::time::timeout(Duration::from_secs(30), async {
        while let Some((_, raw)) = v.received.recv().await {
            if raw.message_id() == crate::link::codec::ids::WIND_COV {
                return Some(std::time::Instant::now());
            }
        }
        None
    })
    .await
    .ok()
    .flatten()
    .ok_or_else(|| std::io::Error::other("no WIND_COV within 30 s of the start"))?;
    let t0 = std::time::Instant::now();
    let mut last_wc = first;
    let (mut n, mut max_gap) = (1u64, 0.0f64);
    let mut samples = vec![];
    let mut c_prev = proc_cpu_ticks(pid).ok_or_else(gone)?;
    let mut t_prev = t0;
    let mut take = |n: u64, max_gap: f64, samples: &mut Vec<SoakSample>| -> std::io::Result<()> {
        let now = std::time::Instant::now();
        let c = proc_cpu_ticks(pid).ok_or_else(gone)?;
        let dt = (now - t_prev).as_secs_f64().max(1e-3);
        let s = SoakSample {
            t_s: (now - t0).as_secs_f64(),
            rss_kb: proc_status_kb(pid, "VmRSS").ok_or_else(gone)?,
            cpu_percent: (c - c_prev) as f64 / hz / dt * 100.0,
            wind_covs: n,
            max_gap_s: max_gap,
        };
        c_prev = c;
        t_prev = now;
        on_sample(&s);
        samples.push(s);
        Ok(())
    };
    take(n, max_gap, &mut samples)?;
    let end = tokio::time::Instant::now() + Duration::from_secs_f64(seconds);
    let mut tick = tokio::time::interval_at(
        tokio::time::Instant::now() + Duration::from_secs_f64(every_s),
        Duration::from_secs_f64(every_s),
    );
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(end) => break,
            _ = tick.tick() => {
                // The end's own reading follows.
                if end.saturating_duration_since(tokio::time::Instant::now()) > Duration::from_millis(500) {
                    take(n, max_gap, &mut samples)?;
                }
            }
            r = v.received.recv() => {
                let Some((_, raw)) = r else { return Err(std::io::Error::other("the simulated vehicle stopped")) };
                if raw.message_id() == crate::link::codec::ids::WIND_COV {
                    let now = std::time::Instant::now();
                    max_gap = max_gap.max((now - last_wc).as_secs_f64());
                    last_wc = now;
                    n += 1;
                }
            }
            s = child.wait() => {
                return Err(std::io::Error::other(format!("the child `run` exited during the soak: {}", s?)));
            }
        }
    }
    // A gap still open at the end counts too.
    max_gap = max_gap.max(last_wc.elapsed().as_secs_f64());
    take(n, max_gap, &mut samples)?;
    let _ = child.kill().await;
    let _ = std::fs::remove_dir_all(&dir);
    let (a, b) = (samples[0], *samples.last().expect("two readings"));
    let mid = samples
        .iter()
        .find(|s| s.t_s >= b.t_s / 2.0)
        .copied()
        .unwrap_or(a);
    let half_h = (b.t_s - mid.t_s).max(1.0) / 3600.0;
    Ok(SoakReport {
        rss_growth_mb: (b.rss_kb as f64 - a.rss_kb as f64) / 1024.0,
        rss_slope_mb_per_h: (b.rss_kb as f64 - mid.rss_kb as f64) / 1024.0 / half_h,
        max_gap_s: max_gap,
        wind_cov_hz: (b.wind_covs - 1) as f64 / (first.elapsed().as_secs_f64()).max(1e-3),
        samples,
    })
}
