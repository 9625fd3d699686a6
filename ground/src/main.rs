//! `ground`: the ground station. Follows one or several vehicles over zenoh (peer to peer on
//! a LAN, or through a router), prints a live status line per vehicle (or one JSON line per
//! event with `--json`), serves the live web page, records the mission to MCAP and exports
//! the flown path as a QGroundControl plan. `ground send` sends one command and waits for the
//! vehicle's answer; `ground router` runs a zenoh router.

use anyhow::{Context, bail};
use clap::{Args as ClapArgs, Parser, Subcommand};
use ground::basemap::Basemap;
use ground::fleet::{Fleet, GroundEvent};
use ground::health::{LinkHealth, RefusalLayer, RefusalLog};
use ground::link::{GroundLink, GroundSettings};
use ground::plan::PlanError;
use ground::record::Recorder;
use groundlink::keys::DEFAULT_PREFIX;
use groundlink::wire::{CommandKind, MissionState, PriorMsg, ReplyOutcome};
use groundlink::{unix_ms, unix_ns};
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
    /// A basemap for the page's map: an MBTiles file, served by the station itself.
    #[arg(long, conflicts_with = "basemap_url")]
    basemap: Option<PathBuf>,
    /// A basemap for the page's map: an XYZ URL template (`…/{z}/{x}/{y}.png`) the browser
    /// fetches tiles from.
    #[arg(long)]
    basemap_url: Option<String>,
    /// One JSON line per event on stdout instead of status lines.
    #[arg(long)]
    json: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Stop once every vehicle seen has ended its mission.
    #[arg(long)]
    until_done: bool,
    /// Fail (exit 1, with the link's state and the refusals seen) when no vehicle has been
    /// heard within this many seconds of the start.
    #[arg(long)]
    wait_s: Option<f64>,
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
    /// A vehicle's claimed cells leave the page once it has been quiet this long, seconds
    /// (the vehicles' own `fleet.claim_ttl_s`, 60 by default).
    #[arg(long, default_value_t = ground::fleet::CLAIM_TTL.as_secs_f64())]
    claim_ttl_s: f64,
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
    let refusals = init_logging();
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
        None => follow(c, &cli.follow, refusals),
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
    tracing::info!("zenoh router listening on {listen:?}; Ctrl-C stops it");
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
            tracing::warn!("{err}");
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
                        tracing::warn!("{e}");
                    }
                }
                Err(PlanError::Empty { .. } | PlanError::NoGrid { .. }) => {}
                Err(e) => tracing::warn!("no plan: {e}"),
            }
        }
    }
}

fn lock(fleet: &Mutex<Fleet>) -> anyhow::Result<std::sync::MutexGuard<'_, Fleet>> {
    fleet
        .lock()
        .map_err(|_| anyhow::anyhow!("the fleet's lock is poisoned"))
}

fn follow(c: &Connection, f: &Follow, refusals: RefusalLog) -> anyhow::Result<()> {
    let s = settings(c, &c.mode, &c.listen);
    let link = GroundLink::open(&s).context("opening zenoh")?;
    let mut station = Fleet::new(&c.name);
    station.link = LinkHealth::new(&s.mode, &s.connect, &s.listen);
    station.claim_ttl = Duration::try_from_secs_f64(f.claim_ttl_s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--claim-ttl-s must be positive, got {}", f.claim_ttl_s))?;
    let fleet = Arc::new(Mutex::new(station));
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
    let _web = serve_page(f, &link, &fleet)?;
    let mut watch = LinkWatch::new(refusals);
    watch.check(&link, &mut *lock(&fleet)?, f.json, true)?;
    let started = Instant::now();
    let mut timers = Timers::new();
    loop {
        if stop.load(Ordering::SeqCst)
            || f.duration_s
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        let due = take_events(&link, &fleet, &mut out, &mut timers)?;
        for vehicle in due {
            timers.last_catch_up.insert(vehicle.clone(), Instant::now());
            match link.catch_up(&vehicle, Duration::from_secs(5)) {
                Ok(c) => out.take(&mut *lock(&fleet)?, &GroundEvent::CatchUp(c))?,
                Err(err) => tracing::warn!("{err}"),
            }
        }
        resend(&link, &fleet, &mut timers)?;
        let mut fl = lock(&fleet)?;
        watch.check(&link, &mut fl, f.json, false)?;
        if let Some(wait) = f.wait_s.filter(|w| started.elapsed().as_secs_f64() >= *w) {
            if !fl.heard_any() {
                bail!("no vehicle heard within {wait} s; {}", refusal_summary(&fl));
            }
        }
        if !f.json && timers.line.elapsed() >= Duration::from_secs(1) {
            timers.line = Instant::now();
            for line in fl.status_lines() {
                eprintln!("{line}");
            }
        }
        if timers.plan.elapsed() >= Duration::from_secs(5) {
            timers.plan = Instant::now();
            out.write_plans(&fl);
        }
        if f.until_done && all_done(&fl) {
            break;
        }
    }
    out.write_plans(&*lock(&fleet)?);
    if f.json {
        println!("{}", serde_json::to_string(&link_json(&*lock(&fleet)?))?);
    }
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

/// Logs to stderr through `tracing` (`RUST_LOG`, by default `info` and zenoh's errors),
/// and watches zenoh's own log for refused links and messages.
fn init_logging() -> RefusalLog {
    use tracing_subscriber::prelude::*;
    let refusals = RefusalLog::new();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=error"));
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_filter(filter);
    let watch = RefusalLayer::new(refusals.clone()).with_filter(RefusalLayer::targets());
    // Only fails when a subscriber is set already, which then logs instead.
    let _ = tracing_subscriber::registry()
        .with(fmt)
        .with(watch)
        .try_init();
    refusals
}

/// The link's state in one sentence, with its latest refusals.
fn refusal_summary(fleet: &Fleet) -> String {
    let mut s = fleet.link.line();
    if fleet.link.refusals.len() > 1 {
        let all: Vec<String> = fleet.link.refusals.iter().map(|r| r.line()).collect();
        s.push_str(&format!("; refusals: {}", all.join("; ")));
    }
    s
}

fn all_done(fleet: &Fleet) -> bool {
    !fleet.vehicles.is_empty()
        && fleet.vehicles.values().all(|v| {
            v.status
                .as_ref()
                .is_some_and(|s| s.state != MissionState::Running)
        })
}

/// When the follow loop last did each of its periodic things.
struct Timers {
    line: Instant,
    resend: Instant,
    plan: Instant,
    last_catch_up: std::collections::BTreeMap<String, Instant>,
}

impl Timers {
    fn new() -> Timers {
        Timers {
            line: Instant::now(),
            resend: Instant::now(),
            plan: Instant::now(),
            last_catch_up: Default::default(),
        }
    }
}

/// Serves the page when `--http` asks for it; its commands go out over the link.
fn serve_page(
    f: &Follow,
    link: &GroundLink,
    fleet: &Arc<Mutex<Fleet>>,
) -> anyhow::Result<Option<ground::web::WebServer>> {
    let Some(addr) = f.http else {
        return Ok(None);
    };
    let sender = link.sender();
    let sink: ground::web::CommandSink = Arc::new(move |vehicle, command| {
        if let Err(e) = sender.send(vehicle, &command) {
            tracing::warn!("{e}");
        }
    });
    let basemap = match (&f.basemap, &f.basemap_url) {
        (Some(file), _) => Some(Basemap::mbtiles(file)?),
        (None, Some(url)) => Some(Basemap::xyz(url)?),
        (None, None) => None,
    };
    let options = ground::web::PageOptions {
        basemap: basemap.map(Arc::new),
    };
    let web = ground::web::serve_with(addr, fleet.clone(), sink, options)
        .with_context(|| format!("serving the web page on {addr}"))?;
    tracing::info!("the live page is at {}", web.url());
    Ok(Some(web))
}

/// Applies what the link received (about 100 ms of it); returns the vehicles due a catch-up.
fn take_events(
    link: &GroundLink,
    fleet: &Mutex<Fleet>,
    out: &mut Outputs,
    timers: &mut Timers,
) -> anyhow::Result<Vec<String>> {
    let events = link.events(Duration::from_millis(100));
    let mut fl = lock(fleet)?;
    for e in events {
        match e {
            Err(err) => tracing::warn!("{err}"),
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
    Ok(fl
        .vehicles
        .values()
        .filter(|v| v.needs_catch_up)
        .map(|v| v.vehicle.clone())
        .filter(|v| {
            timers
                .last_catch_up
                .get(v)
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        })
        .collect())
}

/// Sends the unanswered commands again, once a second.
fn resend(link: &GroundLink, fleet: &Mutex<Fleet>, timers: &mut Timers) -> anyhow::Result<()> {
    if timers.resend.elapsed() < Duration::from_secs(1) {
        return Ok(());
    }
    timers.resend = Instant::now();
    let pending = lock(fleet)?.to_resend(Duration::from_secs(60));
    for p in pending {
        if let Err(err) = link.send(&p.vehicle, &p.command) {
            tracing::warn!("{err}");
        }
    }
    Ok(())
}

/// Keeps the fleet's link picture current: zenoh's refusals as they come, the session's
/// peers once a second; logs what is news, and with `--json` prints a `link` line on news
/// and every 5 s (with when each vehicle was last heard).
struct LinkWatch {
    refusals: RefusalLog,
    peers_checked: Option<Instant>,
    printed: Option<Instant>,
}

impl LinkWatch {
    fn new(refusals: RefusalLog) -> LinkWatch {
        LinkWatch {
            refusals,
            peers_checked: None,
            printed: None,
        }
    }

    fn check(
        &mut self,
        link: &GroundLink,
        fleet: &mut Fleet,
        json: bool,
        first: bool,
    ) -> anyhow::Result<()> {
        let mut news = first;
        for r in self.refusals.drain() {
            let line = r.line();
            if fleet.link.refused(r) {
                tracing::warn!("{line}");
                news = true;
            }
        }
        if self
            .peers_checked
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.peers_checked = Some(Instant::now());
            if fleet.link.set_peers(link.peers(), unix_ms()) {
                tracing::info!("{}", fleet.link.line());
                news = true;
            }
        }
        let due = self
            .printed
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(5));
        if json && (news || due) {
            self.printed = Some(Instant::now());
            println!("{}", serde_json::to_string(&link_json(fleet))?);
        }
        Ok(())
    }
}

/// The `--json` line of the link: `{"event": "link", "linked", peers, refusals, vehicles:
/// [{vehicle, last_heard_unix_ms}], now_unix_ms, …}`.
fn link_json(fleet: &Fleet) -> serde_json::Value {
    let mut v = serde_json::to_value(&fleet.link).unwrap_or_default();
    let vehicles: Vec<serde_json::Value> = fleet
        .vehicles
        .values()
        .map(|v| serde_json::json!({"vehicle": v.vehicle, "last_heard_unix_ms": v.last_heard_unix_ms}))
        .collect();
    if let Some(o) = v.as_object_mut() {
        o.insert("event".into(), "link".into());
        o.insert("linked".into(), fleet.link.linked().into());
        o.insert("vehicles".into(), vehicles.into());
        o.insert("now_unix_ms".into(), unix_ms().into());
    }
    v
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
