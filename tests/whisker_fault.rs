//! A whisker that goes wrong in flight, caught (issue 19, item 5): the
//! service's core over the simulated array on a flying vehicle
//! ([`flowshadow::eval::fault`]), one whisker turned, weakened or drifted
//! mid-flight, and a healthy array in strong gusts.
//!
//! All are `#[ignore]`d until the watch meets its targets:
//! `cargo test --release --test whisker_fault -- --ignored --nocapture`
//! runs the faults (seeds 21 and 22) and two simulated hours of a healthy
//! array, and prints the numbers of docs/reliability.md ("A whisker that
//! goes wrong"); about 40 s in the debug profile (optimised here).

use flowshadow::core::fault::FaultKind;
use flowshadow::eval::fault::{fly, varied_vehicle, FlightSpec, Injection};
use flowshadow::io::config::Config;
use flowshadow::sim::vehicle::VehicleConfig;
use flowshadow::sim::SimParams;

/// The array's seeds: the first is the one docs/reliability.md's table
/// shows.
const SEEDS: [u64; 2] = [21, 22];

/// The default config with the fault watch on.
fn watching() -> Config {
    let mut c = Config::default_config();
    c.file.sensor.fault_watch = true;
    c
}
const FAULT_AT_S: f64 = 90.0;
const SECONDS: f64 = 150.0;

fn spec(seed: u64, fault: Option<(f64, usize, Injection)>) -> FlightSpec {
    FlightSpec {
        seed,
        params: SimParams::default(),
        vehicle: VehicleConfig::default(),
        seconds: SECONDS,
        fault,
    }
}

/// Each kind of fault, in one whisker at 90 s (in the flight's second
/// round of legs), for each of [`SEEDS`]: found within 10 s, the right
/// whisker and kind; the wind after it is left out within twice the
/// healthy flight's error over the same span.
#[test]
#[ignore = "not there yet: a 5 % offset takes 16 s, a turn on seed 22 31 s (docs/reliability.md); \
            cargo test --release --test whisker_fault -- --ignored --nocapture"]
fn each_fault_kind_is_found_within_10_s_and_the_wind_goes_on() {
    let mut failed = vec![];
    for seed in SEEDS {
        failed.extend(faults_of_seed(seed));
    }
    assert!(failed.is_empty(), "{failed:#?}");
}

/// The faults of [`each_fault_kind_is_found_within_10_s_and_the_wind_goes_on`]
/// on one seed: what failed.
fn faults_of_seed(seed: u64) -> Vec<String> {
    let config = watching();
    let healthy = fly(&config, &spec(seed, None));
    let mut failed = vec![];
    if !healthy.found.is_empty() {
        failed.push(format!("seed {seed}, healthy: {:?}", healthy.found));
    }
    let cases = [
        (1, Injection::Turn(15.0), "heading turned"),
        (2, Injection::Gain(0.7), "gain dropped"),
        (0, Injection::Offset(0.05), "offset drifted"),
        (3, Injection::Turn(-15.0), "heading turned"),
    ];
    for (i, inj, kind) in cases {
        let out = fly(&config, &spec(seed, Some((FAULT_AT_S, i, inj))));
        let Some(&(t, f)) = out.found.first() else {
            eprintln!("seed {seed}: {inj:?} of whisker {}: not found", i + 1);
            failed.push(format!("seed {seed}: {inj:?} of whisker {}: not found", i + 1));
            continue;
        };
        let after = healthy.mean_error(t + 1.0, SECONDS);
        let faulty = out.mean_error(t + 1.0, SECONDS);
        let before = out.mean_error(FAULT_AT_S, t);
        let size = match f.kind {
            FaultKind::Turned(d) => format!("{d:.1} deg"),
            FaultKind::Gain(g) => format!("x{g:.2}"),
            FaultKind::Offset(c) => format!("{:.3}", c.norm()),
        };
        eprintln!(
            "seed {seed}: {inj:?} of whisker {}: found after {:.1} s: whisker {}, {} ({size}, chi2 {:.0}); wind error {:.2} m/s until then, {:.2} after it was left out (healthy flight {:.2}); {} found in all",
            i + 1,
            t - FAULT_AT_S,
            f.index + 1,
            f.kind.name(),
            f.chi2,
            before,
            faulty,
            after,
            out.found.len()
        );
        let ok = out.found.len() == 1
            && (f.index, f.kind.name()) == (i, kind)
            && t - FAULT_AT_S <= 10.0
            && faulty <= 2.0 * after;
        if !ok {
            failed.push(format!(
                "seed {seed}: {inj:?} of whisker {}: {:?}",
                i + 1,
                out.found
            ));
        }
    }
    failed
}

/// `flights` healthy flights of 150 s (arrays from seed `seeds`, flights
/// from `seeds + 100`): none names a fault.
fn no_alarm(flights: u64, seeds: u64) {
    let start = std::time::Instant::now();
    let (frames, steps, found) = healthy_in_gusts(flights, seeds, 150.0);
    eprintln!(
        "healthy, gusts x2, seeds from {seeds}: {:.0} s of flight ({steps} judgements), {} faults, in {:.1} s",
        frames as f64 / 100.0,
        found.len(),
        start.elapsed().as_secs_f64()
    );
    assert!(found.is_empty(), "{found:#?}");
}

/// Healthy arrays in twice the gusts, varied flights: what was found.
fn healthy_in_gusts(flights: u64, seeds: u64, seconds: f64) -> (u64, u64, Vec<String>) {
    let config = watching();
    let params = SimParams {
        gust_intensity: 2.0 * SimParams::default().gust_intensity,
        heading_wobble_deg: 1.5 * SimParams::default().heading_wobble_deg,
        ..SimParams::default()
    };
    let (mut steps, mut frames, mut found) = (0, 0, vec![]);
    for k in 0..flights {
        let out = fly(
            &config,
            &FlightSpec {
                seed: seeds + k,
                params,
                vehicle: varied_vehicle(seeds + 100 + k),
                seconds,
                fault: None,
            },
        );
        steps += out.steps;
        frames += out.frames;
        found.extend(
            out.found
                .iter()
                .map(|(t, f)| format!("flight {k} at {t:.1} s: {f:?}")),
        );
    }
    (frames, steps, found)
}

#[test]
#[ignore = "not there yet: 0 false faults in the first hour, 2 offsets in the second (docs/reliability.md); \
            cargo test --test whisker_fault -- --ignored --nocapture"]
fn a_healthy_array_in_gusts_does_not_alarm() {
    no_alarm(4, 100);
}

/// The simulated hour: 24 flights of 150 s.
#[test]
#[ignore = "not there yet: 0 false faults in the first hour, 2 offsets in the second (docs/reliability.md); \
            cargo test --test whisker_fault -- --ignored --nocapture"]
fn a_healthy_array_in_gusts_does_not_alarm_in_an_hour() {
    no_alarm(24, 100);
}

/// Another hour: other arrays, other flights.
#[test]
#[ignore = "not there yet: 0 false faults in the first hour, 2 offsets in the second (docs/reliability.md); \
            cargo test --test whisker_fault -- --ignored --nocapture"]
fn a_healthy_array_in_gusts_does_not_alarm_in_another_hour() {
    no_alarm(24, 1000);
}
