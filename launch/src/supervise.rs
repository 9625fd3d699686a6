//! The supervisor loop: starts every stage, forwards their log lines, restarts the ones that
//! die or hang (no heartbeat for the stage's `hang_timeout_ms`), shows progress from the
//! mission status topic, and ends when the planner has written the mission result, when a
//! required stage cannot be kept running, or on Ctrl-C. A stage that is not required
//! (telemetry) and cannot be kept running is reported and left down.
//!
//! It sleeps on one channel that carries every event (a log line, a stage's output closing —
//! which is how a death shows —, a status message, Ctrl-C), with a timeout only when a restart
//! is due.

use crate::lock::{MissionLock, lock_mission};
use crate::policy::{Decision, Exit, RestartBudget};
use crate::process::{Output, ProcessSettings, resolve, signal_group, spawn, stop_all};
use crate::{LaunchError, check_shared_memory, free_bytes};
use indicatif::{ProgressBar, ProgressStyle};
use messages::{Heartbeat, MissionState, MissionStatus};
use mission::result::MissionResult;
use mission::{MissionFile, START_ALLOWANCE};
use planner::setup::vehicle_setup;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{Link, clean_dead_nodes, live_nodes};

/// How a supervised mission ended.
#[derive(Debug)]
pub enum Outcome {
    /// The planner ended the mission and wrote its result.
    Finished(Box<MissionResult>),
    /// Ctrl-C (or SIGTERM) stopped it first.
    Interrupted,
    /// A required stage used up its restarts or could not be restarted.
    Failed(String),
    /// A required stage stopped on a configuration error that no restart can clear.
    Refused(String),
}

impl Outcome {
    /// The process exit code: 0 found, 1 ended without finding, 2 a stage's configuration
    /// error, 3 interrupted, 4 failed.
    pub fn exit_code(&self) -> i32 {
        match self {
            Outcome::Finished(r) if r.found => 0,
            Outcome::Finished(_) => 1,
            Outcome::Refused(_) => 2,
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
    /// The vehicle's and the output folder's locks, held until the mission has stopped.
    pub lock: MissionLock,
}

/// Free bytes the output folder must have at set-up: the journal, the result and the alert
/// store's bounded photos of a long mission, with room to spare.
pub const MIN_OUTPUT_FREE_BYTES: u64 = 64 << 20;

/// Checks everything that can be checked before a stage starts: the file, the set-up the
/// planner will fly, shared memory, the stage programs, the camera's image folders, that no
/// other launch flies this vehicle or writes this output folder (their locks are taken), the
/// output folder's free space, the journal, the telemetry stage's listen ports and the
/// autopilot's address. Also removes what killed stages left of the vehicle in iceoryx2's files
/// ([`clean_vehicle`]). An unfinished mission's journal is resumed;
/// a finished mission is flown anew (its result kept as `result.prev.json`).
pub fn prepare(path: &Path) -> Result<Prepared, LaunchError> {
    let path = std::path::absolute(path).unwrap_or_else(|_| path.to_owned());
    let mission = MissionFile::load(&path)?;
    // First of all: no other launch may fly this vehicle or write this output folder while
    // this one checks, cleans and repairs.
    let holder = format!(
        "launch pid {}, mission {}",
        std::process::id(),
        path.display()
    );
    let lock = lock_mission(&mission.vehicle, &mission.output.dir, &holder)?;
    let setup = vehicle_setup(&mission).map_err(|source| LaunchError::Setup {
        path: path.clone(),
        source,
    })?;
    let free = free_bytes(Path::new("/dev/shm")).map_err(LaunchError::NoSharedMemory)?;
    check_shared_memory(mission.frame_bytes(), free)?;
    for name in mission.stage_names() {
        resolve(name, &mission.stages[name].command)?;
    }
    camera::check_frames(&mission)?;
    if mission.stages.contains_key("telemetry") {
        if let Some(t) = &mission.telemetry {
            check_listen_ports(&t.listen)?;
        }
    }
    if let Some(a) = &mission.autopilot {
        check_autopilot_link(&a.url)?;
    }
    check_output_space(&mission.output.dir)?;
    let alive = live_nodes(&mission.vehicle)?;
    if !alive.is_empty() {
        return Err(LaunchError::VehicleBusy {
            vehicle: mission.vehicle.clone(),
            nodes: alive.join(", "),
        });
    }
    clean_vehicle(&mission.vehicle)?;
    if mission.output.result().exists() {
        set_aside_ended_mission(&mission)?;
    } else if mission.output.journal().exists() {
        let records = planner::journal::check(&mission.output.journal(), &setup.fingerprint)?;
        eprintln!(
            "[launch] resuming the unfinished mission journalled in {} ({records} records)",
            mission.output.journal().display()
        );
    }
    Ok(Prepared {
        path,
        cells: setup.spec.grid.len(),
        mission,
        lock,
    })
}

/// Removes what killed processes left of vehicle `vehicle` in iceoryx2's files: half-made
/// services ([`transport::repair`], which logs each), then dead nodes (a dead node whose
/// clean-up failed on such a service is cleaned once the service is gone). A dead node that
/// still cannot be removed is named with iceoryx2's reason.
pub fn clean_vehicle(vehicle: &str) -> Result<(), LaunchError> {
    let dead = clean_dead_nodes()?;
    transport::repair::repair_vehicle(vehicle)?;
    let after = clean_dead_nodes()?;
    let cleaned = dead.cleaned + after.cleaned;
    if cleaned > 0 {
        tracing::info!("removed what {cleaned} dead node(s) of earlier runs left in shared memory");
    }
    for (node, why) in &after.stuck {
        tracing::warn!("dead iceoryx2 node {node} cannot be removed: {why}");
    }
    Ok(())
}

/// A finished mission is flown anew: its result is kept as `result.prev.json`, its journal
/// and its unanswered alerts (no one's to answer any more) are removed.
fn set_aside_ended_mission(mission: &MissionFile) -> Result<(), LaunchError> {
    let output = |path: &Path| {
        let path = path.to_owned();
        move |e: std::io::Error| LaunchError::Output {
            path,
            reason: e.to_string(),
        }
    };
    let result = mission.output.result();
    let kept = result.with_extension("prev.json");
    std::fs::rename(&result, &kept).map_err(output(&result))?;
    let journal = mission.output.journal();
    if journal.exists() {
        std::fs::remove_file(&journal).map_err(output(&journal))?;
    }
    for dir in [mission.output.alerts(), mission.output.fleet()] {
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(output(&dir))?;
        }
    }
    eprintln!(
        "[launch] the mission in {} had ended: flying it anew (last result kept as {})",
        mission.output.dir.display(),
        kept.display()
    );
    Ok(())
}

/// Refuses an output folder with less than [`MIN_OUTPUT_FREE_BYTES`] free.
fn check_output_space(dir: &Path) -> Result<(), LaunchError> {
    let free = free_bytes(dir).map_err(|e| LaunchError::Output {
        path: dir.to_owned(),
        reason: format!("cannot read its free space: {e}"),
    })?;
    if free < MIN_OUTPUT_FREE_BYTES {
        return Err(LaunchError::OutputFull {
            dir: dir.to_owned(),
            free,
            need: MIN_OUTPUT_FREE_BYTES,
        });
    }
    Ok(())
}

/// Refuses a telemetry listen endpoint (`tcp/HOST:PORT`, `tls/HOST:PORT`) whose address
/// cannot be bound now (another program holds the port, or the address is not this host's).
pub fn check_listen_ports(listen: &[String]) -> Result<(), LaunchError> {
    for endpoint in listen {
        let addr = endpoint
            .split_once('/')
            .map_or(endpoint.as_str(), |(_, a)| a);
        std::net::TcpListener::bind(addr).map_err(|source| LaunchError::Port {
            endpoint: endpoint.clone(),
            source,
        })?;
    }
    Ok(())
}

/// Refuses an autopilot address that cannot be opened now: a `udpin:` or `tcpin:` port
/// another program holds, a `serial:` device that does not exist. (An outgoing address is
/// only known to work once the autopilot answers: the stage reports its link.)
pub fn check_autopilot_link(url: &str) -> Result<(), LaunchError> {
    let refuse = |reason: String| LaunchError::AutopilotLink {
        url: url.to_owned(),
        reason,
    };
    if let Some(addr) = url.strip_prefix("udpin:") {
        std::net::UdpSocket::bind(addr).map_err(|e| refuse(e.to_string()))?;
    } else if let Some(addr) = url.strip_prefix("tcpin:") {
        std::net::TcpListener::bind(addr).map_err(|e| refuse(e.to_string()))?;
    } else if let Some(rest) = url.strip_prefix("serial:") {
        let device = rest.rsplit_once(':').map_or(rest, |(d, _)| d);
        if !Path::new(device).exists() {
            return Err(refuse(format!("{device} does not exist")));
        }
    }
    Ok(())
}

/// When each stage's process last sent its heartbeat, by process id; `None` until the
/// watcher has opened its heartbeat port (without it no stage is taken for hung).
type Beats = Arc<Mutex<Option<HashMap<u32, Instant>>>>;

/// Follows the vehicle's status topic (progress) and its stages' heartbeats until `done`.
fn watch_status(
    vehicle: String,
    events: Sender<Event>,
    beats: Beats,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let ports = Link::open(&vehicle, "launch").and_then(|link| {
            let status = link.inbox::<MissionStatus>()?;
            let heartbeats = link.inbox_unwoken::<Heartbeat>()?;
            Ok((link, status, heartbeats))
        });
        let (_link, status, heartbeats) = match ports {
            Ok(v) => {
                if let Ok(mut map) = beats.lock() {
                    *map = Some(HashMap::new());
                }
                v
            }
            Err(e) => {
                let _ = events.send(Event::Line(format!(
                    "[launch] no progress display and no hang watch: {e}"
                )));
                return;
            }
        };
        while !done.load(Ordering::SeqCst) {
            if status.wait(Duration::from_millis(200)).is_err() {
                break;
            }
            let (Ok(list), Ok(beat_list)) = (status.drain(), heartbeats.drain()) else {
                break;
            };
            if let Ok(mut guard) = beats.lock() {
                let now = Instant::now();
                if let Some(map) = guard.as_mut() {
                    for b in beat_list {
                        map.insert(b.pid, now);
                    }
                }
            }
            if let Some(s) = list.last() {
                if events.send(Event::Status(*s)).is_err() {
                    break;
                }
            }
        }
    })
}

/// One stage as the supervisor keeps it.
struct Stage {
    program: PathBuf,
    args: Vec<String>,
    settings: ProcessSettings,
    child: Option<Child>,
    budget: RestartBudget,
    started: Instant,
    required: bool,
    hang_timeout: Option<Duration>,
    killed_as_hung: bool,
}

impl Stage {
    /// The running process's last sign of life: its last heartbeat, or its start before its
    /// first; and whether it has beaten yet.
    fn last_heard(&self, child: &Child, beats: &HashMap<u32, Instant>) -> (Instant, bool) {
        beats
            .get(&child.id())
            .map_or((self.started, false), |&at| (at, true))
    }

    /// When the running process counts as hung: a hang timeout after its last heartbeat,
    /// or [`START_ALLOWANCE`] of them after its start before its first.
    fn hung_at(&self, child: &Child, beats: &HashMap<u32, Instant>) -> Option<Instant> {
        let timeout = self.hang_timeout?;
        Some(match self.last_heard(child, beats) {
            (at, true) => at + timeout,
            (started, false) => started + timeout * START_ALLOWANCE,
        })
    }
}

/// What the supervisor loop works with besides the stages.
struct Supervision<'a> {
    mission: &'a MissionFile,
    rx: &'a Receiver<Event>,
    log_tx: &'a Sender<Output>,
    bar: &'a ProgressBar,
    beats: &'a Beats,
    cells: usize,
}

/// Runs a prepared mission to its end.
pub fn run(prepared: Prepared, options: &Options) -> Result<Outcome, LaunchError> {
    let Prepared {
        path,
        mission,
        cells,
        lock,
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
    let beats = Beats::default();
    let watcher = watch_status(
        mission.vehicle.clone(),
        tx.clone(),
        beats.clone(),
        done.clone(),
    );

    let bar = if options.progress {
        ProgressBar::new(1000)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} searched {percent:>3}% · {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let context = Supervision {
        mission: &mission,
        rx: &rx,
        log_tx: &log_tx,
        bar: &bar,
        beats: &beats,
        cells,
    };
    let mut stages = start_stages(&context, &path)?;
    let outcome = supervise(&context, &mut stages);
    done.store(true, Ordering::SeqCst);
    bar.finish_and_clear();
    let mut children: Vec<(String, Child)> = stages
        .into_iter()
        .filter_map(|(n, s)| s.child.map(|c| (n, c)))
        .collect();
    stop_all(&mut children, options.grace);
    print_last_lines(&rx);
    // The watcher's node goes with it (it wakes at least every 200 ms to see `done`).
    let _ = watcher.join();
    clean_vehicle(&mission.vehicle)?;
    drop(lock);
    Ok(outcome)
}

/// Starts every stage of the mission, in start order.
fn start_stages(ctx: &Supervision, path: &Path) -> Result<BTreeMap<String, Stage>, LaunchError> {
    // RUST_LOG where launch runs overrides the mission's level for every stage.
    let log_filter =
        std::env::var("RUST_LOG").unwrap_or_else(|_| ctx.mission.log.name().to_owned());
    let mut stages = BTreeMap::new();
    for name in ctx.mission.stage_names() {
        let cfg = &ctx.mission.stages[name];
        let mut args = vec!["--mission".to_owned(), path.display().to_string()];
        args.extend(cfg.args.iter().cloned());
        let program = resolve(name, &cfg.command)?;
        let settings = ProcessSettings {
            nice: cfg.nice,
            scheduling: cfg.scheduling,
            log_filter: log_filter.clone(),
        };
        let child = spawn(name, &program, &args, &settings, ctx.log_tx)?;
        say(
            ctx.bar,
            format!("[launch] started {name} (pid {})", child.id()),
        );
        stages.insert(
            name.to_owned(),
            Stage {
                program,
                args,
                settings,
                child: Some(child),
                budget: RestartBudget::default(),
                started: Instant::now(),
                required: cfg.is_required(name),
                hang_timeout: (cfg.hang_timeout_ms > 0)
                    .then(|| Duration::from_millis(cfg.hang_timeout_ms)),
                killed_as_hung: false,
            },
        );
    }
    Ok(stages)
}

/// Prints what the stages said while they stopped (their run summaries), waiting until their
/// output has been quiet for 100 ms, at most a second.
fn print_last_lines(rx: &Receiver<Event>) {
    let until = Instant::now() + Duration::from_secs(1);
    while let Ok(event) = rx.recv_timeout(Duration::from_millis(100)) {
        if let Event::Line(l) = event {
            eprintln!("{l}");
        }
        if Instant::now() > until {
            break;
        }
    }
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

/// The supervisor's loop: restarts that are due, one event, hung stages, exited stages.
fn supervise(ctx: &Supervision, stages: &mut BTreeMap<String, Stage>) -> Outcome {
    let mut due: Vec<(Instant, String)> = Vec::new();
    loop {
        if let Err(why) = start_due(ctx, stages, &mut due) {
            return Outcome::Failed(why);
        }
        let now = Instant::now();
        let timeout = due
            .iter()
            .map(|(at, _)| at.saturating_duration_since(now))
            .min()
            .unwrap_or(Duration::from_millis(500));
        match ctx.rx.recv_timeout(timeout) {
            Ok(Event::Line(l)) => say(ctx.bar, l),
            Ok(Event::Stop) => {
                say(ctx.bar, "[launch] stopping every stage (Ctrl-C)");
                return Outcome::Interrupted;
            }
            Ok(Event::Status(s)) => show_status(ctx, &s),
            Ok(Event::Closed) | Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Outcome::Failed("launch's event channel closed".into());
            }
        }
        kill_hung(ctx, stages);
        // A closed output (or a quiet spell) is when a stage may have died: reap what exited.
        if let Some(outcome) = reap(ctx, stages, &mut due) {
            return outcome;
        }
    }
}

/// Starts again the stages whose restart is due; an error says which could not be started.
fn start_due(
    ctx: &Supervision,
    stages: &mut BTreeMap<String, Stage>,
    due: &mut Vec<(Instant, String)>,
) -> Result<(), String> {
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
        // What the stage's death may have left half-made would keep its successor from
        // opening its services.
        clean_vehicle(&ctx.mission.vehicle).map_err(|e| format!("{e:#}"))?;
        let child = spawn(
            &name,
            &stage.program,
            &stage.args,
            &stage.settings,
            ctx.log_tx,
        )
        .map_err(|e| e.to_string())?;
        let cfg = &ctx.mission.stages[&name];
        say(
            ctx.bar,
            format!(
                "[launch] restarted {name} (pid {}, restart {} of {} within {} s)",
                child.id(),
                stage.budget.in_window(),
                cfg.max_restarts,
                cfg.restart_window_s
            ),
        );
        stage.child = Some(child);
        stage.started = Instant::now();
        stage.killed_as_hung = false;
    }
    Ok(())
}

/// Shows a status message on the progress bar.
fn show_status(ctx: &Supervision, s: &MissionStatus) {
    ctx.bar
        .set_position((s.searched * 1000.0).round().clamp(0.0, 1000.0) as u64);
    let state = MissionState::from_raw(s.state).map_or("?", MissionState::name);
    ctx.bar.set_message(format!(
        "{} looks of {} cells · t {:.0} s · {:.1} kJ · {} false alarms · {state}",
        s.looks,
        ctx.cells,
        s.time_s,
        s.energy_j / 1e3,
        s.false_alarms
    ));
}

/// Kills (SIGKILL, the whole process group) every stage whose heartbeat has stayed away for
/// its hang timeout; [`reap`] then restarts it by its policy.
fn kill_hung(ctx: &Supervision, stages: &mut BTreeMap<String, Stage>) {
    let Ok(guard) = ctx.beats.lock() else {
        return;
    };
    let Some(beats) = guard.as_ref() else {
        return;
    };
    let now = Instant::now();
    for (name, stage) in stages.iter_mut() {
        let Some(child) = stage.child.as_ref() else {
            continue;
        };
        if stage.killed_as_hung || stage.hung_at(child, beats).is_none_or(|at| at > now) {
            continue;
        }
        let (quiet, _) = stage.last_heard(child, beats);
        say(
            ctx.bar,
            format!(
                "[launch] {name} (pid {}) sent no heartbeat for {:.1} s: killing it as hung",
                child.id(),
                now.saturating_duration_since(quiet).as_secs_f64()
            ),
        );
        signal_group(child.id(), libc::SIGKILL);
        stage.killed_as_hung = true;
    }
}

/// Reaps the stages that exited and decides about each; `Some` when the mission ends.
fn reap(
    ctx: &Supervision,
    stages: &mut BTreeMap<String, Stage>,
    due: &mut Vec<(Instant, String)>,
) -> Option<Outcome> {
    for (name, stage) in stages.iter_mut() {
        let Some(child) = stage.child.as_mut() else {
            continue;
        };
        let Ok(Some(status)) = child.try_wait() else {
            continue;
        };
        let pid = child.id();
        stage.child = None;
        if let Ok(mut guard) = ctx.beats.lock() {
            if let Some(beats) = guard.as_mut() {
                beats.remove(&pid);
            }
        }
        let exit = Exit::from_status(status);
        if name == "planner" && exit == Exit::Success {
            match MissionResult::load(&ctx.mission.output.result()) {
                Ok(r) => return Some(Outcome::Finished(Box::new(r))),
                Err(e) => say(
                    ctx.bar,
                    format!("[launch] planner exited without a mission result ({e})"),
                ),
            }
        }
        let cfg = &ctx.mission.stages[name];
        let ran = stage.started.elapsed().as_secs_f64();
        let why = match stage.budget.decide(cfg, exit, Instant::now()) {
            Decision::Restart(delay) => {
                say(
                    ctx.bar,
                    format!(
                        "[launch] {name} {exit} after {ran:.1} s; restarting in {} ms",
                        delay.as_millis()
                    ),
                );
                due.push((Instant::now() + delay, name.clone()));
                continue;
            }
            Decision::LeaveStopped => format!("{name} {exit} and its policy leaves it stopped"),
            Decision::GiveUp => format!(
                "{name} {exit} and has used its {} restarts within {} s",
                cfg.max_restarts, cfg.restart_window_s
            ),
            Decision::Fatal => {
                format!("{name} {exit} that no restart can clear (its error is in the log above)")
            }
        };
        if stage.required {
            return Some(match exit {
                Exit::Code(transport::EXIT_CONFIG) => Outcome::Refused(why),
                _ => Outcome::Failed(why),
            });
        }
        say(
            ctx.bar,
            format!("[launch] {why}; it is not required: left down, the search goes on"),
        );
    }
    None
}
