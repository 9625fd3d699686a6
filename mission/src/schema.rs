//! The mission file (TOML) that `launch` reads and every stage reads its own part of: the
//! area, the prior, the simulated world, the camera, the detector, the planner, where results
//! go, and per stage its command and restart policy.
//!
//! [`MissionFile::load`] refuses a bad value before anything starts, naming the key and why.
//! Relative paths are taken relative to the mission file's folder.

use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A value in the mission file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The file could not be read.
    #[error("cannot read mission file {path}: {source}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("mission file {path}: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value is out of range or names something that does not exist.
    #[error("mission file {path}: `{key}` {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key, e.g. `camera.width`.
        key: String,
        /// Why it is refused.
        reason: String,
    },
}

/// The search area and the camera's footprint on it (see [`crate::grid`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AreaConfig {
    /// Extent east, metres.
    pub width_m: f64,
    /// Extent north, metres.
    pub height_m: f64,
    /// Flight altitude above ground, metres.
    pub altitude_m: f64,
    /// Camera field of view across x, degrees.
    pub fov_x_deg: f64,
    /// Camera field of view across y, degrees.
    pub fov_y_deg: f64,
    /// Overlap of neighbouring footprints along x, in [0, 1).
    #[serde(default)]
    pub overlap_x: f64,
    /// Overlap along y, in [0, 1).
    #[serde(default)]
    pub overlap_y: f64,
    /// WGS84 latitude of the area's south-west corner, degrees.
    pub origin_lat_deg: Option<f64>,
    /// WGS84 longitude of the south-west corner, degrees.
    pub origin_lon_deg: Option<f64>,
}

/// One Gaussian bump of a mixture prior, local metres.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaussianConfig {
    /// Mean east, metres.
    pub x_m: f64,
    /// Mean north, metres.
    pub y_m: f64,
    /// Standard deviation east, metres.
    pub sigma_x_m: f64,
    /// Standard deviation north, metres.
    pub sigma_y_m: f64,
    /// Correlation in (−1, 1).
    #[serde(default)]
    pub rho: f64,
    /// Relative weight.
    pub weight: f64,
}

/// Where the target is believed to be before the search.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PriorConfig {
    /// Every cell alike.
    Uniform,
    /// A mixture of Gaussians plus an optional uniform share.
    GaussianMixture {
        /// The bumps.
        components: Vec<GaussianConfig>,
        /// Share of the mass spread evenly, in [0, 1).
        #[serde(default)]
        uniform_weight: f64,
    },
    /// A PNG or CSV raster resampled to the grid.
    Raster {
        /// The raster file.
        path: PathBuf,
    },
}

/// The simulated world: where the target really is.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// The target, east of the origin, metres.
    pub target_x_m: f64,
    /// The target, north of the origin, metres.
    pub target_y_m: f64,
    /// Seed of the camera's frame choice (reproducible per cell and visit).
    #[serde(default)]
    pub seed: u64,
}

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraSource {
    /// Simulated flight over the world, showing real frames.
    Sim,
    /// A folder of images replayed in order.
    Folder,
    /// A live camera through a GStreamer pipeline (`camera.pipeline`).
    Gstreamer,
}

/// The pixel format the camera sends, as the mission file names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraFormat {
    /// 8-bit gray (a thermal camera's output).
    Gray8,
    /// 8-bit red, green, blue.
    Rgb8,
}

impl CameraFormat {
    /// The frame header's pixel format for this output.
    pub fn pixel_format(self) -> messages::PixelFormat {
        match self {
            Self::Gray8 => messages::PixelFormat::Gray8,
            Self::Rgb8 => messages::PixelFormat::Rgb8,
        }
    }
}

/// The camera stage.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// `sim`, `folder` or `gstreamer`.
    pub source: CameraSource,
    /// (sim) Frames that show the target, shown over the target's cell.
    #[serde(default)]
    pub target_frames: Option<PathBuf>,
    /// (sim) Frames of empty ground, shown everywhere else.
    #[serde(default)]
    pub empty_frames: Option<PathBuf>,
    /// (folder) The images to replay.
    #[serde(default)]
    pub folder: Option<PathBuf>,
    /// (gstreamer) The pipeline up to the camera's raw video, in `gst-launch-1.0` syntax
    /// (`v4l2src device=/dev/video0`, `videotestsrc`, `filesrc location=… ! decodebin`); the
    /// camera converts and scales it to the output size and format itself.
    #[serde(default)]
    pub pipeline: Option<String>,
    /// Output width in pixels (at most 3840).
    pub width: u32,
    /// Output height in pixels (at most 2160).
    pub height: u32,
    /// Output pixel format: `gray8` or `rgb8`.
    pub format: CameraFormat,
    /// Simulated-clock speed: 0 runs as fast as the loop allows, 1 in real time, 10 ten times
    /// faster than real time.
    #[serde(default)]
    pub time_scale: f64,
    /// Camera id written into each frame header.
    #[serde(default)]
    pub camera_id: u32,
    /// The camera's tilt forward from straight down, degrees (0 = nadir, the default), in
    /// [0, 80]: where a person seen in a frame lies on the ground.
    #[serde(default)]
    pub tilt_deg: f64,
}

/// The detector stage.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// The ONNX model; its card is beside it with the extension `.json`.
    pub model: PathBuf,
    /// ONNX Runtime threads.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Overlap of neighbouring tiles, in [0, 0.9].
    #[serde(default = "default_overlap")]
    pub tile_overlap: f64,
}

fn default_threads() -> usize {
    2
}
fn default_overlap() -> f64 {
    0.25
}

/// Who answers a positive detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GroundCheck {
    /// A simulated ground team answers from the simulated world after Δ_f.
    Simulated,
    /// The ground station answers through telemetry; without a word within
    /// `planner.verdict_wait_ms` the search goes on and the alert stays open.
    Remote,
}

/// When a look's detection calls the ground team to check the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CheckPolicy {
    /// The paper's: every positive look is checked at once, and a negative look enters the
    /// map as a yes/no at the card's threshold (e_d, e_f).
    #[default]
    EveryPositive,
    /// Every look enters the map with the likelihood ratio of its score (the card's validation
    /// score distributions); the ground team is called when the cell's posterior reaches
    /// `planner.check_level` (or the card's `planner.check_level`).
    Posterior,
}

/// Which planner flies, as the mission file names it.
#[derive(Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerChoice {
    /// Our gain-rate planner (beyond the paper).
    GainRate,
    /// The paper's windowing planner (Algorithm 1); needs `planner.window`.
    Windowing,
    /// The zigzag sweep.
    Zigzag,
    /// The paper's naive planner: the likeliest cell next.
    Naive,
    /// Lin & Goodrich (2014).
    LinGoodrich,
}

/// Shown as its name in the mission file (`"gain-rate"`), as the string it replaced was: the
/// planner's mission fingerprint digests this form, so journals of earlier versions resume.
impl std::fmt::Debug for PlannerChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.name())
    }
}

impl PlannerChoice {
    /// The name in the mission file.
    pub fn name(self) -> &'static str {
        match self {
            Self::GainRate => "gain-rate",
            Self::Windowing => "windowing",
            Self::Zigzag => "zigzag",
            Self::Naive => "naive",
            Self::LinGoodrich => "lin-goodrich",
        }
    }
}

/// The planner stage.
#[derive(Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// Planner: `gain-rate`, `windowing`, `zigzag`, `naive` or `lin-goodrich`.
    pub kind: PlannerChoice,
    /// Window W of the windowing planner.
    #[serde(default)]
    pub window: Option<usize>,
    /// Cruise speed, m/s.
    pub speed_mps: f64,
    /// Hover time per photo, seconds.
    pub hover_s: f64,
    /// Ground check time per positive detection (Δ_f), seconds.
    pub false_alarm_delay_s: f64,
    /// Mission clock limit, seconds.
    pub time_limit_s: f64,
    /// Propulsion energy budget, joules.
    pub energy_budget_j: f64,
    /// Wait this long for a detection before sending the waypoint again, milliseconds.
    #[serde(default = "default_rerequest")]
    pub rerequest_ms: u64,
    /// Who answers positive detections.
    #[serde(default = "default_ground")]
    pub ground: GroundCheck,
    /// (remote ground) How long the drone holds over a positive detection for the ground's
    /// word before it searches on, milliseconds of wall-clock time.
    #[serde(default = "default_verdict_wait")]
    pub verdict_wait_ms: u64,
    /// When a detection calls the ground team: `every-positive` (the paper's, the default) or
    /// `posterior`.
    #[serde(default)]
    pub check: CheckPolicy,
    /// (posterior) The cell posterior at which the ground team is called, in (0, 1); absent:
    /// the model card's `planner.check_level`, as `planner operating-point` chose it.
    #[serde(default)]
    pub check_level: Option<f64>,
    /// East of the area's origin where this vehicle starts, metres (with `start_y_m`; both
    /// absent: the area's bottom-left cell). Vehicles of a fleet start apart, each over the
    /// cell holding its own start.
    #[serde(default)]
    pub start_x_m: Option<f64>,
    /// North of the area's origin where this vehicle starts, metres (with `start_x_m`).
    #[serde(default)]
    pub start_y_m: Option<f64>,
}

/// Shown as a derived `Debug` would show it, except that the start keys appear only when
/// given: the planner's mission fingerprint digests this form, so the journals of missions
/// written before the keys existed resume.
impl std::fmt::Debug for PlannerConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut d = f.debug_struct("PlannerConfig");
        d.field("kind", &self.kind)
            .field("window", &self.window)
            .field("speed_mps", &self.speed_mps)
            .field("hover_s", &self.hover_s)
            .field("false_alarm_delay_s", &self.false_alarm_delay_s)
            .field("time_limit_s", &self.time_limit_s)
            .field("energy_budget_j", &self.energy_budget_j)
            .field("rerequest_ms", &self.rerequest_ms)
            .field("ground", &self.ground)
            .field("verdict_wait_ms", &self.verdict_wait_ms)
            .field("check", &self.check)
            .field("check_level", &self.check_level);
        if self.start_x_m.is_some() || self.start_y_m.is_some() {
            d.field("start_x_m", &self.start_x_m)
                .field("start_y_m", &self.start_y_m);
        }
        d.finish()
    }
}

fn default_rerequest() -> u64 {
    500
}
fn default_verdict_wait() -> u64 {
    30_000
}

/// TLS files of a zenoh session (PEM); mutual authentication: each side shows a certificate
/// signed by `root_ca` and checks the other's.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The certificate authority both sides trust.
    pub root_ca: PathBuf,
    /// This side's certificate.
    pub cert: PathBuf,
    /// This side's private key.
    pub key: PathBuf,
}

/// The telemetry stage: the bridge to the ground over zenoh.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// First component of every zenoh key (`<prefix>/<vehicle>/…`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Endpoints the vehicle listens on (e.g. `tcp/127.0.0.1:7447`, `tls/0.0.0.0:7447`).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints it connects to (a router, or a ground station that listens).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Most map deltas per second sent to the ground.
    #[serde(default = "default_map_rate")]
    pub map_rate_hz: f64,
    /// A command older than this when it arrives is refused as stale, seconds.
    #[serde(default = "default_command_ttl")]
    pub command_ttl_s: f64,
    /// TLS with mutual authentication; required for `tls/` endpoints.
    #[serde(default)]
    pub tls: Option<TlsConfig>,
    /// A zenoh access-control file (JSON5, zenoh's `access_control` section).
    #[serde(default)]
    pub access_control: Option<PathBuf>,
}

/// One search flown by several vehicles: the vehicles whose mission files name the same
/// `search` (and the same area and prior) share every look over the ground link, plan around
/// each other's claims, and stop together when one's find is confirmed (each then does what
/// its `autopilot.on_end` says).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    /// The search's id, the same in every vehicle's file (letters, digits, '-', '_').
    pub search: String,
    /// Another vehicle's claim lapses when nothing has been heard from it for this long, in
    /// seconds of this vehicle's mission clock: its cells are then searched by the others.
    #[serde(default = "default_claim_ttl")]
    pub claim_ttl_s: f64,
}

fn default_claim_ttl() -> f64 {
    60.0
}

impl FleetConfig {
    fn check(&self) -> Result<(), Bad> {
        messages::validate_vehicle_id(&self.search).map_err(|_| {
            Bad::new(
                "fleet.search",
                format!(
                    "{:?} is not a search id: use 1 to 64 letters, digits, '-' or '_'",
                    self.search
                ),
            )
        })?;
        positive("fleet.claim_ttl_s", self.claim_ttl_s)
    }
}

fn default_prefix() -> String {
    "sar".into()
}
fn default_map_rate() -> f64 {
    5.0
}
fn default_command_ttl() -> f64 {
    60.0
}
fn default_ground() -> GroundCheck {
    GroundCheck::Simulated
}

/// What the autopilot stage has the vehicle do when the search ends (target found and
/// confirmed, or the time or energy spent) or the ground aborts it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EndAction {
    /// Hold position (the autopilot's own hold or loiter mode); the pilot takes it from there.
    #[default]
    Hold,
    /// Return to the launch point (the autopilot's own RTL).
    ReturnHome,
}

/// The autopilot stage: the companion computer's MAVLink 2 link to the flight controller.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotConfig {
    /// Where the autopilot is, in the `mavlink` crate's address forms: `udpin:HOST:PORT`
    /// (listen, as for PX4 SITL's `udpin:0.0.0.0:14540`), `udpout:HOST:PORT`, `tcpout:HOST:PORT`,
    /// `tcpin:HOST:PORT` or `serial:DEVICE:BAUD` (`serial:/dev/ttyAMA0:921600`).
    pub url: String,
    /// The autopilot's MAVLink system id.
    #[serde(default = "default_target_system")]
    pub target_system: u8,
    /// The autopilot's MAVLink component id (1: the autopilot).
    #[serde(default = "default_target_component")]
    pub target_component: u8,
    /// This stage's own component id (191: MAV_COMP_ID_ONBOARD_COMPUTER).
    #[serde(default = "default_own_component")]
    pub own_component: u8,
    /// A waypoint counts as reached within this horizontal distance, metres.
    #[serde(default = "default_acceptance_radius")]
    pub acceptance_radius_m: f64,
    /// How long to wait for each answer of the mission protocol or a command, milliseconds.
    #[serde(default = "default_ack_timeout")]
    pub ack_timeout_ms: u64,
    /// How many times an unanswered request is sent again before it is reported as failed.
    #[serde(default = "default_retries")]
    pub retries: u32,
    /// Without an autopilot heartbeat for this long the link counts as lost, milliseconds.
    #[serde(default = "default_link_timeout")]
    pub link_timeout_ms: u64,
    /// Without a sign of the planner (a waypoint or its status) for this long, the stage hands
    /// control back and the vehicle holds, milliseconds.
    #[serde(default = "default_planner_timeout")]
    pub planner_timeout_ms: u64,
    /// A polygon of (latitude, longitude) in degrees that every waypoint must lie inside,
    /// beside the search area; empty: the search area alone.
    #[serde(default)]
    pub geofence: Vec<[f64; 2]>,
    /// What the vehicle does when the search ends.
    #[serde(default)]
    pub on_end: EndAction,
}

fn default_target_system() -> u8 {
    1
}
fn default_target_component() -> u8 {
    1
}
fn default_own_component() -> u8 {
    191
}
fn default_acceptance_radius() -> f64 {
    2.0
}
fn default_ack_timeout() -> u64 {
    1000
}
fn default_retries() -> u32 {
    3
}
fn default_link_timeout() -> u64 {
    3000
}
fn default_planner_timeout() -> u64 {
    20_000
}

/// The address forms [`AutopilotConfig::url`] accepts.
pub const AUTOPILOT_URL_FORMS: [&str; 5] = ["udpin:", "udpout:", "tcpin:", "tcpout:", "serial:"];

impl AutopilotConfig {
    fn check(&self) -> Result<(), Bad> {
        let Some(form) = AUTOPILOT_URL_FORMS
            .iter()
            .find(|f| self.url.starts_with(*f))
        else {
            return Err(Bad::new(
                "autopilot.url",
                format!(
                    "{:?} is not a MAVLink address: use one of {AUTOPILOT_URL_FORMS:?} \
                     (e.g. \"udpin:0.0.0.0:14540\" or \"serial:/dev/ttyAMA0:921600\")",
                    self.url
                ),
            ));
        };
        let rest = &self.url[form.len()..];
        let port_ok = rest.rsplit_once(':').is_some_and(|(host, port)| {
            !host.is_empty() && port.parse::<u32>().is_ok_and(|p| p > 0)
        });
        if !port_ok {
            let what = if *form == "serial:" {
                "DEVICE:BAUD"
            } else {
                "HOST:PORT"
            };
            return Err(Bad::new(
                "autopilot.url",
                format!("{:?} must read {form}{what}", self.url),
            ));
        }
        positive("autopilot.acceptance_radius_m", self.acceptance_radius_m)?;
        for (key, v) in [
            ("autopilot.ack_timeout_ms", self.ack_timeout_ms),
            ("autopilot.link_timeout_ms", self.link_timeout_ms),
            ("autopilot.planner_timeout_ms", self.planner_timeout_ms),
        ] {
            if v == 0 {
                return Err(Bad::new(key, "must be a positive number of milliseconds"));
            }
        }
        if !self.geofence.is_empty() && self.geofence.len() < 3 {
            return Err(Bad::new(
                "autopilot.geofence",
                format!("needs at least 3 corners, got {}", self.geofence.len()),
            ));
        }
        for (i, [lat, lon]) in self.geofence.iter().enumerate() {
            if !((-90.0..=90.0).contains(lat) && (-180.0..=180.0).contains(lon)) {
                return Err(Bad::new(
                    &format!("autopilot.geofence[{i}]"),
                    format!("({lat}, {lon}) is not a latitude and longitude in degrees"),
                ));
            }
        }
        Ok(())
    }
}

/// When launch restarts a stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never.
    Never,
    /// When it exits with an error or is killed by a signal.
    OnFailure,
    /// Whenever it exits before the mission ends.
    Always,
}

/// How the kernel shares the CPU between a stage and the others.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scheduling {
    /// The ordinary time-sharing policy, weighted by `nice`.
    #[default]
    Normal,
    /// Linux `SCHED_IDLE`: the stage runs only on a core no other stage wants, and yields it
    /// at once when one does. For best-effort stages (telemetry) on a vehicle whose loop keeps
    /// every core busy: a niced stage still takes its weighted share, an idle one takes none.
    Idle,
}

/// How launch runs one stage.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    /// The program: a path, or a name looked up beside `launch` and then on `PATH`.
    pub command: String,
    /// Arguments after the ones launch adds (`--mission FILE`).
    #[serde(default)]
    pub args: Vec<String>,
    /// When to restart it.
    #[serde(default = "default_restart")]
    pub restart: RestartPolicy,
    /// Whether the search needs it: a required stage that cannot be kept running ends the
    /// mission; one that is not (telemetry, by default) is reported and left down while the
    /// search goes on. Camera, detector, planner and autopilot are required unless it says
    /// otherwise, and the first three always.
    #[serde(default)]
    pub required: Option<bool>,
    /// Restarts allowed within any [`StageConfig::restart_window_s`] (systemd's
    /// `StartLimitBurst`); one more and the stage is given up.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// The window over which restarts are counted, seconds (systemd's
    /// `StartLimitIntervalSec`): a stage that ran well for a while gets its budget back.
    #[serde(default = "default_restart_window")]
    pub restart_window_s: f64,
    /// Delay before the first restart, milliseconds; doubled for each restart within the
    /// window.
    #[serde(default = "default_backoff")]
    pub backoff_ms: u64,
    /// Longest delay between restarts, milliseconds.
    #[serde(default = "default_backoff_max")]
    pub backoff_max_ms: u64,
    /// Scheduling niceness, 0 (as launch) to 19 (yields the CPU to every other stage): a
    /// best-effort stage such as telemetry runs niced so it never takes the loop's cores.
    #[serde(default)]
    pub nice: i32,
    /// The scheduling policy; under `idle`, `nice` has no effect.
    #[serde(default)]
    pub scheduling: Scheduling,
    /// How long the stage may send no heartbeat before launch kills it as hung and restarts
    /// it by its policy, milliseconds; 0 turns the watch off. A stage that has not yet sent
    /// its first heartbeat (it is starting) gets [`START_ALLOWANCE`] times as long.
    #[serde(default = "default_hang_timeout")]
    pub hang_timeout_ms: u64,
}

/// How many hang timeouts a starting stage gets before its first heartbeat (loading a model
/// or replaying a long journal takes longer than a loop turn).
pub const START_ALLOWANCE: u32 = 3;

impl StageConfig {
    /// Whether stage `name` is required (see [`StageConfig::required`]).
    pub fn is_required(&self, name: &str) -> bool {
        self.required
            .unwrap_or_else(|| !BEST_EFFORT_STAGES.contains(&name))
    }
}

fn default_restart() -> RestartPolicy {
    RestartPolicy::OnFailure
}
fn default_max_restarts() -> u32 {
    10
}
fn default_restart_window() -> f64 {
    120.0
}
fn default_hang_timeout() -> u64 {
    10_000
}
fn default_backoff() -> u64 {
    50
}
fn default_backoff_max() -> u64 {
    2000
}

/// Where a mission writes its journal and result.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// The folder; created if missing.
    pub dir: PathBuf,
}

impl OutputConfig {
    /// The planner's journal of applied observations.
    pub fn journal(&self) -> PathBuf {
        self.dir.join("journal.jsonl")
    }

    /// Where telemetry keeps the alerts the ground has not answered.
    pub fn alerts(&self) -> PathBuf {
        self.dir.join("alerts")
    }

    /// Where telemetry keeps this vehicle's own shared observations (a fleet's history).
    pub fn fleet(&self) -> PathBuf {
        self.dir.join("fleet")
    }

    /// The mission result written by the planner when the mission ends.
    pub fn result(&self) -> PathBuf {
        self.dir.join("result.json")
    }
}

/// `path` with `.` and `name/..` pairs taken out, without asking the file system (a path
/// may name a folder that does not exist yet).
fn lexically_normal(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// The stages every mission file names.
pub const STAGES: [&str; 3] = ["camera", "detector", "planner"];
/// The stages a mission file may add.
pub const OPTIONAL_STAGES: [&str; 2] = ["telemetry", "autopilot"];
/// The stages the search can go on without, unless the mission file says otherwise.
pub const BEST_EFFORT_STAGES: [&str; 1] = ["telemetry"];

/// How much the stages log; `RUST_LOG`, when set where `launch` runs, overrides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogLevel {
    /// Errors only.
    Error,
    /// Errors and warnings (refused input, re-requests, deferred checks).
    Warn,
    /// Also start, stop and mission events.
    #[default]
    Info,
    /// Also one line per frame.
    Debug,
    /// Everything.
    Trace,
}

impl LogLevel {
    /// The level as `RUST_LOG` names it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Error => "error",
            Self::Warn => "warn",
            Self::Info => "info",
            Self::Debug => "debug",
            Self::Trace => "trace",
        }
    }
}

/// A whole mission file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    /// Vehicle id: names the shared-memory services (letters, digits, '-', '_').
    pub vehicle: String,
    /// The search area.
    pub area: AreaConfig,
    /// The prior.
    pub prior: PriorConfig,
    /// The simulated world.
    pub world: WorldConfig,
    /// The camera stage.
    pub camera: CameraConfig,
    /// The detector stage.
    pub detector: DetectorConfig,
    /// The planner stage.
    pub planner: PlannerConfig,
    /// The bridge to the ground; required when `[stages.telemetry]` is given.
    #[serde(default)]
    pub telemetry: Option<TelemetryConfig>,
    /// The link to a real autopilot; required when `[stages.autopilot]` is given. Without it
    /// the camera flies its own simulated vehicle.
    #[serde(default)]
    pub autopilot: Option<AutopilotConfig>,
    /// One search with other vehicles; needs the telemetry stage, which carries the fleet's
    /// looks.
    #[serde(default)]
    pub fleet: Option<FleetConfig>,
    /// Outputs.
    pub output: OutputConfig,
    /// How launch runs each stage, by name.
    pub stages: BTreeMap<String, StageConfig>,
    /// How much the stages log (`info` when not given).
    #[serde(default)]
    pub log: LogLevel,
}

impl MissionFile {
    /// Reads, parses and checks `path`; relative paths in it become relative to its folder.
    pub fn load(path: &Path) -> Result<MissionFile, MissionError> {
        let text = std::fs::read_to_string(path).map_err(|source| MissionError::Unreadable {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks mission text that came from `path`.
    pub fn parse(text: &str, path: &Path) -> Result<MissionFile, MissionError> {
        let mut m: MissionFile = toml::from_str(text).map_err(|e| MissionError::Syntax {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        m.resolve_paths(base);
        m.validate(path)?;
        Ok(m)
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = lexically_normal(&base.join(&*p));
            }
        };
        if let PriorConfig::Raster { path } = &mut self.prior {
            fix(path);
        }
        for p in [
            &mut self.camera.target_frames,
            &mut self.camera.empty_frames,
            &mut self.camera.folder,
        ]
        .into_iter()
        .flatten()
        {
            fix(p);
        }
        fix(&mut self.detector.model);
        fix(&mut self.output.dir);
        if let Some(t) = &mut self.telemetry {
            if let Some(tls) = &mut t.tls {
                fix(&mut tls.root_ca);
                fix(&mut tls.cert);
                fix(&mut tls.key);
            }
            if let Some(acl) = &mut t.access_control {
                fix(acl);
            }
        }
    }

    /// The stages launch runs, in start order: the required [`STAGES`], then telemetry when
    /// the mission file has a `[stages.telemetry]`.
    pub fn stage_names(&self) -> Vec<&'static str> {
        let mut names = STAGES.to_vec();
        names.extend(
            OPTIONAL_STAGES
                .into_iter()
                .filter(|n| self.stages.contains_key(*n)),
        );
        names
    }

    /// Bytes of one output frame.
    pub fn frame_bytes(&self) -> usize {
        let bpp = self.camera.format.pixel_format().bytes_per_pixel();
        self.camera.width as usize * self.camera.height as usize * bpp
    }

    /// Checks every section, in file order, and names the first bad key.
    fn validate(&self, path: &Path) -> Result<(), MissionError> {
        let at = |b: Bad| b.at(path);
        messages::validate_vehicle_id(&self.vehicle)
            .map_err(|e| at(Bad::new("vehicle", e.to_string())))?;
        self.area.check().map_err(at)?;
        // The cell count, before anything is allocated for it.
        if let Err(e @ crate::grid::GridError::TooLarge { .. }) = self.grid() {
            return Err(at(Bad::new("area", e.to_string())));
        }
        self.prior.check().map_err(at)?;
        self.world.check(&self.area).map_err(at)?;
        self.camera.check().map_err(at)?;
        self.detector.check().map_err(at)?;
        self.planner.check(&self.area).map_err(at)?;
        self.check_stages_present().map_err(at)?;
        self.check_ground(path)?;
        self.check_fleet().map_err(at)?;
        self.check_autopilot().map_err(at)?;
        self.check_stage_entries().map_err(at)
    }

    fn check_stages_present(&self) -> Result<(), Bad> {
        for name in STAGES {
            if !self.stages.contains_key(name) {
                return Err(Bad::new(
                    &format!("stages.{name}"),
                    "is missing: every stage needs a command",
                ));
            }
        }
        Ok(())
    }

    /// Who answers detections, and the telemetry section that carries a remote ground's word.
    fn check_ground(&self, path: &Path) -> Result<(), MissionError> {
        let p = &self.planner;
        if let Some(level) = p.check_level {
            if !(level > 0.0 && level < 1.0) {
                return Err(Bad::new(
                    "planner.check_level",
                    format!("must lie in (0, 1), got {level}"),
                )
                .at(path));
            }
            if p.check != CheckPolicy::Posterior {
                return Err(Bad::new(
                    "planner.check_level",
                    "is only used with `check = \"posterior\"`",
                )
                .at(path));
            }
        }
        if p.ground == GroundCheck::Remote && p.verdict_wait_ms == 0 {
            return Err(Bad::new(
                "planner.verdict_wait_ms",
                "must be positive with a remote ground",
            )
            .at(path));
        }
        match (&self.telemetry, self.stages.contains_key("telemetry")) {
            (Some(t), true) => t.check().map_err(|b| b.at(path)),
            (None, true) => Err(Bad::new(
                "telemetry",
                "is missing: `[stages.telemetry]` needs a `[telemetry]` section",
            )
            .at(path)),
            (_, false) if p.ground == GroundCheck::Remote => Err(Bad::new(
                "planner.ground",
                "is \"remote\", but no telemetry stage carries the ground's word: add `[stages.telemetry]`",
            )
            .at(path)),
            (_, false) => Ok(()),
        }
    }

    /// The fleet section and the telemetry stage that carries the fleet's looks.
    fn check_fleet(&self) -> Result<(), Bad> {
        let Some(fleet) = &self.fleet else {
            return Ok(());
        };
        fleet.check()?;
        if !self.stages.contains_key("telemetry") {
            return Err(Bad::new(
                "fleet",
                "needs `[stages.telemetry]`: the fleet's looks travel over the ground link",
            ));
        }
        Ok(())
    }

    /// The autopilot section, the stage that speaks it, and the geographic origin its
    /// positions need.
    fn check_autopilot(&self) -> Result<(), Bad> {
        match (&self.autopilot, self.stages.contains_key("autopilot")) {
            (Some(a), true) => {
                a.check()?;
                if self.area.origin_lat_deg.is_none() {
                    return Err(Bad::new(
                        "area.origin_lat_deg",
                        "is required with an autopilot: its positions are latitude and longitude",
                    ));
                }
                Ok(())
            }
            (None, true) => Err(Bad::new(
                "autopilot",
                "is missing: `[stages.autopilot]` needs an `[autopilot]` section",
            )),
            (Some(_), false) => Err(Bad::new(
                "stages.autopilot",
                "is missing: the `[autopilot]` section needs a stage to speak to it",
            )),
            (None, false) => Ok(()),
        }
    }

    fn check_stage_entries(&self) -> Result<(), Bad> {
        for (name, s) in &self.stages {
            if !STAGES.contains(&name.as_str()) && !OPTIONAL_STAGES.contains(&name.as_str()) {
                return Err(Bad::new(
                    &format!("stages.{name}"),
                    format!(
                        "is not a stage; the stages are {STAGES:?} and optionally {OPTIONAL_STAGES:?}"
                    ),
                ));
            }
            if s.command.trim().is_empty() {
                return Err(Bad::new(&format!("stages.{name}.command"), "is empty"));
            }
            if !(0..=19).contains(&s.nice) {
                return Err(Bad::new(
                    &format!("stages.{name}.nice"),
                    format!("must lie in 0..=19, got {}", s.nice),
                ));
            }
            if s.required == Some(false) && STAGES.contains(&name.as_str()) {
                return Err(Bad::new(
                    &format!("stages.{name}.required"),
                    "cannot be false: the search cannot go on without this stage",
                ));
            }
            if !(s.restart_window_s.is_finite() && s.restart_window_s > 0.0) {
                return Err(Bad::new(
                    &format!("stages.{name}.restart_window_s"),
                    format!(
                        "must be a positive number of seconds, got {}",
                        s.restart_window_s
                    ),
                ));
            }
            if s.backoff_max_ms < s.backoff_ms {
                return Err(Bad::new(
                    &format!("stages.{name}.backoff_max_ms"),
                    format!("must be at least backoff_ms ({})", s.backoff_ms),
                ));
            }
        }
        Ok(())
    }
}

/// A bad value: its key and why, before the file is known.
struct Bad {
    key: String,
    reason: String,
}

impl Bad {
    fn new(key: &str, reason: impl Into<String>) -> Bad {
        Bad {
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    fn at(self, path: &Path) -> MissionError {
        MissionError::Invalid {
            path: path.to_owned(),
            key: self.key,
            reason: self.reason,
        }
    }
}

fn positive(key: &str, v: f64) -> Result<(), Bad> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Bad::new(key, format!("must be a positive number, got {v}")))
    }
}

fn folder(key: &str, p: &Option<PathBuf>) -> Result<(), Bad> {
    match p {
        Some(p) if p.is_dir() => Ok(()),
        Some(p) => Err(Bad::new(
            key,
            format!("names {} which is not a folder", p.display()),
        )),
        None => Err(Bad::new(key, "is required for this camera source")),
    }
}

impl AreaConfig {
    fn check(&self) -> Result<(), Bad> {
        positive("area.width_m", self.width_m)?;
        positive("area.height_m", self.height_m)?;
        positive("area.altitude_m", self.altitude_m)?;
        for (key, v) in [
            ("area.fov_x_deg", self.fov_x_deg),
            ("area.fov_y_deg", self.fov_y_deg),
        ] {
            if !(v > 0.0 && v < 180.0) {
                return Err(Bad::new(
                    key,
                    format!("must lie in (0, 180) degrees, got {v}"),
                ));
            }
        }
        for (key, v) in [
            ("area.overlap_x", self.overlap_x),
            ("area.overlap_y", self.overlap_y),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(Bad::new(key, format!("must lie in [0, 1), got {v}")));
            }
        }
        match (self.origin_lat_deg, self.origin_lon_deg) {
            (None, None) => Ok(()),
            (Some(lat), Some(lon)) => {
                if !(-90.0..=90.0).contains(&lat) {
                    return Err(Bad::new(
                        "area.origin_lat_deg",
                        format!("must lie in [-90, 90], got {lat}"),
                    ));
                }
                if !(-180.0..=180.0).contains(&lon) {
                    return Err(Bad::new(
                        "area.origin_lon_deg",
                        format!("must lie in [-180, 180], got {lon}"),
                    ));
                }
                Ok(())
            }
            _ => Err(Bad::new(
                "area.origin_lat_deg",
                "and `area.origin_lon_deg` must be given together",
            )),
        }
    }
}

impl PriorConfig {
    fn check(&self) -> Result<(), Bad> {
        match self {
            PriorConfig::Uniform => Ok(()),
            PriorConfig::GaussianMixture {
                components,
                uniform_weight,
            } => {
                if components.is_empty() {
                    return Err(Bad::new(
                        "prior.components",
                        "must hold at least one component",
                    ));
                }
                if !(0.0..1.0).contains(uniform_weight) {
                    return Err(Bad::new(
                        "prior.uniform_weight",
                        format!("must lie in [0, 1), got {uniform_weight}"),
                    ));
                }
                for (i, c) in components.iter().enumerate() {
                    let key = |f: &str| format!("prior.components[{i}].{f}");
                    positive(&key("sigma_x_m"), c.sigma_x_m)?;
                    positive(&key("sigma_y_m"), c.sigma_y_m)?;
                    positive(&key("weight"), c.weight)?;
                    if !c.x_m.is_finite() || !c.y_m.is_finite() {
                        return Err(Bad::new(&key("x_m"), "and y_m must be finite"));
                    }
                    if !(c.rho > -1.0 && c.rho < 1.0) {
                        return Err(Bad::new(
                            &key("rho"),
                            format!("must lie in (-1, 1), got {}", c.rho),
                        ));
                    }
                }
                Ok(())
            }
            PriorConfig::Raster { path: p } if !p.is_file() => Err(Bad::new(
                "prior.path",
                format!("names {} which is not a file", p.display()),
            )),
            PriorConfig::Raster { .. } => Ok(()),
        }
    }
}

impl WorldConfig {
    fn check(&self, area: &AreaConfig) -> Result<(), Bad> {
        if !(self.target_x_m >= 0.0 && self.target_x_m <= area.width_m) {
            return Err(Bad::new(
                "world.target_x_m",
                format!(
                    "must lie in the area, [0, {}] m, got {}",
                    area.width_m, self.target_x_m
                ),
            ));
        }
        if !(self.target_y_m >= 0.0 && self.target_y_m <= area.height_m) {
            return Err(Bad::new(
                "world.target_y_m",
                format!(
                    "must lie in the area, [0, {}] m, got {}",
                    area.height_m, self.target_y_m
                ),
            ));
        }
        Ok(())
    }
}

impl CameraConfig {
    fn check(&self) -> Result<(), Bad> {
        if self.width == 0 || self.width > 3840 {
            return Err(Bad::new(
                "camera.width",
                format!("must lie in 1..=3840 pixels, got {}", self.width),
            ));
        }
        if self.height == 0 || self.height > 2160 {
            return Err(Bad::new(
                "camera.height",
                format!("must lie in 1..=2160 pixels, got {}", self.height),
            ));
        }
        if !(0.0..=80.0).contains(&self.tilt_deg) {
            return Err(Bad::new(
                "camera.tilt_deg",
                format!(
                    "must lie in [0, 80] degrees forward from straight down, got {}",
                    self.tilt_deg
                ),
            ));
        }
        if !(self.time_scale.is_finite() && self.time_scale >= 0.0) {
            return Err(Bad::new(
                "camera.time_scale",
                format!(
                    "must be 0 (as fast as possible) or a positive multiple of real time, got {}",
                    self.time_scale
                ),
            ));
        }
        match self.source {
            CameraSource::Sim => {
                folder("camera.target_frames", &self.target_frames)?;
                folder("camera.empty_frames", &self.empty_frames)
            }
            CameraSource::Folder => folder("camera.folder", &self.folder),
            CameraSource::Gstreamer => match &self.pipeline {
                Some(p) if !p.trim().is_empty() => Ok(()),
                Some(_) => Err(Bad::new("camera.pipeline", "is empty")),
                None => Err(Bad::new(
                    "camera.pipeline",
                    "is required for the gstreamer camera source",
                )),
            },
        }
    }
}

impl DetectorConfig {
    fn check(&self) -> Result<(), Bad> {
        if !self.model.is_file() {
            return Err(Bad::new(
                "detector.model",
                format!("names {} which is not a file", self.model.display()),
            ));
        }
        if !self.model.with_extension("json").is_file() {
            return Err(Bad::new(
                "detector.model",
                format!(
                    "has no model card {}",
                    self.model.with_extension("json").display()
                ),
            ));
        }
        if self.threads == 0 || self.threads > 64 {
            return Err(Bad::new(
                "detector.threads",
                format!("must lie in 1..=64, got {}", self.threads),
            ));
        }
        if !(0.0..=0.9).contains(&self.tile_overlap) {
            return Err(Bad::new(
                "detector.tile_overlap",
                format!("must lie in [0, 0.9], got {}", self.tile_overlap),
            ));
        }
        Ok(())
    }
}

impl PlannerConfig {
    fn check(&self, area: &AreaConfig) -> Result<(), Bad> {
        match (self.kind, self.window) {
            (PlannerChoice::Windowing, None) => {
                return Err(Bad::new(
                    "planner.window",
                    "is required for the windowing planner",
                ));
            }
            (PlannerChoice::Windowing, Some(0)) => {
                return Err(Bad::new("planner.window", "must be at least 1"));
            }
            (PlannerChoice::Windowing, _) | (_, None) => {}
            (_, Some(_)) => {
                return Err(Bad::new(
                    "planner.window",
                    "applies only to the windowing planner",
                ));
            }
        }
        positive("planner.speed_mps", self.speed_mps)?;
        positive("planner.time_limit_s", self.time_limit_s)?;
        positive("planner.energy_budget_j", self.energy_budget_j)?;
        for (key, v) in [
            ("planner.hover_s", self.hover_s),
            ("planner.false_alarm_delay_s", self.false_alarm_delay_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Bad::new(key, format!("must be zero or positive, got {v}")));
            }
        }
        if self.rerequest_ms < 50 {
            return Err(Bad::new(
                "planner.rerequest_ms",
                format!("must be at least 50 ms, got {}", self.rerequest_ms),
            ));
        }
        self.check_start(area)
    }

    /// The optional start: both keys or neither, inside the area.
    fn check_start(&self, area: &AreaConfig) -> Result<(), Bad> {
        let (x, y) = match (self.start_x_m, self.start_y_m) {
            (None, None) => return Ok(()),
            (Some(x), Some(y)) => (x, y),
            (Some(_), None) => {
                return Err(Bad::new(
                    "planner.start_y_m",
                    "is missing: `planner.start_x_m` and `planner.start_y_m` go together",
                ));
            }
            (None, Some(_)) => {
                return Err(Bad::new(
                    "planner.start_x_m",
                    "is missing: `planner.start_x_m` and `planner.start_y_m` go together",
                ));
            }
        };
        for (key, v, side) in [
            ("planner.start_x_m", x, area.width_m),
            ("planner.start_y_m", y, area.height_m),
        ] {
            if !(v >= 0.0 && v <= side) {
                return Err(Bad::new(
                    key,
                    format!("must lie in the area, [0, {side}] m, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

impl TelemetryConfig {
    fn check(&self) -> Result<(), Bad> {
        let t = self;
        let bad = |key: &str, reason: String| Bad::new(&format!("telemetry.{key}"), reason);
        let key_chunk = |c: &str| {
            !c.is_empty()
                && c.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        };
        if !t.prefix.split('/').all(key_chunk) {
            return Err(bad(
                "prefix",
                format!(
                    "{:?} is not a zenoh key prefix: use letters, digits, '-', '_' and '/' between parts",
                    t.prefix
                ),
            ));
        }
        if t.listen.is_empty() && t.connect.is_empty() {
            return Err(bad(
                "listen",
                "and `telemetry.connect` are both empty: the vehicle could reach no ground station"
                    .into(),
            ));
        }
        for (key, list) in [("listen", &t.listen), ("connect", &t.connect)] {
            for (i, e) in list.iter().enumerate() {
                let Some((proto, addr)) = e.split_once('/') else {
                    return Err(bad(
                        &format!("{key}[{i}]"),
                        format!("{e:?} is not an endpoint like \"tcp/127.0.0.1:7447\""),
                    ));
                };
                if !matches!(proto, "tcp" | "tls") || addr.is_empty() {
                    return Err(bad(
                        &format!("{key}[{i}]"),
                        format!("{e:?}: the vehicle speaks tcp/ or tls/ endpoints"),
                    ));
                }
                if proto == "tls" && t.tls.is_none() {
                    return Err(bad(
                        &format!("{key}[{i}]"),
                        format!("{e:?} is a TLS endpoint, but `telemetry.tls` is not given"),
                    ));
                }
            }
        }
        if !(t.map_rate_hz.is_finite() && t.map_rate_hz > 0.0 && t.map_rate_hz <= 100.0) {
            return Err(bad(
                "map_rate_hz",
                format!("must lie in (0, 100], got {}", t.map_rate_hz),
            ));
        }
        if !(t.command_ttl_s.is_finite() && t.command_ttl_s > 0.0) {
            return Err(bad(
                "command_ttl_s",
                format!("must be a positive number, got {}", t.command_ttl_s),
            ));
        }
        if let Some(tls) = &t.tls {
            for (key, file) in [
                ("tls.root_ca", &tls.root_ca),
                ("tls.cert", &tls.cert),
                ("tls.key", &tls.key),
            ] {
                if !file.is_file() {
                    return Err(bad(key, format!("{} is not a file", file.display())));
                }
            }
        }
        if let Some(acl) = &t.access_control {
            if !acl.is_file() {
                return Err(bad(
                    "access_control",
                    format!("{} is not a file", acl.display()),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use testkit::mission::{Camera, Gaussian, Mission, Prior};

    /// A valid mission whose model, card and frame folders are made in a fresh folder.
    fn valid() -> String {
        let dir = std::env::temp_dir().join(format!("mission-test-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("frames")).expect("temp folder");
        std::fs::write(dir.join("m.onnx"), b"x").expect("model");
        std::fs::write(dir.join("m.json"), b"{}").expect("card");
        let mut m = Mission::new("t1");
        m.prior = Prior::GaussianMixture {
            uniform_weight: None,
            components: vec![Gaussian {
                x_m: 100.0,
                y_m: 100.0,
                sigma_x_m: 50.0,
                sigma_y_m: 50.0,
                weight: 1.0,
            }],
        };
        m.camera = Camera::sim(dir.join("frames"), dir.join("frames"));
        m.detector.model = dir.join("m.onnx");
        m.render()
    }

    #[test]
    fn accepts_a_valid_file_and_resolves_relative_paths() {
        let text = valid().replace("dir = \"out\"", "dir = \"../x/./out\"");
        let m = MissionFile::parse(&text, Path::new("/base/m.toml")).expect("valid");
        assert_eq!(m.output.dir, Path::new("/x/out"));
        assert_eq!(m.frame_bytes(), 640 * 512);
        assert_eq!(m.stages["camera"].restart, RestartPolicy::OnFailure);
    }

    #[test]
    fn telemetry_is_optional_by_default_and_the_search_stages_cannot_be() {
        let stage = "\n[stages.telemetry]\ncommand = \"telemetry-stage\"\n";
        let text = valid() + "\n[telemetry]\nlisten = [\"tcp/127.0.0.1:7447\"]\n" + stage;
        let m = MissionFile::parse(&text, Path::new("m.toml")).expect("valid");
        assert!(m.stages["camera"].is_required("camera"));
        assert!(!m.stages["telemetry"].is_required("telemetry"));
        assert_eq!(m.stages["telemetry"].restart_window_s, 120.0);
        let text = valid().replace(
            "[stages.detector]\ncommand = \"detector-stage\"",
            "[stages.detector]\ncommand = \"detector-stage\"\nrequired = false",
        );
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`stages.detector.required` cannot be false"),
            "{e}"
        );
    }

    #[test]
    fn a_fleet_needs_a_search_id_and_the_telemetry_stage() {
        let telemetry = "\n[telemetry]\nlisten = [\"tcp/127.0.0.1:7447\"]\n\n[stages.telemetry]\ncommand = \"telemetry-stage\"\n";
        let fleet = "\n[fleet]\nsearch = \"valley-1\"\n";
        let m =
            MissionFile::parse(&(valid() + fleet + telemetry), Path::new("m.toml")).expect("valid");
        let f = m.fleet.expect("a fleet");
        assert_eq!((f.search.as_str(), f.claim_ttl_s), ("valley-1", 60.0));
        let e = MissionFile::parse(&(valid() + fleet), Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string().contains("`fleet` needs `[stages.telemetry]`"),
            "{e}"
        );
        let bad = fleet.replace("valley-1", "valley 1");
        let e = MissionFile::parse(&(valid() + &bad + telemetry), Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`fleet.search` \"valley 1\" is not a search id"),
            "{e}"
        );
        let bad = format!("{fleet}claim_ttl_s = 0\n");
        let e = MissionFile::parse(&(valid() + &bad + telemetry), Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`fleet.claim_ttl_s` must be a positive"),
            "{e}"
        );
    }

    #[test]
    fn vehicles_of_one_search_share_its_fingerprint_and_other_maps_do_not() {
        let telemetry = "\n[telemetry]\nlisten = [\"tcp/127.0.0.1:7447\"]\n\n[stages.telemetry]\ncommand = \"telemetry-stage\"\n";
        let fp = |text: String| {
            MissionFile::parse(&text, Path::new("m.toml"))
                .expect("valid")
                .search_fingerprint()
                .expect("readable")
        };
        let fleet = |search: &str| format!("\n[fleet]\nsearch = \"{search}\"\n{telemetry}");
        assert_eq!(fp(valid()), None, "alone");
        let a = fp(valid() + &fleet("s1"));
        assert!(a.is_some());
        let other_vehicle = valid().replacen("vehicle = \"t1\"", "vehicle = \"t2\"", 1);
        assert_ne!(other_vehicle, valid());
        assert_eq!(fp(other_vehicle + &fleet("s1")), a);
        assert_ne!(fp(valid() + &fleet("s2")), a);
        let other_prior = valid().replacen("x_m = 100.0", "x_m = 101.0", 1);
        assert_ne!(other_prior, valid());
        assert_ne!(fp(other_prior + &fleet("s1")), a);
    }

    #[test]
    fn refuses_a_missing_model_by_key() {
        let text = valid().replace("m.onnx", "missing.onnx");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("`detector.model` names"), "{e}");
    }

    #[test]
    fn names_the_key_of_a_bad_value() {
        let text = valid().replace("width = 640", "width = 5000");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`camera.width` must lie in 1..=3840"),
            "{e}"
        );
        let text = valid().replace("target_x_m = 120.0", "target_x_m = 900.0");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`world.target_x_m` must lie in the area"),
            "{e}"
        );
        let text = valid().replace("[stages.planner]\ncommand = \"planner-stage\"", "");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("`stages.planner` is missing"), "{e}");
    }

    #[test]
    fn refuses_unknown_keys_with_their_line() {
        let text = valid().replace("hover_s = 3.0", "hover_s = 3.0\nhovr = 1");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("hovr") && s.contains("line"), "{s}");
    }

    #[test]
    fn a_telemetry_stage_needs_its_section_and_usable_endpoints() {
        let stage = "\n[stages.telemetry]\ncommand = \"telemetry-stage\"\n";
        let section = |body: &str| format!("\n[telemetry]\n{body}\n");
        let parse = |text: String| MissionFile::parse(&text, Path::new("m.toml"));
        let e = parse(valid() + stage).unwrap_err();
        assert!(e.to_string().contains("`telemetry` is missing"), "{e}");
        let e = parse(valid() + &section("listen = []") + stage).unwrap_err();
        assert!(e.to_string().contains("`telemetry.listen`"), "{e}");
        let e = parse(valid() + &section("listen = [\"udp/1.2.3.4:1\"]") + stage).unwrap_err();
        assert!(e.to_string().contains("`telemetry.listen[0]`"), "{e}");
        let e = parse(valid() + &section("listen = [\"tls/127.0.0.1:7447\"]") + stage).unwrap_err();
        assert!(
            e.to_string().contains("`telemetry.tls` is not given"),
            "{e}"
        );
        let e = parse(
            valid() + &section("listen = [\"tcp/127.0.0.1:7447\"]\nprefix = \"a//b\"") + stage,
        )
        .unwrap_err();
        assert!(e.to_string().contains("`telemetry.prefix`"), "{e}");
        let m =
            parse(valid() + &section("listen = [\"tcp/127.0.0.1:7447\"]") + stage).expect("valid");
        assert_eq!(
            m.stage_names(),
            ["camera", "detector", "planner", "telemetry"]
        );
        assert_eq!(m.telemetry.expect("section").prefix, "sar");
    }

    #[test]
    fn a_start_needs_both_keys_inside_the_area() {
        let with = |keys: &str| valid().replace("hover_s = 3.0", &format!("hover_s = 3.0\n{keys}"));
        let parse = |text: String| MissionFile::parse(&text, Path::new("m.toml"));
        let m = parse(with("start_x_m = 250.0\nstart_y_m = 20.5")).expect("valid");
        assert_eq!(
            (m.planner.start_x_m, m.planner.start_y_m),
            (Some(250.0), Some(20.5))
        );
        assert!(format!("{:?}", m.planner).contains("start_x_m: Some(250.0)"));
        let m = parse(valid()).expect("valid");
        assert_eq!((m.planner.start_x_m, m.planner.start_y_m), (None, None));
        assert!(
            !format!("{:?}", m.planner).contains("start_x_m"),
            "the fingerprint's form"
        );
        let e = parse(with("start_x_m = 10.0")).unwrap_err();
        assert!(
            e.to_string().contains("`planner.start_y_m` is missing"),
            "{e}"
        );
        let e = parse(with("start_y_m = 10.0")).unwrap_err();
        assert!(
            e.to_string().contains("`planner.start_x_m` is missing"),
            "{e}"
        );
        let e = parse(with("start_x_m = 301.0\nstart_y_m = 10.0")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`planner.start_x_m` must lie in the area, [0, 300] m, got 301"),
            "{e}"
        );
        let e = parse(with("start_x_m = 10.0\nstart_y_m = nan")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`planner.start_y_m` must lie in the area"),
            "{e}"
        );
    }

    #[test]
    fn a_remote_ground_needs_a_telemetry_stage() {
        let text = valid().replace("hover_s = 3.0", "hover_s = 3.0\nground = \"remote\"");
        let e = MissionFile::parse(&text, Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("`planner.ground`"), "{e}");
    }
}
