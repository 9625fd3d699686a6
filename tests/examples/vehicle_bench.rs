//! Benchmark of the vehicle's processes (figures for the README, not a test):
//!
//! - restart: each stage SIGKILLed twice per mission over five seeds (as the fault tests do);
//!   the time from each SIGKILL to the next look applied, median and worst;
//! - idle CPU: a camera stage waiting for waypoints and a detector stage waiting for frames,
//!   CPU time over a quiet spell.
//!
//! `cargo build --release --workspace --bins && cargo run --release -p vehicle-tests --example vehicle_bench`

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vehicle_tests::*;

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(") ")?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

fn idle_cpu(stage: &str, program: &str) {
    let m = write_mission(&format!("idle{stage}"), 1);
    let mut child = Command::new(binary(program))
        .arg("--mission")
        .arg(&m.path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start stage");
    std::thread::sleep(Duration::from_secs(3));
    let pid = child.id();
    let (t0, c0) = (Instant::now(), cpu_ticks(pid).unwrap_or(0));
    std::thread::sleep(Duration::from_secs(10));
    let (dt, c1) = (t0.elapsed(), cpu_ticks(pid).unwrap_or(0));
    let _ = testkit::signal(pid, testkit::Signal::SIGTERM);
    let _ = child.wait();
    let ticks_per_s = 100.0;
    let cpu_s = (c1 - c0) as f64 / ticks_per_s;
    println!(
        "idle {stage:<8} {:.3} s of CPU in {:.1} s waiting = {:.2} % of one core",
        cpu_s,
        dt.as_secs_f64(),
        100.0 * cpu_s / dt.as_secs_f64()
    );
}

fn main() {
    let mut all = Vec::new();
    for (stage, program) in [
        ("camera", "camera-stage"),
        ("detector", "detector-stage"),
        ("planner", "planner-stage"),
    ] {
        let mut lat = Vec::new();
        for seed in [11u64, 12, 13, 14, 15] {
            let m = write_mission(&format!("bench{stage}"), seed);
            let reference = fly_in_process(&m.file, 2_000);
            let strikes = strike_points(seed ^ stage.len() as u64, reference.looks, 2);
            let flight = fly_with_kills(m, program, &strikes);
            let r = result(&flight.mission);
            assert_eq!(r.visited, reference.visited, "the mission changed");
            lat.extend(flight.restart_latencies);
        }
        lat.sort();
        if let (Some(med), Some(worst)) = (lat.get(lat.len() / 2), lat.last()) {
            println!(
                "restart {stage:<8} {} kills: SIGKILL → mission moving again median {:.0} ms, worst {:.0} ms",
                lat.len(),
                med.as_secs_f64() * 1e3,
                worst.as_secs_f64() * 1e3
            );
        }
        all.extend(lat);
    }
    all.sort();
    if let (Some(med), Some(worst)) = (all.get(all.len() / 2), all.last()) {
        println!(
            "restart all      {} kills: median {:.0} ms, worst {:.0} ms",
            all.len(),
            med.as_secs_f64() * 1e3,
            worst.as_secs_f64() * 1e3
        );
    }
    idle_cpu("camera", "camera-stage");
    idle_cpu("detector", "detector-stage");
}
