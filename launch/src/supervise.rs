//! The supervisor loop: starts every stage, forwards their log lines, restarts the ones that
//! die, shows progress from the mission status topic, and ends when the planner has written
//! the mission result, when a stage gives up, or on Ctrl-C.
//!
//! It sleeps on one channel that carries every event (a log line, a stage's output closing —
//! which is how a death shows —, a status message, Ctrl-C), with a timeout only when a restart
//! is due.

use crate::policy::{Decision, Exit, decide};
use crate::process::{Output, ProcessSettings, resolve, spawn, stop_all};
use crate::{LaunchError, check_shared_memory, free_bytes};
use indicatif::{ProgressBar, ProgressStyle};
use messages::{MissionState, MissionStatus};
use mission::MissionFile;
use mission::result::MissionResult;
use planner::setup::vehicle_setup;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::{Duration, Instant};
use transport::{Link, clean_dead_nodes, live_nodes};

/// How a supervised mission ended.
#[derive(Debug)]
pub enum Outcome {
    /// The planner ended the mission and wrote its result.
    Finished(Box<MissionResult>),
    /// Ctrl-C (or SIGTERM) stopped it first.
    Interrupted,
    /// A stage used up its restarts or could not be restarted.
    Failed(String),
}

impl Outcome {
    /// The process exit code: 0 found, 1 ended without finding, 3 interrupted, 4 failed.
    pub fn exit_code(&self) -> i32 {
        match self {
            Outcome::Finished(r) if r.found => 0,
            Outcome::Finished(_) => 1,
            Outcome::Interrupted => 3,
            Outcome::Failed(_) => 4,
        }
    }
}

/// Options of a supervised run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Show a progress bar (when standard error is a terminal).
    pub progress: bool,
    /// How long stages get to stop after SIGTERM before SIGKILL.
    pub grace: Duration,
}

enum Event {
    Line(String),
    Closed,
    Status(MissionStatus),
    Stop,
}

/// A mission file checked and set up, ready to run.
pub struct Prepared {
    /// The mission file (absolute path).
    pub path: PathBuf,
    /// Its contents.
    pub mission: MissionFile,
    /// Cells of the grid.
    pub cells: usize,
}

/// Checks everything that can be checked before a stage starts: the file, the set-up the
/// planner will fly, shared memory, the stage programs, and that no launch flies this vehicle.
/// Also removes what dead nodes left in shared memory. An unfinished mission's journal is
/// resumed; a finished mission is flown anew (its result kept as `result.prev.json`).
pub fn prepare(path: &Path) -> Result<Prepared, LaunchError> {
    let path = std::path::absolute(path).unwrap_or_else(|_| path.to_owned());
    let mission = MissionFile::load(&path)?;
    let setup = vehicle_setup(&mission).map_err(|source| LaunchError::Setup {
        path: path.clone(),
        source,
    })?;
    let free = free_bytes(Path::new("/dev/shm")).map_err(LaunchError::NoSharedMemory)?;
    check_shared_memory(mission.frame_bytes(), free)?;
    for name in mission.stage_names() {
        resolve(name, &mission.stages[name].command)?;
    }
    let cleaned = clean_dead_nodes()?;
    if cleaned > 0 {
        eprintln!(
            "[launch] removed what {cleaned} dead node(s) of earlier runs left in shared memory"
        );
    }
    let alive = live_nodes(&mission.vehicle)?;
    if !alive.is_empty() {
        return Err(LaunchError::VehicleBusy {
            vehicle: mission.vehicle.clone(),
            nodes: alive.join(", "),
        });
    }
    let result = mission.output.result();
    if result.exists() {
        // A finished mission: fly a new one, keeping the last result beside it.
        let kept = result.with_extension("prev.json");
        std::fs::rename(&result, &kept).map_err(|e| LaunchError::Output {
            path: result.clone(),
            reason: e.to_string(),
        })?;
        let journal = mission.output.journal();
        if journal.exists() {
            std::fs::remove_file(&journal).map_err(|e| LaunchError::Output {
                path: journal.clone(),
                reason: e.to_string(),
            })?;
        }
        // The ended mission's alerts are no one's to answer any more.
        let alerts = mission.output.alerts();
        if alerts.exists() {
            std::fs::remove_dir_all(&alerts).map_err(|e| LaunchError::Output {
                path: alerts.clone(),
                reason: e.to_string(),
            })?;
        }
        eprintln!(
            "[launch] the mission in {} had ended: flying it anew (last result kept as {})",
            mission.output.dir.display(),
            kept.display()
        );
    } else if mission.output.journal().exists() {
        eprintln!(
            "[launch] resuming the unfinished mission journalled in {}",
            mission.output.journal().display()
        );
    }
    Ok(Prepared {
        path,
        cells: setup.spec.grid.len(),
        mission,
    })
}

fn watch_status(
    vehicle: String,
    events: Sender<Event>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let inbox = match Link::open(&vehicle, "launch").and_then(|link| {
            let inbox = link.inbox::<MissionStatus>()?;
            Ok((link, inbox))
        }) {
            Ok(v) => v,
            Err(e) => {
                let _ = events.send(Event::Line(format!("[launch] no progress display: {e}")));
                return;
            }
        };
        while !done.load(Ordering::SeqCst) {
            if inbox.1.wait(Duration::from_millis(200)).is_err() {
                break;
            }
            match inbox.1.drain() {
                Ok(list) => {
                    if let Some(s) = list.last() {
                        if events.send(Event::Status(*s)).is_err() {
                            break;
                        }
                    }
                }
                Err(_) => break,
            }
        }
    })
}

struct Stage {
    program: PathBuf,
    args: Vec<String>,
    settings: ProcessSettings,
    child: Option<Child>,
    restarts: u32,
    started: Instant,
}

/// Runs a prepared mission to its end.
pub fn run(prepared: Prepared, options: &Options) -> Result<Outcome, LaunchError> {
    let Prepared {
        path,
        mission,
        cells,
    } = prepared;
    let (tx, rx) = channel::<Event>();
    let stop_tx = tx.clone();
    ctrlc::set_handler(move || {
        let _ = stop_tx.send(Event::Stop);
    })
    .map_err(|e| LaunchError::Signal(e.to_string()))?;
    let (log_tx, log_rx) = channel::<Output>();
    forward_logs(log_rx, tx.clone());
    let done = Arc::new(AtomicBool::new(false));
    let watcher = watch_status(mission.vehicle.clone(), tx.clone(), done.clone());

    let bar = if options.progress {
        ProgressBar::new(1000)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} searched {percent:>3}% · {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );

    // RUST_LOG where launch runs overrides the mission's level for every stage.
    let log_filter = std::env::var("RUST_LOG").unwrap_or_else(|_| mission.log.name().to_owned());
    let mut stages: BTreeMap<String, Stage> = BTreeMap::new();
    for name in mission.stage_names() {
        let cfg = &mission.stages[name];
        let mut args = vec!["--mission".to_owned(), path.display().to_string()];
        args.extend(cfg.args.iter().cloned());
        let program = resolve(name, &cfg.command)?;
        let settings = ProcessSettings {
            nice: cfg.nice,
            scheduling: cfg.scheduling,
            log_filter: log_filter.clone(),
        };
        let child = spawn(name, &program, &args, &settings, &log_tx)?;
        say(
            &bar,
            format!("[launch] started {name} (pid {})", child.id()),
        );
        stages.insert(
            name.to_owned(),
            Stage {
                program,
                args,
                settings,
                child: Some(child),
                restarts: 0,
                started: Instant::now(),
            },
        );
    }
    let mut due: Vec<(Instant, String)> = Vec::new();
    let outcome = supervise(&mission, &mut stages, &mut due, &rx, &log_tx, &bar, cells);
    done.store(true, Ordering::SeqCst);
    bar.finish_and_clear();
    let mut children: Vec<(String, Child)> = stages
        .into_iter()
        .filter_map(|(n, s)| s.child.map(|c| (n, c)))
        .collect();
    stop_all(&mut children, options.grace);
    // The watcher's node goes with it (it wakes at least every 200 ms to see `done`).
    let _ = watcher.join();
    clean_dead_nodes()?;
    Ok(outcome)
}

/// Prints a log line above the progress bar, or plainly when there is no bar.
fn say(bar: &ProgressBar, line: impl AsRef<str>) {
    if bar.is_hidden() {
        eprintln!("{}", line.as_ref());
    } else {
        bar.println(line);
    }
}

fn forward_logs(lines: Receiver<Output>, events: Sender<Event>) {
    std::thread::spawn(move || {
        for out in lines {
            let ev = match out {
                Output::Line(l) => Event::Line(l),
                Output::Closed(_) => Event::Closed,
            };
            if events.send(ev).is_err() {
                break;
            }
        }
    });
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    mission: &MissionFile,
    stages: &mut BTreeMap<String, Stage>,
    due: &mut Vec<(Instant, String)>,
    rx: &Receiver<Event>,
    log_tx: &Sender<Output>,
    bar: &ProgressBar,
    cells: usize,
) -> Outcome {
    loop {
        let now = Instant::now();
        due.sort();
        while let Some((at, name)) = due.first().cloned() {
            if at > now {
                break;
            }
            due.remove(0);
            let Some(stage) = stages.get_mut(&name) else {
                continue;
            };
            match spawn(&name, &stage.program, &stage.args, &stage.settings, log_tx) {
                Ok(child) => {
                    say(
                        bar,
                        format!(
                            "[launch] restarted {name} (pid {}, restart {} of {})",
                            child.id(),
                            stage.restarts,
                            mission.stages[&name].max_restarts
                        ),
                    );
                    stage.child = Some(child);
                    stage.started = Instant::now();
                }
                Err(e) => return Outcome::Failed(e.to_string()),
            }
        }
        let timeout = due
            .iter()
            .map(|(at, _)| at.saturating_duration_since(now))
            .min()
            .unwrap_or(Duration::from_millis(500));
        let event = match rx.recv_timeout(timeout) {
            Ok(e) => Some(e),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Outcome::Failed("launch's event channel closed".into());
            }
        };
        match event {
            Some(Event::Line(l)) => say(bar, l),
            Some(Event::Stop) => {
                say(bar, "[launch] stopping every stage (Ctrl-C)");
                return Outcome::Interrupted;
            }
            Some(Event::Status(s)) => {
                bar.set_position((s.searched * 1000.0).round().clamp(0.0, 1000.0) as u64);
                let state = MissionState::from_raw(s.state).map_or("?", MissionState::name);
                bar.set_message(format!(
                    "{} looks of {cells} cells · t {:.0} s · {:.1} kJ · {} false alarms · {state}",
                    s.looks,
                    s.time_s,
                    s.energy_j / 1e3,
                    s.false_alarms
                ));
            }
            Some(Event::Closed) | None => {}
        }
        // A closed output (or a quiet spell) is when a stage may have died: reap what exited.
        let names: Vec<String> = stages.keys().cloned().collect();
        for name in names {
            let Some(stage) = stages.get_mut(&name) else {
                continue;
            };
            let Some(child) = stage.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            stage.child = None;
            let exit = Exit::from_status(status);
            if name == "planner" && exit == Exit::Success {
                let result_path = mission.output.result();
                match MissionResult::load(&result_path) {
                    Ok(r) => return Outcome::Finished(Box::new(r)),
                    Err(e) => say(
                        bar,
                        format!("[launch] planner exited without a mission result ({e})"),
                    ),
                }
            }
            let cfg = &mission.stages[&name];
            match decide(cfg, exit, stage.restarts) {
                Decision::Restart(delay) => {
                    stage.restarts += 1;
                    say(
                        bar,
                        format!(
                            "[launch] {name} {exit} after {:.1} s; restarting in {} ms",
                            stage.started.elapsed().as_secs_f64(),
                            delay.as_millis()
                        ),
                    );
                    due.push((Instant::now() + delay, name.clone()));
                }
                Decision::LeaveStopped => {
                    say(
                        bar,
                        format!("[launch] {name} {exit}; its policy leaves it stopped"),
                    );
                    if name == "planner" {
                        return Outcome::Failed(format!("the planner {exit} and is not restarted"));
                    }
                }
                Decision::GiveUp => {
                    return Outcome::Failed(format!(
                        "{name} {exit} and has used its {} restarts",
                        cfg.max_restarts
                    ));
                }
            }
        }
    }
}
