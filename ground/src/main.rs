//! `ground`: the ground station. Follows one or several vehicles over zenoh (peer to peer on
//! a LAN, or through a router), prints a live status line per vehicle (or one JSON line per
//! event with `--json`), serves the live web page, records the mission to MCAP and exports
//! the flown path as a QGroundControl plan. `ground send` sends one command and waits for the
//! vehicle's answer; `ground router` runs a zenoh router.

use anyhow::{Context, bail};
use clap::{Args as ClapArgs, Parser, Subcommand};
use ground::fleet::{Fleet, GroundEvent};
use ground::link::{GroundLink, GroundSettings};
use ground::plan::PlanError;
use ground::record::Recorder;
use groundlink::keys::DEFAULT_PREFIX;
use groundlink::unix_ns;
use groundlink::wire::{CommandKind, MissionState, PriorMsg, ReplyOutcome};
use mission::TlsConfig;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The ground station of the search drones.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    connection: Connection,
    #[command(flatten)]
    follow: Follow,
}

#[derive(ClapArgs, Clone)]
struct Connection {
    /// Endpoints to connect to: the vehicles (peer to peer) or a router, e.g.
    /// `tcp/192.168.1.20:7447`.
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoints to listen on, for vehicles that connect to the ground station.
    #[arg(long)]
    listen: Vec<String>,
    /// `peer` (straight to the vehicles) or `client` (through a router).
    #[arg(long, default_value = "peer")]
    mode: String,
    /// Key prefix the vehicles publish under.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    prefix: String,
    /// CA certificate (PEM) for TLS endpoints; with --tls-cert and --tls-key.
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// This station's certificate (PEM).
    #[arg(long)]
    tls_cert: Option<PathBuf>,
    /// This station's private key (PEM).
    #[arg(long)]
    tls_key: Option<PathBuf>,
    /// A zenoh access-control file (JSON5) for this station's session.
    #[arg(long)]
    access_control: Option<PathBuf>,
    /// Name the station signs its commands with.
    #[arg(long, default_value = "ground-station")]
    name: String,
}

#[derive(ClapArgs)]
struct Follow {
    /// Serve the live web page on this address (e.g. `127.0.0.1:8080`).
    #[arg(long)]
    http: Option<std::net::SocketAddr>,
    /// One JSON line per event on stdout instead of status lines.
    #[arg(long)]
    json: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Stop once every vehicle seen has ended its mission.
    #[arg(long)]
    until_done: bool,
    /// Record the mission's telemetry to this MCAP file (Foxglove schemas).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write each vehicle's flown path and next waypoint as `<DIR>/<vehicle>.plan`
    /// (QGroundControl), every 5 s and on exit.
    #[arg(long)]
    plan_dir: Option<PathBuf>,
    /// Cruise speed written into the plans, m/s.
    #[arg(long, default_value_t = 20.0)]
    plan_speed_mps: f64,
    /// Hold time per waypoint written into the plans, seconds.
    #[arg(long, default_value_t = 3.0)]
    plan_hover_s: f64,
}

#[derive(Subcommand)]
enum Command {
    /// Sends one command to a vehicle and waits for its answer (exit 0 when applied).
    Send {
        /// The vehicle.
        vehicle: String,
        /// confirm, reject, abort, return-home or new-prior.
        kind: String,
        /// (confirm, reject) the alert's look.
        #[arg(long)]
        look: Option<u64>,
        /// (confirm, reject) the alert's cell.
        #[arg(long)]
        cell: Option<u32>,
        /// (new-prior) centre east, metres.
        #[arg(long)]
        x_m: Option<f64>,
        /// (new-prior) centre north, metres.
        #[arg(long)]
        y_m: Option<f64>,
        /// (new-prior) standard deviation, metres.
        #[arg(long)]
        sigma_m: Option<f64>,
        /// (new-prior) uniform share.
        #[arg(long, default_value_t = 0.0)]
        uniform_weight: f64,
        /// Give up after this many seconds without an answer.
        #[arg(long, default_value_t = 10.0)]
        timeout_s: f64,
    },
    /// Runs a zenoh router that vehicles and ground stations connect to as clients.
    Router {
        /// Endpoints to listen on.
        #[arg(long, default_value = "tcp/0.0.0.0:7447")]
        listen: Vec<String>,
    },
}

fn settings(c: &Connection, mode: &str, listen: &[String]) -> GroundSettings {
    GroundSettings {
        mode: mode.to_owned(),
        listen: listen.to_vec(),
        connect: c.connect.clone(),
        prefix: c.prefix.clone(),
        tls: match (&c.tls_ca, &c.tls_cert, &c.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(TlsConfig {
                root_ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        },
        access_control: c.access_control.clone(),
    }
}

fn parse_kind(kind: &str) -> anyhow::Result<CommandKind> {
    serde_json::from_value(serde_json::Value::String(kind.to_owned())).with_context(|| {
        format!("unknown command {kind:?}: use confirm, reject, abort, return-home or new-prior")
    })
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let c = &cli.connection;
    match &cli.command {
        Some(Command::Router { listen }) => router(c, listen),
        Some(Command::Send {
            vehicle,
            kind,
            look,
            cell,
            x_m,
            y_m,
            sigma_m,
            uniform_weight,
            timeout_s,
        }) => {
            let kind = parse_kind(kind)?;
            let prior = match (x_m, y_m, sigma_m) {
                (Some(x), Some(y), Some(s)) => Some(PriorMsg {
                    x_m: *x,
                    y_m: *y,
                    sigma_m: *s,
                    uniform_weight: *uniform_weight,
                }),
                (None, None, None) => None,
                _ => bail!("a new prior needs --x-m, --y-m and --sigma-m"),
            };
            let alert = match (look, cell) {
                (Some(l), Some(c)) => Some((*l, *c)),
                (None, None) => None,
                _ => bail!("a verdict needs --look and --cell"),
            };
            send(c, vehicle, kind, alert, prior, *timeout_s)
        }
        None => follow(c, &cli.follow),
    }
}

fn router(c: &Connection, listen: &[String]) -> anyhow::Result<()> {
    let s = settings(c, "router", listen);
    let _session = groundlink::session::open_session(
        "router",
        &s.listen,
        &s.connect,
        s.tls.as_ref(),
        s.access_control.as_deref(),
    )
    .context("starting the router")?;
    eprintln!("zenoh router listening on {listen:?}; Ctrl-C stops it");
    let stop = stop_flag()?;
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    Ok(flag)
}

fn send(
    c: &Connection,
    vehicle: &str,
    kind: CommandKind,
    alert: Option<(u64, u32)>,
    prior: Option<PriorMsg>,
    timeout_s: f64,
) -> anyhow::Result<()> {
    let link = GroundLink::open(&settings(c, &c.mode, &c.listen)).context("opening zenoh")?;
    let mut fleet = Fleet::new(&c.name);
    let command = fleet.command(vehicle, kind, alert, prior);
    let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
    let mut last_sent: Option<Instant> = None;
    while Instant::now() < deadline {
        if last_sent.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            link.send(vehicle, &command)
                .context("sending the command")?;
            last_sent = Some(Instant::now());
        }
        for event in link.events(Duration::from_millis(100)) {
            if let Ok(GroundEvent::Reply(r)) = event {
                if r.id == command.id && r.vehicle == vehicle {
                    println!("{}", serde_json::to_string(&r)?);
                    return match r.outcome {
                        ReplyOutcome::Applied | ReplyOutcome::Duplicate => Ok(()),
                        ReplyOutcome::Refused => bail!(
                            "{vehicle} refused the command: {}",
                            r.reason.unwrap_or_default()
                        ),
                    };
                }
            }
        }
    }
    bail!("no answer from {vehicle} within {timeout_s} s")
}

/// What the station does with each event besides keeping it: print, record.
struct Outputs<'a> {
    follow: &'a Follow,
    recorder: Option<Recorder>,
}

impl Outputs<'_> {
    /// Applies `e` to the picture, then prints and records it.
    fn take(&mut self, fleet: &mut Fleet, e: &GroundEvent) -> anyhow::Result<()> {
        if let Err(err) = fleet.apply(e) {
            eprintln!("ground: {err}");
            return Ok(());
        }
        if self.follow.json {
            println!("{}", json_line(e)?);
        }
        if let (Some(r), Some(v)) = (self.recorder.as_mut(), fleet.vehicles.get(e.vehicle())) {
            r.record(e, v, unix_ns()).context("recording")?;
        }
        Ok(())
    }

    /// Writes `<plan_dir>/<vehicle>.plan` for every vehicle with something to show.
    fn write_plans(&self, fleet: &Fleet) {
        let Some(dir) = &self.follow.plan_dir else {
            return;
        };
        for v in fleet.vehicles.values() {
            let f = self.follow;
            match ground::plan::qgc_plan(v, f.plan_speed_mps, f.plan_hover_s) {
                Ok(plan) => {
                    let path = dir.join(format!("{}.plan", v.vehicle));
                    if let Err(e) = ground::plan::write_plan(&path, &plan) {
                        eprintln!("ground: {e}");
                    }
                }
                Err(PlanError::Empty { .. } | PlanError::NoGrid { .. }) => {}
                Err(e) => eprintln!("ground: no plan: {e}"),
            }
        }
    }
}

fn lock(fleet: &Mutex<Fleet>) -> anyhow::Result<std::sync::MutexGuard<'_, Fleet>> {
    fleet
        .lock()
        .map_err(|_| anyhow::anyhow!("the fleet's lock is poisoned"))
}

fn follow(c: &Connection, f: &Follow) -> anyhow::Result<()> {
    let link = GroundLink::open(&settings(c, &c.mode, &c.listen)).context("opening zenoh")?;
    let fleet = Arc::new(Mutex::new(Fleet::new(&c.name)));
    let stop = stop_flag()?;
    if let Some(dir) = &f.plan_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the plan folder {}", dir.display()))?;
    }
    let mut out = Outputs {
        follow: f,
        recorder: match &f.record {
            Some(path) => Some(Recorder::create(path).context("starting the recording")?),
            None => None,
        },
    };
    let _web = match f.http {
        Some(addr) => {
            let sender = link.sender();
            let sink: ground::web::CommandSink = Arc::new(move |vehicle, command| {
                if let Err(e) = sender.send(vehicle, &command) {
                    eprintln!("ground: {e}");
                }
            });
            let web = ground::web::serve(addr, fleet.clone(), sink)
                .with_context(|| format!("serving the web page on {addr}"))?;
            eprintln!("ground: the live page is at {}", web.url());
            Some(web)
        }
        None => None,
    };
    let started = Instant::now();
    let mut last_line = Instant::now();
    let mut last_resend = Instant::now();
    let mut last_plan = Instant::now();
    let mut last_catch_up: std::collections::BTreeMap<String, Instant> = Default::default();
    loop {
        if stop.load(Ordering::SeqCst)
            || f.duration_s
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        let events = link.events(Duration::from_millis(100));
        let due: Vec<String> = {
            let mut fl = lock(&fleet)?;
            for e in events {
                match e {
                    Err(err) => eprintln!("ground: {err}"),
                    Ok(e) => {
                        if let GroundEvent::Stage {
                            stage,
                            alive: true,
                            vehicle,
                        } = &e
                        {
                            // Telemetry (re)appeared: what it had may have changed meanwhile.
                            if stage == "telemetry" {
                                fl.vehicle_mut(vehicle).needs_catch_up = true;
                            }
                        }
                        out.take(&mut fl, &e)?;
                    }
                }
            }
            fl.vehicles
                .values()
                .filter(|v| v.needs_catch_up)
                .map(|v| v.vehicle.clone())
                .filter(|v| {
                    last_catch_up
                        .get(v)
                        .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
                })
                .collect()
        };
        for vehicle in due {
            last_catch_up.insert(vehicle.clone(), Instant::now());
            match link.catch_up(&vehicle, Duration::from_secs(5)) {
                Ok(c) => out.take(&mut *lock(&fleet)?, &GroundEvent::CatchUp(c))?,
                Err(err) => eprintln!("ground: {err}"),
            }
        }
        if last_resend.elapsed() >= Duration::from_secs(1) {
            last_resend = Instant::now();
            let pending = lock(&fleet)?.to_resend(Duration::from_secs(60));
            for p in pending {
                if let Err(err) = link.send(&p.vehicle, &p.command) {
                    eprintln!("ground: {err}");
                }
            }
        }
        let fl = lock(&fleet)?;
        if !f.json && last_line.elapsed() >= Duration::from_secs(1) {
            last_line = Instant::now();
            for line in fl.status_lines() {
                eprintln!("{line}");
            }
        }
        if last_plan.elapsed() >= Duration::from_secs(5) {
            last_plan = Instant::now();
            out.write_plans(&fl);
        }
        if f.until_done
            && !fl.vehicles.is_empty()
            && fl.vehicles.values().all(|v| {
                v.status
                    .as_ref()
                    .is_some_and(|s| s.state != MissionState::Running)
            })
        {
            break;
        }
    }
    out.write_plans(&*lock(&fleet)?);
    if let Some(r) = out.recorder.take() {
        let summary = r.finish().context("finishing the recording")?;
        eprintln!(
            "recorded {} messages to {}",
            summary.total(),
            summary.path.display()
        );
    }
    Ok(())
}

/// One event as a JSON line; a catch-up without its map (which can be megabytes).
fn json_line(e: &GroundEvent) -> anyhow::Result<String> {
    Ok(match e {
        GroundEvent::CatchUp(c) => {
            let mut c = c.clone();
            c.map_f32_base64 = String::new();
            for a in &mut c.alerts {
                a.jpeg_base64 = None;
            }
            serde_json::to_string(&GroundEvent::CatchUp(c))?
        }
        GroundEvent::Alert(a) => {
            let mut a = a.clone();
            a.jpeg_base64 = None;
            serde_json::to_string(&GroundEvent::Alert(a))?
        }
        other => serde_json::to_string(other)?,
    })
}
