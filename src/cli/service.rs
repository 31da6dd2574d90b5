//! The service and its company: `flowshadow run`, `monitor` and `demo`.

use super::{create, load_config, runtime, signals, CliError, DemoArgs, MonitorArgs, RunArgs};
use crate::io::config::{Config, ConfigError};
use crate::service::core::InUse;
use std::path::Path;

/// `flowshadow run`.
pub fn run_service(a: RunArgs) -> Result<(), CliError> {
    let mut config = load_config(Some(&a.config))?;
    if let Some(c) = a.connect {
        crate::io::config::check_connect(&c).map_err(|m| {
            CliError::Config(ConfigError::Value {
                path: "--connect".into(),
                message: m,
            })
        })?;
        config.file.link.connect = c;
    }
    if let Some(w) = a.sim_wind_ned {
        config.file.sim.wind_ned = w;
    }
    runtime()?.block_on(async {
        let shutdown = signals();
        let clock = crate::service::Clock::start();
        let tap = match &a.record_tlog {
            Some(p) => Some(tlog_tap(p)?),
            None => None,
        };
        let array = match &a.record_array {
            Some(p) => {
                let offset = crate::service::recorder::unix_offset_us(&clock);
                let note = format!(
                    "flowshadow run --record-array, source {:?}",
                    config.file.source.kind
                );
                let r = crate::service::recorder::ArrayRecorder::create(p, &config.geometry, offset, &note)
                    .map_err(|source| CliError::Io {
                    path: p.display().to_string(),
                    source,
                })?;
                Some(Box::new(r) as Box<dyn crate::service::recorder::FrameTap>)
            }
            None => None,
        };
        let record = crate::service::Recorders {
            tlog: tap.clone(),
            array,
        };
        let running = crate::service::spawn(&config, clock, shutdown.clone(), record)?;
        tracing::info!(
            "flowshadow run: link {}, method {}, source {:?}, wind at {} Hz ([output] wind_messages = {})",
            config.file.link.connect,
            config.file.service.method.name(),
            config.file.source.kind,
            config.file.service.wind_cov_hz,
            config.file.output.wind_messages.name()
        );
        let supervised = running.supervise(shutdown.clone()).await;
        if let Some(t) = tap {
            if let Ok(mut f) = t.lock() {
                // An empty frame is the recorder's cue to flush.
                f(0, &[]);
            }
        }
        supervised?;
        Ok(())
    })
}

/// A tap that writes every frame to a tlog, flushing at least every 0.5 s
/// (and on an empty frame).
fn tlog_tap(path: &Path) -> Result<crate::service::link_task::Tap, CliError> {
    let mut w = crate::io::tlog::TlogWriter::new(create(path)?);
    let mut last = std::time::Instant::now();
    let p = path.display().to_string();
    let mut failed = false;
    Ok(std::sync::Arc::new(std::sync::Mutex::new(
        move |t: u64, bytes: &[u8]| {
            let r = if bytes.is_empty() {
                w.flush()
            } else {
                w.write_frame(t, bytes).and_then(|_| {
                    if last.elapsed() >= std::time::Duration::from_millis(500) {
                        last = std::time::Instant::now();
                        w.flush()
                    } else {
                        Ok(())
                    }
                })
            };
            if let Err(e) = r {
                if !failed {
                    tracing::error!("recording {p}: {e}");
                    failed = true;
                }
            }
        },
    )))
}

/// `flowshadow monitor`.
pub fn monitor(a: MonitorArgs) -> Result<(), CliError> {
    runtime()?.block_on(async {
        let shutdown = signals();
        let link = crate::link::MavlinkTransport::connect(&a.connect).await?;
        eprintln!("flowshadow monitor: listening on {}", a.connect);
        crate::service::monitor::run(link, shutdown, |line| println!("{line}")).await?;
        Ok(())
    })
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// `flowshadow demo --refine`: the curve of the live refinement.
fn demo_refine(a: &DemoArgs) -> Result<(), CliError> {
    let config = Config::default_config();
    let vehicle = crate::sim::vehicle::VehicleConfig {
        wind_ned: a.wind_ned,
        ..Default::default()
    };
    let w = nalgebra::Vector2::new(a.wind_ned[0], a.wind_ned[1]);
    println!(
        "flowshadow demo --refine: the demo's flight, {} s, wind {:.1} m/s from {:.0} deg, array seed {}; the calibration refined in flight from a nominal one (ground zero, design axes and gain), max change {} of the response per minute",
        a.seconds,
        w.norm(),
        crate::core::frames::from_deg(&w),
        a.seed,
        config.file.calibration.max_change_per_min
    );
    let out = crate::eval::refine::fly(&config, &vehicle, a.seed, a.seconds as f64);
    println!("wind error (|estimate - truth|, mean over 10 s; direction error median)");
    println!("   span       bench calibration     nominal, refined in flight    nominal as it is");
    for r in out.curve(10.0) {
        println!(
            "{:4.0}-{:3.0} s    {:.2} m/s {:4.1} deg       {:.2} m/s {:4.1} deg              {:.2} m/s",
            r.from_s, r.to_s, r.bench_mps, r.bench_deg, r.refining_mps, r.refining_deg, r.nominal_mps
        );
    }
    let (b, r, n) = out.means_from(60.0);
    if b.is_finite() {
        println!(
            "from 60 s on: bench {b:.2} m/s; refined {r:.2} m/s ({:.2}x the bench); nominal {n:.2} m/s ({:.2}x)",
            r / b,
            n / b
        );
    }
    for (i, (n, r)) in out.matrix_error.iter().enumerate() {
        println!(
            "whisker {}: matrix off the bench's by {:.1} % nominal, {:.1} % refined",
            config.geometry.id(i),
            100.0 * n,
            100.0 * r
        );
    }
    let s = out.stats;
    println!(
        "refinement: {} stretches learnt from, {} paused (whisker out {}, stale {}, no wind yet {}, airflow out of range {}, tilt {}, every whisker gated {}), {} readings left out as gusts, calibration moved {} times",
        s.updates,
        s.paused.iter().sum::<u64>(),
        s.paused[0],
        s.paused[1],
        s.paused[2],
        s.paused[3],
        s.paused[4],
        s.paused[5],
        s.gusts,
        s.applied
    );
    Ok(())
}

/// `flowshadow demo`.
pub fn demo(a: DemoArgs) -> Result<(), CliError> {
    use crate::link::codec::Incoming;
    if a.refine {
        return demo_refine(&a);
    }
    runtime()?.block_on(async {
        let shutdown = signals();
        let vcfg = crate::sim::vehicle::VehicleConfig {
            wind_ned: a.wind_ned,
            ..Default::default()
        };
        let io = |source| CliError::Io {
            path: "127.0.0.1:0".into(),
            source,
        };
        let mut vehicle = crate::sim::vehicle::spawn("127.0.0.1:0", vcfg, shutdown.clone()).await.map_err(io)?;
        let mut config = Config::default_config();
        config.file.link.connect = format!("udpout:{}", vehicle.addr);
        config.file.sim.wind_ned = a.wind_ned;
        config.file.sim.seed = a.seed;
        let clock = crate::service::Clock::start();
        let running = crate::service::spawn(&config, clock, shutdown.clone(), Default::default())?;
        let w = nalgebra::Vector2::new(a.wind_ned[0], a.wind_ned[1]);
        println!(
            "flowshadow demo: simulated vehicle on udp {}, wind {:.1} m/s from {:.0} deg, array seed {}, {} s",
            vehicle.addr,
            w.norm(),
            crate::core::frames::from_deg(&w),
            a.seed,
            a.seconds
        );
        println!("   t  vehicle            true wind          estimated (monitor)         method");
        let (mut dir_err, mut spd_err) = (vec![], vec![]);
        let (mut covs, mut method) = (0u64, f32::NAN);
        let mut latest: Option<nalgebra::Vector2<f64>> = None;
        let mut acc = f32::NAN;
        let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
        tick.tick().await;
        for s in 1..=a.seconds {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tick.tick() => {}
            }
            while let Ok((_, raw)) = vehicle.received.try_recv() {
                match crate::link::codec::decode(&raw) {
                    Incoming::WindCov(c) => {
                        covs += 1;
                        let e = nalgebra::Vector2::new(c.wind_x as f64, c.wind_y as f64);
                        latest = Some(e);
                        acc = c.horiz_accuracy;
                        if s > 8 {
                            let d = crate::core::angle::diff_deg(crate::core::frames::from_deg(&e), crate::core::frames::from_deg(&w));
                            dir_err.push(d.abs());
                            spd_err.push((e.norm() - w.norm()).abs());
                        }
                    }
                    Incoming::NamedValue { name, value } if name == "FS_METHOD" => method = value,
                    _ => {}
                }
            }
            let t = *vehicle.truth.borrow();
            let course = t.v_ned.y.atan2(t.v_ned.x).to_degrees().rem_euclid(360.0);
            let est = match latest {
                Some(e) => format!("{:4.1} m/s from {:3.0} (+-{:.1})", e.norm(), crate::core::frames::from_deg(&e), acc),
                None => "      (none yet)       ".into(),
            };
            let m = InUse::from_code(method).map_or("-", |m| m.name());
            println!(
                "{s:4}  {:3.1} m/s to {:3.0}   {:4.1} m/s from {:3.0}   {est}   {m}",
                t.v_ned.norm(), course, w.norm(), crate::core::frames::from_deg(&w)
            );
        }
        shutdown.cancel();
        let _ = tokio::time::timeout(std::time::Duration::from_secs(1), running.join()).await;
        let n = dir_err.len();
        println!();
        println!(
            "summary: {covs} WIND_COV received ({:.1} Hz); after 8 s, {n} scored: direction error median {:.1} deg, p90 {:.1} deg; speed error median {:.2} m/s, p90 {:.2} m/s",
            covs as f64 / a.seconds.max(1) as f64,
            percentile(&mut dir_err.clone(), 0.5),
            percentile(&mut dir_err, 0.9),
            percentile(&mut spd_err.clone(), 0.5),
            percentile(&mut spd_err, 0.9)
        );
        Ok(())
    })
}
