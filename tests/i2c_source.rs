//! The I2C array source in the running service, over a mocked bus (issue
//! 17): a whisker stuck at one reading or at the rail sits out with one
//! STATUSTEXT and returns when it recovers; a reader thread that panics,
//! and a bus on which every whisker is dead, are reopened with backoff.
//!
//! The bus is the crate's simulated TCA9548A and TLE493Ds, with the
//! simulated array's readings (noise and 12-bit quantisation included)
//! loaded into the sensors at the start of every cycle. Real time, loopback
//! UDP on port 0, the simulated vehicle.

mod fault_support;

use embedded_hal::i2c::{ErrorType, I2c, Operation};
use fault_support::Heard;
use flowshadow::io::config::{Config, SourceKind};
use flowshadow::link::dialect;
use flowshadow::sensor::array::{ArrayReader, ReaderConfig};
use flowshadow::sensor::fake::{FakeBus, Fault};
use flowshadow::sensor::MonotonicClock;
use flowshadow::service::{self, hardware, CancellationToken, Clock};
use flowshadow::sim::vehicle::{self, VehicleConfig, VehicleHandle};
use flowshadow::sim::{ArraySim, Flow, SimParams};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the test does to the bus, from outside.
#[derive(Default)]
struct Faults {
    /// Whisker index whose sensor repeats one reading.
    frozen: Option<usize>,
    /// Whisker index whose Bx sits at the positive rail.
    rail: Option<usize>,
    /// Panic in the transaction after this many more.
    panic_in: Option<u64>,
    /// No sensor answers.
    all_nack: bool,
    /// Whisker indices whose sensor does not answer.
    nack: Vec<usize>,
}

/// The mocked bus: the simulated sensors, fed the simulated array.
struct SimBus {
    bus: FakeBus,
    sim: ArraySim,
    faults: Arc<Mutex<Faults>>,
    frozen_raw: Option<[i16; 3]>,
}

impl SimBus {
    fn new(sim: ArraySim, faults: Arc<Mutex<Faults>>) -> Self {
        Self {
            bus: FakeBus::with_sensors(&[0, 1, 2, 3]),
            sim,
            faults,
            frozen_raw: None,
        }
    }

    /// A new cycle: the array's next reading into the sensors.
    fn load(&mut self) {
        let f = self.sim.step(&[Flow {
            heading_rad: 0.0,
            speed_mps: 5.0,
        }]);
        let faults = self.faults.lock().unwrap();
        for ch in 0..4u8 {
            let i = ch as usize;
            let mut raw = f.samples[i]
                .unwrap_or([0.0; 3])
                .map(|v| (v / 0.13).round().clamp(-2048.0, 2047.0) as i16);
            if faults.frozen == Some(i) {
                raw = *self.frozen_raw.get_or_insert(raw);
            }
            if faults.rail == Some(i) {
                raw[0] = 2047;
            }
            let s = self.bus.sensor_mut(ch).unwrap();
            s.field_raw = raw;
            s.fault = if faults.all_nack || faults.nack.contains(&i) {
                Fault::Nack
            } else {
                Fault::None
            };
        }
        if faults.frozen.is_none() {
            self.frozen_raw = None;
        }
    }
}

impl ErrorType for SimBus {
    type Error = <FakeBus as ErrorType>::Error;
}

impl I2c for SimBus {
    fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), Self::Error> {
        {
            let mut faults = self.faults.lock().unwrap();
            if let Some(n) = faults.panic_in.as_mut() {
                if *n == 0 {
                    faults.panic_in = None;
                    drop(faults);
                    panic!("the mocked bus panics, as a driver bug would");
                }
                *n -= 1;
            }
        }
        // Whisker 1 (channel 0) selected: a new cycle.
        let first = matches!(ops, [Operation::Write(w)] if w.last() == Some(&1));
        if address == flowshadow::sensor::mux::ADDRESS && first {
            self.load();
        }
        self.bus.transaction(address, ops)
    }
}

struct Rig {
    vehicle: VehicleHandle,
    running: service::Running,
    faults: Arc<Mutex<Faults>>,
    opens: Arc<Mutex<u32>>,
    shutdown: CancellationToken,
    texts: Vec<String>,
    statuses: Vec<dialect::MavState>,
}

impl Rig {
    async fn start(seed: u64) -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let mut config = Config::default_config();
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
        let cal = dir.path().join("cal.toml");
        std::fs::write(&cal, toml::to_string(&sim.calibrate(300)).unwrap()).unwrap();
        let shutdown = CancellationToken::new();
        let vehicle = vehicle::spawn("127.0.0.1:0", VehicleConfig::default(), shutdown.clone())
            .await
            .unwrap();
        config.file.link.connect = format!("udpout:{}", vehicle.addr);
        config.file.source.kind = SourceKind::I2c;
        config.file.service.calibration = Some(cal.display().to_string());
        let faults = Arc::new(Mutex::new(Faults::default()));
        let opens = Arc::new(Mutex::new(0u32));
        let (f, o, geometry) = (faults.clone(), opens.clone(), config.geometry.clone());
        let clock = Clock::start();
        let address = config.file.link.connect.clone();
        let running = service::spawn_with_source(
            &config,
            clock,
            shutdown.clone(),
            Default::default(),
            move || {
                let a = address.clone();
                async move { flowshadow::link::Link::open(&a, (0, 0)).await }
            },
            move |s| {
                let open = move || {
                    *o.lock().unwrap() += 1;
                    let sim = ArraySim::new(geometry.clone(), SimParams::default(), seed);
                    let config = ReaderConfig {
                        rate_hz: 50.0,
                        dead_after: 3,
                        retry_dead_us: 500_000,
                        ..ReaderConfig::default()
                    };
                    let clk = MonotonicClock::new(clock.origin());
                    ArrayReader::from_geometry(SimBus::new(sim, f.clone()), &geometry, config, clk)
                };
                hardware::spawn_i2c_with(open, s.frames, s.events, s.shutdown, s.tasks)
                    .map_err(|e| service::ServiceError::Config(e.to_string()))?;
                Ok(None)
            },
        )
        .unwrap();
        // The calibration file is read at start: the directory may go.
        drop(dir);
        Rig {
            vehicle,
            running,
            faults,
            opens,
            shutdown,
            texts: vec![],
            statuses: vec![],
        }
    }

    fn drain(&mut self) {
        let mut heard = Heard::default();
        heard.drain(&mut self.vehicle);
        self.texts.append(&mut heard.texts);
        self.statuses.append(&mut heard.statuses);
    }

    /// Wait up to `limit` for a STATUSTEXT containing `what`: how long it took.
    async fn wait_text(&mut self, what: &str, limit: Duration) -> Option<Duration> {
        let t0 = tokio::time::Instant::now();
        while t0.elapsed() < limit {
            self.drain();
            if self.texts.iter().any(|t| t.contains(what)) {
                return Some(t0.elapsed());
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        None
    }

    fn count(&self, what: &str) -> usize {
        self.texts.iter().filter(|t| t.contains(what)).count()
    }

    fn wind_covs(&self) -> u64 {
        self.running.snapshot.borrow().wind_covs
    }

    /// Stop, the next HEARTBEAT having said MAV_STATE_ACTIVE (the last
    /// one heard may have gone out before the source came back).
    async fn stop_active(mut self) {
        let n = self.statuses.len();
        let t0 = tokio::time::Instant::now();
        while self.statuses.len() == n && t0.elapsed() < Duration::from_secs(3) {
            tokio::time::sleep(Duration::from_millis(20)).await;
            self.drain();
        }
        let last = self.statuses.last();
        assert_eq!(
            last,
            Some(&dialect::MavState::MAV_STATE_ACTIVE),
            "{:?}",
            self.statuses
        );
        self.stop().await;
    }

    async fn stop(self) {
        self.shutdown.cancel();
        self.running.join().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_whisker_stuck_at_one_reading_or_at_the_rail_sits_out_and_returns() {
    let mut rig = Rig::start(11).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let w0 = rig.wind_covs();
    assert!(w0 > 5, "{w0} WIND_COVs in 3 s: {:?}", rig.texts);
    rig.drain();
    assert!(rig.texts.iter().all(|t| !t.contains("stuck")), "{:?}", rig.texts);

    // Whisker 3 repeats one reading: found within 2 s (and a little for the
    // link), one STATUSTEXT naming it; the wind goes on with three.
    rig.faults.lock().unwrap().frozen = Some(2);
    let found = rig
        .wait_text("whisker 3 stuck", Duration::from_secs(4))
        .await
        .unwrap_or_else(|| panic!("not found in 4 s: {:?}", rig.texts));
    eprintln!("stuck whisker found after {:.2} s", found.as_secs_f64());
    assert!(
        found >= Duration::from_millis(1900),
        "{found:?}: sooner than the 2 s window"
    );
    assert!(found <= Duration::from_millis(2500), "{found:?}");
    assert_eq!(rig.running.snapshot.borrow().whiskers_stuck, vec![3]);
    let w1 = rig.wind_covs();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(
        rig.wind_covs() >= w1 + 5,
        "no wind with three whiskers: {:?}",
        rig.texts
    );
    rig.faults.lock().unwrap().frozen = None;
    rig.wait_text("whisker 3 reading again", Duration::from_secs(1))
        .await
        .unwrap_or_else(|| panic!("not back: {:?}", rig.texts));
    assert!(rig.running.snapshot.borrow().whiskers_stuck.is_empty());

    // Whisker 2's Bx at the rail: it sits out at once, said once.
    rig.faults.lock().unwrap().rail = Some(1);
    rig.wait_text("whisker 2: Bx at full scale", Duration::from_millis(500))
        .await
        .unwrap_or_else(|| panic!("rail not said: {:?}", rig.texts));
    tokio::time::sleep(Duration::from_secs(2)).await;
    rig.faults.lock().unwrap().rail = None;
    tokio::time::sleep(Duration::from_secs(1)).await;
    rig.drain();
    assert_eq!(rig.count("stuck"), 1, "{:?}", rig.texts);
    assert_eq!(rig.count("reading again"), 1, "{:?}", rig.texts);
    assert_eq!(rig.count("full scale"), 1, "{:?}", rig.texts);
    rig.stop_active().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_that_panics_or_a_bus_gone_dead_is_reopened() {
    let mut rig = Rig::start(12).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(*rig.opens.lock().unwrap(), 1);
    let w0 = rig.wind_covs();
    assert!(w0 > 3, "{w0}");

    // The reader thread panics: reopened, said once, the service stays up.
    rig.faults.lock().unwrap().panic_in = Some(3);
    rig.wait_text(
        "flowshadow: I2C reader panicked, reopening",
        Duration::from_secs(2),
    )
    .await
    .unwrap_or_else(|| panic!("{:?}", rig.texts));
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(*rig.opens.lock().unwrap(), 2);
    let w1 = rig.wind_covs();
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        rig.wind_covs() >= w1 + 3,
        "no wind after the reopen: {:?}",
        rig.texts
    );
    assert!(rig.running.tasks.iter().all(|t| !t.is_finished()));

    // Every whisker dead: the heartbeat goes CRITICAL, and after 5 s the
    // bus is reopened (with backoff while it stays dead), said once.
    rig.faults.lock().unwrap().all_nack = true;
    rig.wait_text("flowshadow: I2C bus dead, reopening", Duration::from_secs(8))
        .await
        .unwrap_or_else(|| panic!("{:?}", rig.texts));
    assert!(
        rig.statuses.contains(&dialect::MavState::MAV_STATE_CRITICAL),
        "{:?}",
        rig.statuses
    );
    tokio::time::sleep(Duration::from_secs(7)).await;
    let opens = *rig.opens.lock().unwrap();
    assert!(opens >= 4, "{opens} opens");
    rig.faults.lock().unwrap().all_nack = false;
    let t0 = tokio::time::Instant::now();
    let w2 = rig.wind_covs();
    while rig.wind_covs() < w2 + 3 && t0.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    eprintln!(
        "I2C bus back: wind again after {:.2} s; {opens} opens",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        rig.wind_covs() >= w2 + 3,
        "no wind after the bus came back: {:?}",
        rig.texts
    );
    rig.drain();
    assert_eq!(rig.count("I2C bus dead, reopening"), 1, "{:?}", rig.texts);
    assert_eq!(rig.count("reader panicked"), 1, "{:?}", rig.texts);
    // Each whisker said dead once, and back once, over all the reopens.
    for id in 1..=4 {
        assert_eq!(rig.count(&format!("whisker {id} dead")), 1, "{:?}", rig.texts);
        assert_eq!(rig.count(&format!("whisker {id} back")), 1, "{:?}", rig.texts);
    }
    rig.stop_active().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_whiskers_out_wind_goes_on_one_left_no_wind_each_said_once() {
    let mut rig = Rig::start(13).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(rig.wind_covs() > 5, "{:?}", rig.texts);

    // Whiskers 3 and 4 stop answering: each said dead, then "2 left"; the
    // wind goes on with two (the triangle: two whiskers give its airflow).
    rig.faults.lock().unwrap().nack = vec![2, 3];
    rig.wait_text("2 whiskers left", Duration::from_secs(3))
        .await
        .unwrap_or_else(|| panic!("{:?}", rig.texts));
    let w = rig.wind_covs();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let with_two = rig.wind_covs() - w;
    assert!(
        with_two >= 5,
        "{with_two} WIND_COVs in 2 s with two whiskers: {:?}",
        rig.texts
    );

    // Whisker 2 too: one left, no wind.
    rig.faults.lock().unwrap().nack = vec![1, 2, 3];
    rig.wait_text("1 whisker(s) left, no wind", Duration::from_secs(3))
        .await
        .unwrap_or_else(|| panic!("{:?}", rig.texts));
    tokio::time::sleep(Duration::from_secs(1)).await;
    let w = rig.wind_covs();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(rig.wind_covs(), w, "a wind from one whisker: {:?}", rig.texts);

    // All back (a dead whisker is tried every 0.5 s here): said once, winds again.
    rig.faults.lock().unwrap().nack.clear();
    rig.wait_text("4 whiskers in use again", Duration::from_secs(4))
        .await
        .unwrap_or_else(|| panic!("{:?}", rig.texts));
    let w = rig.wind_covs();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(rig.wind_covs() >= w + 5, "{:?}", rig.texts);
    rig.drain();
    for t in [
        "2 whiskers left",
        "no wind",
        "in use again",
        "whisker 3 dead",
        "whisker 2 dead",
    ] {
        assert_eq!(rig.count(t), 1, "{t}: {:?}", rig.texts);
    }
    eprintln!("two whiskers out: {with_two} WIND_COVs in 2 s; {:?}", rig.texts);
    rig.stop_active().await;
}
