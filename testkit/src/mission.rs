//! The mission file that test fixtures write: typed sections, rendered to TOML text.
//!
//! [`Mission::new`] is the small mission of the unit tests (300 × 200 m at 25 m with a
//! 70.6° × 55.9° camera, a uniform prior, the target at (120, 90) m, the planner's usual
//! settings and the three vehicle stages); each caller changes the fields it needs and renders
//! the text with [`Mission::render`] (or [`Mission::write`]). Numbers are written as TOML numbers
//! (a float always with its point or exponent, e.g. `hover_s = 3.0`), strings quoted and
//! escaped, and an optional key or section only when it is set.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A whole mission file.
#[derive(Clone, Debug, PartialEq)]
pub struct Mission {
    /// `vehicle`: the vehicle id.
    pub vehicle: String,
    /// `[area]`.
    pub area: Area,
    /// `[prior]`.
    pub prior: Prior,
    /// `[world]`.
    pub world: World,
    /// `[camera]`.
    pub camera: Camera,
    /// `[detector]`.
    pub detector: Detector,
    /// `[planner]`.
    pub planner: Planner,
    /// `[output] dir`.
    pub output_dir: PathBuf,
    /// `[telemetry]`, when given.
    pub telemetry: Option<Telemetry>,
    /// `[autopilot]`, when given.
    pub autopilot: Option<Autopilot>,
    /// `[fleet]`, when given.
    pub fleet: Option<Fleet>,
    /// `[stages.<name>]`, in this order.
    pub stages: Vec<Stage>,
}

/// The `[area]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Area {
    /// `width_m`.
    pub width_m: f64,
    /// `height_m`.
    pub height_m: f64,
    /// `altitude_m`.
    pub altitude_m: f64,
    /// `fov_x_deg`.
    pub fov_x_deg: f64,
    /// `fov_y_deg`.
    pub fov_y_deg: f64,
    /// `overlap_x` and `overlap_y`, when given.
    pub overlap: Option<(f64, f64)>,
    /// `origin_lat_deg` and `origin_lon_deg`, when given.
    pub origin: Option<(f64, f64)>,
}

/// The `[prior]` table.
#[derive(Clone, Debug, PartialEq)]
pub enum Prior {
    /// `kind = "uniform"`.
    Uniform,
    /// `kind = "gaussian-mixture"` with its components and, when given, `uniform_weight`.
    GaussianMixture {
        /// `uniform_weight`, when given.
        uniform_weight: Option<f64>,
        /// `components`, one inline table each.
        components: Vec<Gaussian>,
    },
}

/// One component of a Gaussian-mixture prior.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian {
    /// `x_m`.
    pub x_m: f64,
    /// `y_m`.
    pub y_m: f64,
    /// `sigma_x_m`.
    pub sigma_x_m: f64,
    /// `sigma_y_m`.
    pub sigma_y_m: f64,
    /// `weight`.
    pub weight: f64,
}

/// The `[world]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// `target_x_m`.
    pub target_x_m: f64,
    /// `target_y_m`.
    pub target_y_m: f64,
    /// `seed`, when given.
    pub seed: Option<u64>,
}

/// The `[camera]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// `source` (`"sim"`, `"folder"`, `"gstreamer"`).
    pub source: String,
    /// `pipeline`, when given.
    pub pipeline: Option<String>,
    /// `target_frames`, when given.
    pub target_frames: Option<PathBuf>,
    /// `empty_frames`, when given.
    pub empty_frames: Option<PathBuf>,
    /// `folder`, when given.
    pub folder: Option<PathBuf>,
    /// `width`.
    pub width: u32,
    /// `height`.
    pub height: u32,
    /// `format` (`"gray8"`, `"rgb8"`).
    pub format: String,
    /// `camera_id`, when given.
    pub camera_id: Option<u32>,
    /// `time_scale`, when given.
    pub time_scale: Option<f64>,
    /// `tilt_deg`, when given.
    pub tilt_deg: Option<f64>,
}

/// The `[detector]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Detector {
    /// `model`.
    pub model: PathBuf,
    /// `threads`, when given.
    pub threads: Option<u32>,
}

/// The `[planner]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Planner {
    /// `kind`.
    pub kind: String,
    /// `speed_mps`.
    pub speed_mps: f64,
    /// `hover_s`.
    pub hover_s: f64,
    /// `false_alarm_delay_s`.
    pub false_alarm_delay_s: f64,
    /// `time_limit_s`.
    pub time_limit_s: f64,
    /// `energy_budget_j`.
    pub energy_budget_j: f64,
    /// `rerequest_ms`, when given.
    pub rerequest_ms: Option<u64>,
    /// `ground` (`"simulated"`, `"remote"`), when given.
    pub ground: Option<String>,
    /// `verdict_wait_ms`, when given.
    pub verdict_wait_ms: Option<u64>,
    /// `check` (`"every-positive"`, `"posterior"`), when given.
    pub check: Option<String>,
    /// `check_level`, when given.
    pub check_level: Option<f64>,
    /// `start_x_m` and `start_y_m`: where the vehicle starts, when given.
    pub start: Option<(f64, f64)>,
}

/// The `[telemetry]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Telemetry {
    /// `prefix`, when given.
    pub prefix: Option<String>,
    /// `listen`: zenoh endpoints.
    pub listen: Vec<String>,
    /// `connect`: zenoh endpoints, when not empty.
    pub connect: Vec<String>,
    /// `map_rate_hz`, when given.
    pub map_rate_hz: Option<f64>,
    /// `tls`, when given.
    pub tls: Option<Tls>,
}

/// The `[fleet]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Fleet {
    /// `search`: the search's id.
    pub search: String,
    /// `claim_ttl_s`, when given.
    pub claim_ttl_s: Option<f64>,
}

/// The `[autopilot]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Autopilot {
    /// `url`.
    pub url: String,
    /// `acceptance_radius_m`, when given.
    pub acceptance_radius_m: Option<f64>,
    /// `ack_timeout_ms`, when given.
    pub ack_timeout_ms: Option<u64>,
    /// `link_timeout_ms`, when given.
    pub link_timeout_ms: Option<u64>,
    /// `planner_timeout_ms`, when given.
    pub planner_timeout_ms: Option<u64>,
    /// `geofence`, when not empty: (latitude, longitude) corners.
    pub geofence: Vec<(f64, f64)>,
    /// `on_end` (`"hold"`, `"return-home"`), when given.
    pub on_end: Option<String>,
}

impl Autopilot {
    /// An autopilot at `url` with every other key left to its default.
    pub fn at(url: &str) -> Autopilot {
        Autopilot {
            url: url.to_owned(),
            acceptance_radius_m: None,
            ack_timeout_ms: None,
            link_timeout_ms: None,
            planner_timeout_ms: None,
            geofence: Vec::new(),
            on_end: None,
        }
    }
}

/// The `tls` inline table of `[telemetry]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tls {
    /// `root_ca`.
    pub root_ca: PathBuf,
    /// `cert`.
    pub cert: PathBuf,
    /// `key`.
    pub key: PathBuf,
}

/// One `[stages.<name>]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    /// The stage's name (`camera`, `detector`, `planner`, `telemetry`).
    pub name: String,
    /// `command`.
    pub command: PathBuf,
    /// `backoff_ms`, when given.
    pub backoff_ms: Option<u64>,
    /// `backoff_max_ms`, when given.
    pub backoff_max_ms: Option<u64>,
    /// `max_restarts`, when given.
    pub max_restarts: Option<u32>,
    /// `restart_window_s`, when given.
    pub restart_window_s: Option<f64>,
    /// `hang_timeout_ms`, when given.
    pub hang_timeout_ms: Option<u64>,
    /// `args`, when not empty.
    pub args: Vec<String>,
}

impl Mission {
    /// The small test mission for `vehicle`: [`Area::small`], a uniform prior, the target at
    /// (120, 90) m, [`Camera::sim`] on frame folders `target` and `empty`, model `m.onnx`,
    /// [`Planner::gain_rate`], output `out`, and the camera, detector and planner stages run
    /// as `camera-stage`, `detector-stage` and `planner-stage`.
    pub fn new(vehicle: &str) -> Mission {
        Mission {
            vehicle: vehicle.to_owned(),
            area: Area::small(),
            prior: Prior::Uniform,
            world: World {
                target_x_m: 120.0,
                target_y_m: 90.0,
                seed: None,
            },
            camera: Camera::sim("target", "empty"),
            detector: Detector {
                model: "m.onnx".into(),
                threads: None,
            },
            planner: Planner::gain_rate(),
            output_dir: "out".into(),
            telemetry: None,
            autopilot: None,
            fleet: None,
            stages: Stage::vehicle(None, None),
        }
    }

    /// Adds a stage, or replaces the one of the same name.
    pub fn set_stage(&mut self, stage: Stage) {
        match self.stages.iter_mut().find(|s| s.name == stage.name) {
            Some(s) => *s = stage,
            None => self.stages.push(stage),
        }
    }

    /// The mission file's text.
    pub fn render(&self) -> String {
        let mut t = String::new();
        line(&mut t, "vehicle", &string(&self.vehicle));
        let a = &self.area;
        t.push_str("[area]\n");
        line(&mut t, "width_m", &float(a.width_m));
        line(&mut t, "height_m", &float(a.height_m));
        line(&mut t, "altitude_m", &float(a.altitude_m));
        line(&mut t, "fov_x_deg", &float(a.fov_x_deg));
        line(&mut t, "fov_y_deg", &float(a.fov_y_deg));
        if let Some((x, y)) = a.overlap {
            line(&mut t, "overlap_x", &float(x));
            line(&mut t, "overlap_y", &float(y));
        }
        if let Some((lat, lon)) = a.origin {
            line(&mut t, "origin_lat_deg", &float(lat));
            line(&mut t, "origin_lon_deg", &float(lon));
        }
        t.push_str("[prior]\n");
        match &self.prior {
            Prior::Uniform => line(&mut t, "kind", &string("uniform")),
            Prior::GaussianMixture {
                uniform_weight,
                components,
            } => {
                line(&mut t, "kind", &string("gaussian-mixture"));
                if let Some(w) = uniform_weight {
                    line(&mut t, "uniform_weight", &float(*w));
                }
                let c: Vec<String> = components
                    .iter()
                    .map(|g| {
                        format!(
                            "{{ x_m = {}, y_m = {}, sigma_x_m = {}, sigma_y_m = {}, weight = {} }}",
                            float(g.x_m),
                            float(g.y_m),
                            float(g.sigma_x_m),
                            float(g.sigma_y_m),
                            float(g.weight)
                        )
                    })
                    .collect();
                line(&mut t, "components", &format!("[{}]", c.join(", ")));
            }
        }
        let w = &self.world;
        t.push_str("[world]\n");
        line(&mut t, "target_x_m", &float(w.target_x_m));
        line(&mut t, "target_y_m", &float(w.target_y_m));
        if let Some(seed) = w.seed {
            line(&mut t, "seed", &seed.to_string());
        }
        let c = &self.camera;
        t.push_str("[camera]\n");
        line(&mut t, "source", &string(&c.source));
        if let Some(p) = &c.pipeline {
            line(&mut t, "pipeline", &string(p));
        }
        for (key, path) in [
            ("target_frames", &c.target_frames),
            ("empty_frames", &c.empty_frames),
            ("folder", &c.folder),
        ] {
            if let Some(p) = path {
                line(&mut t, key, &path_string(p));
            }
        }
        line(&mut t, "width", &c.width.to_string());
        line(&mut t, "height", &c.height.to_string());
        line(&mut t, "format", &string(&c.format));
        if let Some(id) = c.camera_id {
            line(&mut t, "camera_id", &id.to_string());
        }
        if let Some(s) = c.time_scale {
            line(&mut t, "time_scale", &float(s));
        }
        if let Some(tilt) = c.tilt_deg {
            line(&mut t, "tilt_deg", &float(tilt));
        }
        t.push_str("[detector]\n");
        line(&mut t, "model", &path_string(&self.detector.model));
        if let Some(n) = self.detector.threads {
            line(&mut t, "threads", &n.to_string());
        }
        let p = &self.planner;
        t.push_str("[planner]\n");
        line(&mut t, "kind", &string(&p.kind));
        line(&mut t, "speed_mps", &float(p.speed_mps));
        line(&mut t, "hover_s", &float(p.hover_s));
        line(&mut t, "false_alarm_delay_s", &float(p.false_alarm_delay_s));
        line(&mut t, "time_limit_s", &float(p.time_limit_s));
        line(&mut t, "energy_budget_j", &float(p.energy_budget_j));
        if let Some(ms) = p.rerequest_ms {
            line(&mut t, "rerequest_ms", &ms.to_string());
        }
        if let Some(g) = &p.ground {
            line(&mut t, "ground", &string(g));
        }
        if let Some(ms) = p.verdict_wait_ms {
            line(&mut t, "verdict_wait_ms", &ms.to_string());
        }
        if let Some(check) = &p.check {
            line(&mut t, "check", &string(check));
        }
        if let Some(level) = p.check_level {
            line(&mut t, "check_level", &float(level));
        }
        if let Some((x, y)) = p.start {
            line(&mut t, "start_x_m", &float(x));
            line(&mut t, "start_y_m", &float(y));
        }
        t.push_str("[output]\n");
        line(&mut t, "dir", &path_string(&self.output_dir));
        if let Some(tm) = &self.telemetry {
            t.push_str("[telemetry]\n");
            if let Some(prefix) = &tm.prefix {
                line(&mut t, "prefix", &string(prefix));
            }
            let listen: Vec<String> = tm.listen.iter().map(|e| string(e)).collect();
            line(&mut t, "listen", &format!("[{}]", listen.join(", ")));
            if !tm.connect.is_empty() {
                let connect: Vec<String> = tm.connect.iter().map(|e| string(e)).collect();
                line(&mut t, "connect", &format!("[{}]", connect.join(", ")));
            }
            if let Some(hz) = tm.map_rate_hz {
                line(&mut t, "map_rate_hz", &float(hz));
            }
            if let Some(tls) = &tm.tls {
                let value = format!(
                    "{{ root_ca = {}, cert = {}, key = {} }}",
                    path_string(&tls.root_ca),
                    path_string(&tls.cert),
                    path_string(&tls.key)
                );
                line(&mut t, "tls", &value);
            }
        }
        if let Some(a) = &self.autopilot {
            render_autopilot(&mut t, a);
        }
        if let Some(f) = &self.fleet {
            t.push_str("[fleet]\n");
            line(&mut t, "search", &string(&f.search));
            if let Some(ttl) = f.claim_ttl_s {
                line(&mut t, "claim_ttl_s", &float(ttl));
            }
        }
        for s in &self.stages {
            let _ = writeln!(t, "[stages.{}]", s.name);
            line(&mut t, "command", &path_string(&s.command));
            if let Some(ms) = s.backoff_ms {
                line(&mut t, "backoff_ms", &ms.to_string());
            }
            if let Some(ms) = s.backoff_max_ms {
                line(&mut t, "backoff_max_ms", &ms.to_string());
            }
            if let Some(n) = s.max_restarts {
                line(&mut t, "max_restarts", &n.to_string());
            }
            if let Some(w) = s.restart_window_s {
                line(&mut t, "restart_window_s", &float(w));
            }
            if let Some(ms) = s.hang_timeout_ms {
                line(&mut t, "hang_timeout_ms", &ms.to_string());
            }
            if !s.args.is_empty() {
                let args: Vec<String> = s.args.iter().map(|a| format!("{a:?}")).collect();
                line(&mut t, "args", &format!("[{}]", args.join(", ")));
            }
        }
        t
    }

    /// Writes [`Mission::render`] to `path`.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, self.render())
    }
}

fn render_autopilot(t: &mut String, a: &Autopilot) {
    t.push_str("[autopilot]\n");
    line(t, "url", &string(&a.url));
    if let Some(r) = a.acceptance_radius_m {
        line(t, "acceptance_radius_m", &float(r));
    }
    for (key, ms) in [
        ("ack_timeout_ms", a.ack_timeout_ms),
        ("link_timeout_ms", a.link_timeout_ms),
        ("planner_timeout_ms", a.planner_timeout_ms),
    ] {
        if let Some(ms) = ms {
            line(t, key, &ms.to_string());
        }
    }
    if !a.geofence.is_empty() {
        let corners: Vec<String> = a
            .geofence
            .iter()
            .map(|(lat, lon)| format!("[{}, {}]", float(*lat), float(*lon)))
            .collect();
        line(t, "geofence", &format!("[{}]", corners.join(", ")));
    }
    if let Some(e) = &a.on_end {
        line(t, "on_end", &string(e));
    }
}

impl Area {
    /// 300 × 200 m at 25 m with a 70.6° × 55.9° camera: 9 × 8 cells of 35.4 × 26.5 m.
    pub fn small() -> Area {
        Area {
            width_m: 300.0,
            height_m: 200.0,
            altitude_m: 25.0,
            fov_x_deg: 70.6,
            fov_y_deg: 55.9,
            overlap: None,
            origin: None,
        }
    }

    /// `width_m` × `height_m` seen as the default mission sees it: its thermal camera
    /// (32.7° × 26.4°) at 60 m, 10 % overlap, the origin at 42.3868° N, 72.5301° W.
    pub fn thermal(width_m: f64, height_m: f64) -> Area {
        Area {
            width_m,
            height_m,
            altitude_m: 60.0,
            fov_x_deg: 32.7,
            fov_y_deg: 26.4,
            overlap: Some((0.1, 0.1)),
            origin: Some((42.3868, -72.5301)),
        }
    }
}

impl Camera {
    /// The simulated camera showing frames of `target_frames` over the target's cell and of
    /// `empty_frames` elsewhere, 640 × 512 gray.
    pub fn sim(target_frames: impl Into<PathBuf>, empty_frames: impl Into<PathBuf>) -> Camera {
        Camera {
            source: "sim".into(),
            pipeline: None,
            target_frames: Some(target_frames.into()),
            empty_frames: Some(empty_frames.into()),
            folder: None,
            width: 640,
            height: 512,
            format: "gray8".into(),
            camera_id: None,
            time_scale: None,
            tilt_deg: None,
        }
    }

    /// The live camera through GStreamer `pipeline`, 640 × 512 gray.
    pub fn gstreamer(pipeline: &str) -> Camera {
        Camera {
            source: "gstreamer".into(),
            pipeline: Some(pipeline.to_owned()),
            target_frames: None,
            empty_frames: None,
            ..Camera::sim("", "")
        }
    }
}

impl Planner {
    /// The gain-rate planner at 20 m/s, hovering 3 s, a false alarm costing 60 s, within
    /// 100,000 s and 5 × 10⁷ J.
    pub fn gain_rate() -> Planner {
        Planner {
            kind: "gain-rate".into(),
            speed_mps: 20.0,
            hover_s: 3.0,
            false_alarm_delay_s: 60.0,
            time_limit_s: 100_000.0,
            energy_budget_j: 5e7,
            rerequest_ms: None,
            ground: None,
            verdict_wait_ms: None,
            check: None,
            check_level: None,
            start: None,
        }
    }
}

impl Stage {
    /// The stage `name` run as `command`.
    pub fn new(name: &str, command: impl Into<PathBuf>) -> Stage {
        Stage {
            name: name.to_owned(),
            command: command.into(),
            backoff_ms: None,
            backoff_max_ms: None,
            max_restarts: None,
            restart_window_s: None,
            hang_timeout_ms: None,
            args: Vec::new(),
        }
    }

    /// The camera, detector and planner stages, run as `<bin>/<name>-stage` (just
    /// `<name>-stage` without `bin`), with `backoff_ms` when given.
    pub fn vehicle(bin: Option<&Path>, backoff_ms: Option<u64>) -> Vec<Stage> {
        ["camera", "detector", "planner"]
            .into_iter()
            .map(|name| {
                let program = format!("{name}-stage");
                Stage {
                    backoff_ms,
                    ..Stage::new(
                        name,
                        bin.map_or(program.clone().into(), |b| b.join(&program)),
                    )
                }
            })
            .collect()
    }
}

fn line(t: &mut String, key: &str, value: &str) {
    let _ = writeln!(t, "{key} = {value}");
}

/// A TOML float: always with its point or exponent (`3.0`, `5e-7`), `nan` and `inf` spelled
/// as TOML spells them.
fn float(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{x:?}")
    }
}

/// A TOML basic string.
fn string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn path_string(p: &Path) -> String {
    string(&p.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> toml::Table {
        text.parse().unwrap_or_else(|e| panic!("{e}\n{text}"))
    }

    #[test]
    fn the_small_mission_renders_as_valid_toml_with_its_values() {
        let text = Mission::new("t1").render();
        let t = parse(&text);
        assert_eq!(t["vehicle"].as_str(), Some("t1"));
        assert_eq!(t["area"]["fov_x_deg"].as_float(), Some(70.6));
        assert_eq!(t["planner"]["energy_budget_j"].as_float(), Some(5e7));
        assert_eq!(t["camera"]["width"].as_integer(), Some(640));
        assert_eq!(
            t["stages"]["planner"]["command"].as_str(),
            Some("planner-stage")
        );
        assert!(t["area"].get("overlap_x").is_none());
        assert!(t.get("telemetry").is_none());
        // Callers edit the text by key: floats keep their point, stages their two lines.
        for piece in [
            "hover_s = 3.0\n",
            "target_x_m = 120.0\n",
            "width = 640\n",
            "dir = \"out\"\n",
            "[stages.planner]\ncommand = \"planner-stage\"\n",
        ] {
            assert!(text.contains(piece), "{piece:?} in\n{text}");
        }
    }

    #[test]
    fn optional_keys_and_sections_appear_when_set() {
        let mut m = Mission::new("v");
        m.area = Area::thermal(2000.0, 31_680.0);
        m.prior = Prior::GaussianMixture {
            uniform_weight: Some(0.3),
            components: vec![Gaussian {
                x_m: 150.0,
                y_m: 125.0,
                sigma_x_m: 70.0,
                sigma_y_m: 60.0,
                weight: 1.0,
            }],
        };
        m.world.seed = Some(7);
        m.camera.folder = Some("folder".into());
        m.camera.camera_id = Some(3);
        m.camera.time_scale = Some(100.0);
        m.detector.threads = Some(1);
        m.planner.rerequest_ms = Some(400);
        m.planner.ground = Some("remote".into());
        m.planner.verdict_wait_ms = Some(60_000);
        m.telemetry = Some(Telemetry {
            connect: vec!["tls/127.0.0.1:7448".into()],
            prefix: Some("sar".into()),
            listen: vec!["tls/127.0.0.1:7447".into()],
            map_rate_hz: Some(20.0),
            tls: Some(Tls {
                root_ca: "/c/ca.pem".into(),
                cert: "/c/v.pem".into(),
                key: "/c/v.key".into(),
            }),
        });
        m.stages = Stage::vehicle(Some(Path::new("/bin dir")), Some(20));
        m.set_stage(Stage::new("telemetry", "telemetry-stage"));
        m.fleet = Some(Fleet {
            search: "valley".into(),
            claim_ttl_s: Some(20.0),
        });
        let t = parse(&m.render());
        assert_eq!(t["fleet"]["search"].as_str(), Some("valley"));
        assert_eq!(t["fleet"]["claim_ttl_s"].as_float(), Some(20.0));
        assert_eq!(
            t["telemetry"]["connect"][0].as_str(),
            Some("tls/127.0.0.1:7448")
        );
        assert_eq!(t["area"]["height_m"].as_float(), Some(31_680.0));
        assert_eq!(t["area"]["origin_lon_deg"].as_float(), Some(-72.5301));
        assert_eq!(t["prior"]["uniform_weight"].as_float(), Some(0.3));
        assert_eq!(
            t["prior"]["components"][0]["sigma_y_m"].as_float(),
            Some(60.0)
        );
        assert_eq!(t["world"]["seed"].as_integer(), Some(7));
        assert_eq!(t["camera"]["time_scale"].as_float(), Some(100.0));
        assert_eq!(t["planner"]["ground"].as_str(), Some("remote"));
        assert_eq!(t["telemetry"]["tls"]["key"].as_str(), Some("/c/v.key"));
        assert_eq!(
            t["stages"]["camera"]["command"].as_str(),
            Some("/bin dir/camera-stage")
        );
        assert_eq!(t["stages"]["planner"]["backoff_ms"].as_integer(), Some(20));
        assert_eq!(
            t["stages"]["telemetry"]["command"].as_str(),
            Some("telemetry-stage")
        );
    }

    #[test]
    fn strings_and_odd_floats_are_escaped_as_toml_wants() {
        let mut m = Mission::new("a\"b\\c");
        m.output_dir = "line\nbreak".into();
        m.planner.time_limit_s = f64::INFINITY;
        m.planner.energy_budget_j = 1e-7;
        let t = parse(&m.render());
        assert_eq!(t["vehicle"].as_str(), Some("a\"b\\c"));
        assert_eq!(t["output"]["dir"].as_str(), Some("line\nbreak"));
        assert_eq!(t["planner"]["time_limit_s"].as_float(), Some(f64::INFINITY));
        assert_eq!(t["planner"]["energy_budget_j"].as_float(), Some(1e-7));
    }
}
