//! The ground station's local web page: one panel per vehicle with the probability map as a
//! heat map, the flown path, the drone, the next waypoint, the alerts with their photos and
//! Confirm / Reject buttons, stage liveliness, mission figures and the vehicle's replies.
//!
//! A small HTTP server (`tiny_http`, its own threads) serves the page (`web/index.html`) and
//! the Leaflet map library it draws with, both embedded so that the station works offline,
//! an optional basemap ([`crate::basemap`]) and a JSON API read from the shared [`Fleet`]:
//!
//! | request | answer |
//! |---|---|
//! | `GET /` | the page |
//! | `GET /api/fleet` | the link (peers, refusals), every vehicle's state (alerts without their photo, with `has_photo`, their `persons`, `seen` (the best person's ground point, or null) and `team` (where to send the team: `seen`, else the cell's centre); `last_heard_unix_ms`; `search` (its search's fingerprint, or null), `claim` (`{cells, time_s, heard_unix_ms}` while it stands, else null), `fleet_looks`, `fleet_observations`, `last_observation`), the `searches` (`[{search, vehicles, map_vehicle}]`, `map_vehicle` the one heard most recently with a map: the search's map) and `claim_ttl_s` |
//! | `GET /api/map/<vehicle>` | `{vehicle, version, cols, rows, max, p}`, `p` row-major, row 0 south |
//! | `GET /api/palette` | the 256 colours of the heat map, `[[r, g, b], …]` from [`heat_colour`] |
//! | `GET /api/lattice/<vehicle>` | where the grid lies on the Earth: [`crate::geo::Lattice`] (404 without an origin) |
//! | `GET /api/basemap` | the basemap's [`BasemapInfo`], or `null` |
//! | `GET /tiles/<z>/<x>/<y>` | a tile of the MBTiles basemap (XYZ rows) |
//! | `GET /vendor/leaflet/…` | the vendored Leaflet 1.9.4 (`web/vendor/leaflet/`) |
//! | `GET /api/alert/<vehicle>/<look>.jpg` | the alert's photo |
//! | `POST /api/command/<vehicle>` | `{kind, look?, cell?, prior?}` → `{id}`; checked first |
//! | `POST /api/search/<fingerprint>/command` | `{kind, prior?}` (abort, return-home, new-prior) → `{search, commands: [{vehicle, id}]}`: one command per vehicle of the search still searching; 400 a bad body, fingerprint or a verdict, 404 an unknown search, 409 no vehicle still searching |
//!
//! A command is built only through [`Fleet::command`] (so it is pending until the vehicle
//! answers; a search's command through [`Fleet::search_command`], one per vehicle) and handed
//! to the [`CommandSink`], which the zenoh side provides.

use crate::basemap::{Basemap, BasemapInfo};
use crate::fleet::{Fleet, SearchCommandError, VehicleState};
use groundlink::unix_ms;
use groundlink::wire::{CommandBody, CommandKind, CommandMsg, GroundCommand};
use serde::Serialize;
use serde_json::{Value, json};
use std::io::Read;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::Duration;
use tiny_http::{Header, Method, Request, Response, Server};

/// Where the page's commands go: `(vehicle id, command)`. The zenoh side sends it; the web
/// code calls it after the command was recorded as pending in the [`Fleet`].
pub type CommandSink = Arc<dyn Fn(&str, CommandMsg) + Send + Sync>;

/// The page, embedded so that the ground station is one binary that works offline.
pub const INDEX_HTML: &str = include_str!("../web/index.html");

/// The vendored Leaflet files: (path under `/vendor/leaflet/`, MIME type, bytes).
const LEAFLET: [(&str, &str, &[u8]); 4] = [
    (
        "leaflet.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../web/vendor/leaflet/leaflet.js"),
    ),
    (
        "leaflet.css",
        "text/css; charset=utf-8",
        include_bytes!("../web/vendor/leaflet/leaflet.css"),
    ),
    (
        "images/layers.png",
        "image/png",
        include_bytes!("../web/vendor/leaflet/images/layers.png"),
    ),
    (
        "images/layers-2x.png",
        "image/png",
        include_bytes!("../web/vendor/leaflet/images/layers-2x.png"),
    ),
];

/// What the page serves besides the fleet: the basemap.
#[derive(Clone, Debug, Default)]
pub struct PageOptions {
    /// The basemap, if any.
    pub basemap: Option<Arc<Basemap>>,
}

/// Largest command body read; a command is a few hundred bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// Threads answering requests: the page's poll and a click at the same time.
const WORKERS: usize = 2;

/// How long a worker waits for a request before it checks whether it should stop.
const POLL: Duration = Duration::from_millis(100);

/// Why the web server could not start.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    /// The address could not be bound.
    #[error("cannot serve the web page on {addr}: {reason}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What the system said.
        reason: String,
    },
    /// The server is bound but not on an IP address (cannot happen for an IP bind).
    #[error("the web server on {0} has no IP address")]
    NoAddress(SocketAddr),
    /// A worker thread could not be started.
    #[error("cannot start the web server's thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// The running web server; it stops when dropped (or on [`WebServer::stop`]).
pub struct WebServer {
    addr: SocketAddr,
    server: Arc<Server>,
    stop: Arc<AtomicBool>,
    workers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for WebServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WebServer")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

impl WebServer {
    /// The address it listens on (the real port when bound to port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's URL, e.g. `http://127.0.0.1:8080/`.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// Stops serving and waits for the worker threads (at most one poll interval plus the
    /// request in hand).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for _ in 0..self.workers.len() {
            self.server.unblock();
        }
        for w in self.workers.drain(..) {
            // A worker that panicked has nothing more to clean up.
            let _ = w.join();
        }
    }
}

impl Drop for WebServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Serves the page and its API on `addr` (port 0 picks a free port; see
/// [`WebServer::addr`]) from the server's own threads, with no basemap.
pub fn serve(
    addr: SocketAddr,
    fleet: Arc<Mutex<Fleet>>,
    sink: CommandSink,
) -> Result<WebServer, WebError> {
    serve_with(addr, fleet, sink, PageOptions::default())
}

/// [`serve`] with a basemap.
pub fn serve_with(
    addr: SocketAddr,
    fleet: Arc<Mutex<Fleet>>,
    sink: CommandSink,
    options: PageOptions,
) -> Result<WebServer, WebError> {
    let options = Arc::new(options);
    let server = Server::http(addr).map_err(|e| WebError::Bind {
        addr,
        reason: e.to_string(),
    })?;
    let bound = server
        .server_addr()
        .to_ip()
        .ok_or(WebError::NoAddress(addr))?;
    let server = Arc::new(server);
    let stop = Arc::new(AtomicBool::new(false));
    let mut web = WebServer {
        addr: bound,
        server: server.clone(),
        stop: stop.clone(),
        workers: Vec::with_capacity(WORKERS),
    };
    for i in 0..WORKERS {
        let (server, stop, fleet, sink, options) = (
            server.clone(),
            stop.clone(),
            fleet.clone(),
            sink.clone(),
            options.clone(),
        );
        let worker = std::thread::Builder::new()
            .name(format!("web-{i}"))
            .spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    match server.recv_timeout(POLL) {
                        Ok(Some(request)) => handle(request, &fleet, &sink, &options),
                        Ok(None) => {}
                        // Unblocked or the listener failed: check the flag, do not spin.
                        Err(_) => std::thread::sleep(POLL),
                    }
                }
            })?;
        // On a failed spawn `web` drops here and stops the workers already started.
        web.workers.push(worker);
    }
    Ok(web)
}

/// The heat map's colour for `t` in [0, 1] (clamped; NaN counts as 0): viridis, dark violet
/// through blue and green to yellow, readable by colour-blind eyes and in grey. It takes one
/// of 256 colours (entry `round(255 · t)` of [`palette`]), whose brightness (relative
/// luminance) never falls as `t` rises.
pub fn heat_colour(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    table()[(t * 255.0).round() as usize]
}

/// The page's 256 colours: entry `i` is `heat_colour(i / 255)`; a cell of probability `p`
/// is drawn in entry `round(255 · p / max p)`.
pub fn palette() -> Vec<[u8; 3]> {
    table().to_vec()
}

/// Matplotlib's viridis at t = 0, 0.1, …, 1.
const VIRIDIS: [[f64; 3]; 11] = [
    [68.0, 1.0, 84.0],    // #440154
    [72.0, 36.0, 117.0],  // #482475
    [65.0, 68.0, 135.0],  // #414487
    [53.0, 95.0, 141.0],  // #355f8d
    [42.0, 120.0, 142.0], // #2a788e
    [33.0, 145.0, 140.0], // #21918c
    [34.0, 168.0, 132.0], // #22a884
    [68.0, 191.0, 112.0], // #44bf70
    [122.0, 209.0, 81.0], // #7ad151
    [189.0, 223.0, 38.0], // #bddf26
    [253.0, 231.0, 37.0], // #fde725
];

fn table() -> &'static [[u8; 3]; 256] {
    static TABLE: OnceLock<[[u8; 3]; 256]> = OnceLock::new();
    TABLE.get_or_init(build_table)
}

/// Linear interpolation between the viridis stops, each channel rounded up or down so that
/// the colour is the nearest one no darker than the entry before (plain rounding darkens a
/// few entries by a hair where blue falls as green rises).
fn build_table() -> [[u8; 3]; 256] {
    let mut out = [[0u8; 3]; 256];
    let mut prev = f64::NEG_INFINITY;
    for i in 0..256 {
        let x = i as f64 / 255.0 * (VIRIDIS.len() - 1) as f64;
        let k = (x.floor() as usize).min(VIRIDIS.len() - 2);
        let f = x - k as f64;
        let want: [f64; 3] =
            std::array::from_fn(|c| VIRIDIS[k][c] + (VIRIDIS[k + 1][c] - VIRIDIS[k][c]) * f);
        let best = (0..8u8)
            .map(|mask| {
                std::array::from_fn(|c| {
                    let v = if mask >> c & 1 == 1 {
                        want[c].ceil()
                    } else {
                        want[c].floor()
                    };
                    v.clamp(0.0, 255.0) as u8
                })
            })
            .filter(|cand: &[u8; 3]| luminance(*cand) >= prev)
            .min_by(|a, b| {
                let d = |c: &[u8; 3]| {
                    (0..3)
                        .map(|j| (f64::from(c[j]) - want[j]).powi(2))
                        .sum::<f64>()
                };
                d(a).total_cmp(&d(b))
            });
        out[i] = best.unwrap_or(if i > 0 { out[i - 1] } else { [68, 1, 84] });
        prev = luminance(out[i]);
    }
    out
}

/// Relative luminance of an sRGB colour (linearised, Rec. 709 weights): its brightness.
fn luminance(c: [u8; 3]) -> f64 {
    let lin = |v: u8| {
        let v = f64::from(v) / 255.0;
        if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        }
    };
    0.2126 * lin(c[0]) + 0.7152 * lin(c[1]) + 0.0722 * lin(c[2])
}

/// An answer: status and JSON body, or a file.
struct Reply {
    status: u16,
    content_type: &'static str,
    body: Vec<u8>,
}

impl Reply {
    fn json(status: u16, value: &Value) -> Reply {
        Reply {
            status,
            content_type: "application/json",
            body: value.to_string().into_bytes(),
        }
    }

    fn error(status: u16, message: impl Into<String>) -> Reply {
        Reply::json(status, &json!({ "error": message.into() }))
    }
}

fn lock(fleet: &Mutex<Fleet>) -> MutexGuard<'_, Fleet> {
    // A panic elsewhere while holding the lock leaves a picture that is still worth showing.
    fleet.lock().unwrap_or_else(|e| e.into_inner())
}

fn handle(mut request: Request, fleet: &Mutex<Fleet>, sink: &CommandSink, options: &PageOptions) {
    let method = request.method().clone();
    let url = request.url().to_owned();
    let path = url.split(['?', '#']).next().unwrap_or("");
    let reply = match static_file(&method, path, options) {
        Some(r) => r,
        None => match route(&method, path, &mut request, fleet, sink) {
            Ok(r) | Err(r) => r,
        },
    };
    let mut response = Response::from_data(reply.body).with_status_code(reply.status);
    for (k, v) in [
        ("Content-Type", reply.content_type),
        ("Cache-Control", "no-store"),
    ] {
        if let Ok(h) = Header::from_bytes(k.as_bytes(), v.as_bytes()) {
            response.add_header(h);
        }
    }
    // The browser may have gone away: nothing to do about it.
    let _ = request.respond(response);
}

fn route(
    method: &Method,
    path: &str,
    request: &mut Request,
    fleet: &Mutex<Fleet>,
    sink: &CommandSink,
) -> Result<Reply, Reply> {
    let parts: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    match (method, parts.as_slice()) {
        (Method::Get, [""] | ["index.html"]) => Ok(Reply {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: INDEX_HTML.as_bytes().to_vec(),
        }),
        (Method::Get, ["api", "fleet"]) => Ok(Reply::json(200, &fleet_json(&lock(fleet)))),
        (Method::Get, ["api", "palette"]) => Ok(Reply::json(200, &json!(palette()))),
        (Method::Get, ["api", "lattice", vehicle]) => {
            let vehicle = decode(vehicle)?;
            let f = lock(fleet);
            let v = known(&f, &vehicle)?;
            let lattice = v.grid.as_ref().and_then(crate::geo::lattice);
            let lattice = lattice
                .ok_or_else(|| Reply::error(404, format!("{vehicle}'s area has no origin")))?;
            Ok(Reply::json(200, &json!(lattice)))
        }
        (Method::Get, ["api", "map", vehicle]) => {
            let vehicle = decode(vehicle)?;
            let f = lock(fleet);
            let v = known(&f, &vehicle)?;
            map_json(v).map(|m| Reply::json(200, &m))
        }
        (Method::Get, ["api", "alert", vehicle, file]) => {
            let vehicle = decode(vehicle)?;
            let look: u64 = file
                .strip_suffix(".jpg")
                .and_then(|l| l.parse().ok())
                .ok_or_else(|| Reply::error(404, format!("no photo named {file:?}")))?;
            let f = lock(fleet);
            let jpeg = known(&f, &vehicle)?.alert_jpeg(look).ok_or_else(|| {
                Reply::error(404, format!("{vehicle} has no photo for look {look}"))
            })?;
            Ok(Reply {
                status: 200,
                content_type: "image/jpeg",
                body: jpeg,
            })
        }
        (Method::Post, ["api", "command", vehicle]) => {
            let vehicle = decode(vehicle)?;
            let body = read_body(request)?;
            command(&vehicle, &body, fleet, sink)
        }
        (Method::Post, ["api", "search", search, "command"]) => {
            let search = decode(search)?;
            let body = read_body(request)?;
            search_command(&search, &body, fleet, sink)
        }
        (_, ["api", "command", _] | ["api", "search", _, "command"]) => {
            Err(Reply::error(405, "a command is a POST"))
        }
        (Method::Get, _) => Err(Reply::error(404, format!("nothing at {path}"))),
        _ => Err(Reply::error(
            405,
            format!("{method} is not served at {path}"),
        )),
    }
}

/// The vendored library, the basemap's description and its tiles; `None` for other paths.
fn static_file(method: &Method, path: &str, options: &PageOptions) -> Option<Reply> {
    if *method != Method::Get {
        return None;
    }
    if let Some(file) = path.strip_prefix("/vendor/leaflet/") {
        let (_, mime, bytes) = LEAFLET.iter().find(|(name, _, _)| *name == file)?;
        return Some(Reply {
            status: 200,
            content_type: mime,
            body: bytes.to_vec(),
        });
    }
    if path == "/api/basemap" {
        let info: Option<&BasemapInfo> = options.basemap.as_deref().map(Basemap::info);
        return Some(Reply::json(200, &json!(info)));
    }
    let tile = path.strip_prefix("/tiles/")?;
    Some(match (options.basemap.as_deref(), tile_address(tile)) {
        (Some(b), Some((z, x, y))) => match b.tile(z, x, y) {
            Ok(Some((data, mime))) => Reply {
                status: 200,
                content_type: mime,
                body: data,
            },
            Ok(None) => Reply::error(404, format!("no tile {z}/{x}/{y}")),
            Err(e) => Reply::error(500, e.to_string()),
        },
        (None, _) => Reply::error(404, "no basemap"),
        (_, None) => Reply::error(400, format!("bad tile address {tile:?}")),
    })
}

/// `z/x/y` (a `.png` or other extension on `y` allowed).
fn tile_address(tile: &str) -> Option<(u8, u32, u32)> {
    let mut parts = tile.split('/');
    let z = parts.next()?.parse().ok()?;
    let x = parts.next()?.parse().ok()?;
    let y = parts.next()?.split('.').next()?.parse().ok()?;
    parts.next().is_none().then_some((z, x, y))
}

fn known<'f>(fleet: &'f Fleet, vehicle: &str) -> Result<&'f VehicleState, Reply> {
    fleet
        .vehicles
        .get(vehicle)
        .ok_or_else(|| Reply::error(404, format!("unknown vehicle {vehicle:?}")))
}

/// Percent-decodes one path segment.
fn decode(segment: &str) -> Result<String, Reply> {
    let bad = || Reply::error(400, format!("bad percent-encoding in {segment:?}"));
    let bytes = segment.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = segment.get(i + 1..i + 3).ok_or_else(bad)?;
            out.push(u8::from_str_radix(hex, 16).map_err(|_| bad())?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).map_err(|_| bad())
}

fn read_body(request: &mut Request) -> Result<Vec<u8>, Reply> {
    let mut body = Vec::new();
    request
        .as_reader()
        .take(MAX_BODY_BYTES as u64 + 1)
        .read_to_end(&mut body)
        .map_err(|e| Reply::error(400, format!("cannot read the body: {e}")))?;
    if body.len() > MAX_BODY_BYTES {
        return Err(Reply::error(
            413,
            format!("a command is at most {MAX_BODY_BYTES} bytes"),
        ));
    }
    Ok(body)
}

/// Checks a posted command (its form and numbers by the wire's one reading of a command,
/// an alert's look and cell against what the fleet knows), records it and sends it.
fn command(
    vehicle: &str,
    body: &[u8],
    fleet: &Mutex<Fleet>,
    sink: &CommandSink,
) -> Result<Reply, Reply> {
    let bad = |m: String| Reply::error(400, m);
    let command = {
        let mut f = lock(fleet);
        let v = known(&f, vehicle)?;
        let req: CommandBody = serde_json::from_slice(body)
            .map_err(|e| bad(format!("the body is not a command: {e}")))?;
        let what = GroundCommand::try_from(&req).map_err(|e| bad(e.to_string()))?;
        let alert = match what {
            GroundCommand::Verdict { look, cell, .. } => {
                let a = v
                    .alerts
                    .get(&look)
                    .filter(|a| a.state.is_open())
                    .ok_or_else(|| bad(format!("{vehicle} has no open alert for look {look}")))?;
                if a.cell != cell {
                    return Err(bad(format!(
                        "the alert of look {look} is over cell {}, not {cell}",
                        a.cell
                    )));
                }
                Some((look, cell))
            }
            GroundCommand::Stop { .. } | GroundCommand::NewPrior(_) => None,
        };
        f.command(vehicle, req.kind, alert, req.prior)
    };
    let id = command.id;
    // Outside the lock: the sink may take time (network) or read the fleet itself.
    sink(vehicle, command);
    Ok(Reply::json(200, &json!({ "id": id })))
}

/// Checks a command posted for a whole search (its fingerprint, then its form and numbers as
/// for one vehicle), makes one per vehicle of the search still searching and sends each.
fn search_command(
    search: &str,
    body: &[u8],
    fleet: &Mutex<Fleet>,
    sink: &CommandSink,
) -> Result<Reply, Reply> {
    let refused = |e: SearchCommandError| {
        let status = match e {
            SearchCommandError::BadFingerprint(_) | SearchCommandError::NotFleetWide { .. } => 400,
            SearchCommandError::UnknownSearch(_) => 404,
            SearchCommandError::NoVehicles { .. } => 409,
        };
        Reply::error(status, e.to_string())
    };
    let search = crate::fleet::search_fingerprint(search).map_err(refused)?;
    let bad = |m: String| Reply::error(400, m);
    let req: CommandBody =
        serde_json::from_slice(body).map_err(|e| bad(format!("the body is not a command: {e}")))?;
    GroundCommand::try_from(&req).map_err(|e| bad(e.to_string()))?;
    let sent = lock(fleet)
        .search_command(&search, req.kind, req.prior)
        .map_err(refused)?;
    let commands: Vec<Value> = sent
        .iter()
        .map(|(vehicle, c)| json!({ "vehicle": vehicle, "id": c.id }))
        .collect();
    // Outside the lock, as for one vehicle.
    for (vehicle, c) in sent {
        sink(&vehicle, c);
    }
    let answer = json!({ "search": search, "commands": commands });
    Ok(Reply::json(200, &answer))
}

/// A pending command as the page shows it.
#[derive(Serialize)]
struct PendingView {
    id: u64,
    kind: CommandKind,
    look: Option<u64>,
    cell: Option<u32>,
    issued_unix_ms: u64,
}

/// The fleet for the page: `{now_unix_ms, link, vehicles: [...], searches: [...],
/// claim_ttl_s}`, the link its [`crate::health::LinkHealth`] with `linked` and `line`, each
/// vehicle its serialized [`VehicleState`] with alerts as a list (oldest first) whose photos
/// are replaced by `has_photo` and which carry `team`
/// ([`groundlink::wire::AlertMsg::team_point`]), `has_map`, its pending commands and its
/// claim while it stands; each search its vehicles and the one whose map is the search's.
fn fleet_json(fleet: &Fleet) -> Value {
    let now = unix_ms();
    let vehicles: Vec<Value> = fleet
        .vehicles
        .values()
        .map(|v| vehicle_json(fleet, v, now))
        .collect();
    let searches: Vec<Value> = fleet
        .searches()
        .into_iter()
        .map(|(search, members)| {
            let ids: Vec<&str> = members.iter().map(|v| v.vehicle.as_str()).collect();
            let map_vehicle = fleet.search_map_vehicle(search).map(|v| &v.vehicle);
            json!({ "search": search, "vehicles": ids, "map_vehicle": map_vehicle })
        })
        .collect();
    let mut link = serde_json::to_value(&fleet.link).unwrap_or_else(|_| json!({}));
    if let Some(o) = link.as_object_mut() {
        o.insert("linked".into(), json!(fleet.link.linked()));
        o.insert("line".into(), json!(fleet.link.line()));
    }
    json!({
        "now_unix_ms": now,
        "link": link,
        "vehicles": vehicles,
        "searches": searches,
        "claim_ttl_s": fleet.claim_ttl.as_secs_f64(),
    })
}

/// One vehicle of [`fleet_json`].
fn vehicle_json(fleet: &Fleet, v: &VehicleState, now_unix_ms: u64) -> Value {
    let mut out = serde_json::to_value(v).unwrap_or_else(|_| json!({}));
    let alerts: Vec<Value> = v
        .alerts
        .values()
        .map(|a| {
            let mut a_json = serde_json::to_value(a).unwrap_or_else(|_| json!({}));
            if let Some(o) = a_json.as_object_mut() {
                o.remove("jpeg_base64");
                o.insert("has_photo".into(), json!(a.jpeg_base64.is_some()));
                o.insert("team".into(), json!(a.team_point()));
            }
            a_json
        })
        .collect();
    let pending: Vec<PendingView> = fleet
        .pending
        .values()
        .filter(|p| p.vehicle == v.vehicle)
        .map(|p| PendingView {
            id: p.command.id,
            kind: p.command.kind,
            look: p.command.look,
            cell: p.command.cell,
            issued_unix_ms: p.command.issued_unix_ms,
        })
        .collect();
    let claim = v.active_claim(now_unix_ms, fleet.claim_ttl);
    if let Some(o) = out.as_object_mut() {
        o.insert("alerts".into(), json!(alerts));
        o.insert("has_map".into(), json!(v.has_map()));
        o.insert("pending".into(), json!(pending));
        o.insert("claim".into(), json!(claim));
    }
    out
}

/// The map as JSON: `p` row-major (`row * cols + col`, row 0 south), as `f32`.
fn map_json(v: &VehicleState) -> Result<Value, Reply> {
    let grid = v
        .grid
        .as_ref()
        .filter(|_| v.has_map())
        .ok_or_else(|| Reply::error(404, format!("{} has no map yet", v.vehicle)))?;
    let max = v
        .map
        .iter()
        .copied()
        .filter(|p| p.is_finite())
        .fold(0.0_f64, f64::max);
    let p: Vec<f32> = v.map.iter().map(|&p| p as f32).collect();
    Ok(json!({
        "vehicle": v.vehicle,
        "version": v.map_version,
        "cols": grid.cols,
        "rows": grid.rows,
        "max": max as f32,
        "p": p,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heat_map_brightens_monotonically_from_violet_to_yellow() {
        let p = palette();
        assert_eq!(p.len(), 256);
        assert_eq!(p[0], [68, 1, 84]);
        assert_eq!(p[255], [253, 231, 37]);
        for w in p.windows(2) {
            // Small steps: the browser test's tolerance of 3 covers a rounding tie.
            assert!(
                (0..3).all(|c| w[0][c].abs_diff(w[1][c]) <= 3),
                "{:?} → {:?} jumps",
                w[0],
                w[1]
            );
            assert!(
                luminance(w[1]) >= luminance(w[0]),
                "{:?} → {:?} darkens",
                w[0],
                w[1]
            );
        }
        assert_eq!(heat_colour(-1.0), heat_colour(0.0));
        assert_eq!(heat_colour(2.0), heat_colour(1.0));
        assert_eq!(heat_colour(f64::NAN), heat_colour(0.0));
        // Each entry is its viridis value to within one level per channel.
        assert_eq!(heat_colour(0.5), [33, 145, 140]);
        for (i, c) in p.iter().enumerate() {
            assert_eq!(heat_colour(i as f64 / 255.0), *c);
        }
        let mid = heat_colour(0.25);
        assert!(
            mid.iter()
                .zip([59, 82, 139])
                .all(|(a, b)| a.abs_diff(b) <= 1),
            "{mid:?}"
        );
    }

    #[test]
    fn path_segments_are_percent_decoded_and_bad_ones_refused() {
        assert_eq!(decode("uav%201").ok(), Some("uav 1".to_owned()));
        assert_eq!(decode("uav1").ok(), Some("uav1".to_owned()));
        assert!(decode("uav%2").is_err());
        assert!(decode("uav%zz").is_err());
        assert!(decode("%ff").is_err());
    }
}
