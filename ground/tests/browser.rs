//! The ground station's map page in a real headless Chromium: the heat-map layer's pixels
//! against the fleet's data in the linear and log colour scales (row 0 south), the scale bar
//! against the grid's metres as drawn, zoom, the layers and their legend, the basemap from a
//! small generated MBTiles file, an ended mission, the two-step Confirm and the notice that
//! follows the vehicle's reply, a search flown by two vehicles (each in its colour with its
//! claimed cells, the fleet map, alerts naming their vehicle, a command to both and their
//! answers, a claim gone when its vehicle is quiet), and the page's layout at 1400 × 900 (its
//! screenshot is written to `docs/figures/` when `GROUND_FIGURE` names the file; the fleet
//! test's when `GROUND_FLEET_FIGURE` does).

mod common;

use common::chrome::{Chrome, Page};
use common::fixture::{self, alert, catch_up, grid, jpeg, pose, recording_sink, status, waypoint};
use ground::basemap::Basemap;
use ground::fleet::{Fleet, GroundEvent};
use ground::web::{self, PageOptions, WebServer, heat_colour};
use groundlink::wire::{
    AlertState, CommandKind, CommandMsg, FleetMsg, FleetMsgKind, GridInfo, MapDelta, MissionState,
    ReplyMsg, ReplyOutcome,
};
use headless_chrome::browser::tab::point::Point;
use image::RgbImage;
use serde_json::Value;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Largest difference per colour channel between a screenshot pixel and the palette entry
/// the data gives: a value at a rounding tie may land one entry off (neighbouring entries
/// differ by at most 3 levels); the PNG is lossless and the sRGB profile forced.
const TOLERANCE: u8 = 3;

/// Bound on every wait for the page.
const WAIT: Duration = Duration::from_secs(10);

/// The page's log scale: this many decades below the map's maximum map to 0.
const LOG_DECADES: f64 = 4.0;

const V1: &str = "uav1";
const V2: &str = "uav2";
const V1_COLS: usize = 40;
const V1_ROWS: usize = 30;
const V1_CELL_M: f64 = 10.0;
/// uav1's hottest cell: column 30, row 22 (north-east).
const V1_HOT: u32 = 22 * 40 + 30;
/// A cell in uav1's empty south strip.
const V1_ZERO: u32 = 40 + 10;
/// uav1's photos: path looks 1..=4, the drone over look 4's cell.
const V1_PATH: [u32; 4] = [5 * 40 + 5, 10 * 40 + 8, 18 * 40 + 10, 25 * 40 + 12];
const V1_NEXT: u32 = 26 * 40 + 20;
const V2_COLS: usize = 20;
const V2_ROWS: usize = 10;

/// The map's background where no layer draws.
const BACKGROUND: [u8; 3] = [0x0b, 0x0e, 0x11];

/// uav1's map: empty south (rows 0–2) and west (columns 0–3) strips, elsewhere a bump around
/// the hot cell over a floor a thousand times lower; normalised to 1.
fn v1_map() -> Vec<f32> {
    let mut m = vec![0.0f64; V1_COLS * V1_ROWS];
    for row in 0..V1_ROWS {
        for col in 0..V1_COLS {
            if row >= 3 && col >= 4 {
                let d2 = (col as f64 - 30.0).powi(2) + (row as f64 - 22.0).powi(2);
                m[row * V1_COLS + col] = (-d2 / (2.0 * 36.0)).exp() + 0.001;
            }
        }
    }
    let total: f64 = m.iter().sum();
    m.iter().map(|p| (p / total) as f32).collect()
}

fn v2_map() -> Vec<f32> {
    (0..V2_COLS * V2_ROWS).map(|i| i as f32 / 400.0).collect()
}

struct Setup {
    web: WebServer,
    fleet: Arc<Mutex<Fleet>>,
    sent: Receiver<(String, CommandMsg)>,
}

/// uav1 flying over a local grid (no origin) with two open alerts and a rejected one, uav2
/// with a deferred alert.
fn fleet_events(g1: &GridInfo) -> Vec<GroundEvent> {
    let g2 = grid(V2_COLS, V2_ROWS, 25.0);
    let photo = jpeg(640, 512);
    let mut events = vec![
        GroundEvent::CatchUp(catch_up(
            V1,
            g1.clone(),
            &v1_map(),
            7,
            &["camera", "detector", "planner"],
        )),
        GroundEvent::CatchUp(catch_up(V2, g2.clone(), &v2_map(), 3, &["camera"])),
    ];
    for (i, cell) in V1_PATH.iter().enumerate() {
        let look = i as u64 + 1;
        events.push(GroundEvent::Pose(pose(V1, g1, look, *cell)));
        let mut after = status(V1, look, 10.0 * look as f64, 1_000.0, 0.1);
        after.cell = *cell;
        events.push(GroundEvent::Status(after));
    }
    events.extend([
        GroundEvent::Waypoint(waypoint(V1, g1, 5, V1_NEXT)),
        GroundEvent::Status(status(V1, 4, 83.0, 12_345.0, 0.425)),
        GroundEvent::Alert(alert(V1, g1, 2, V1_PATH[1], AlertState::Open, Some(&photo))),
        GroundEvent::Alert(alert(V1, g1, 3, V1_PATH[2], AlertState::Rejected, None)),
        GroundEvent::Alert(alert(V1, g1, 4, V1_PATH[3], AlertState::Open, Some(&photo))),
        GroundEvent::Alert(alert(V2, &g2, 7, 35, AlertState::Deferred, Some(&photo))),
    ]);
    events
}

fn setup_with(g1: GridInfo, options: PageOptions) -> Setup {
    let fleet = fixture::fleet(&fleet_events(&g1));
    let (sink, sent) = recording_sink();
    let web = web::serve_with(
        "127.0.0.1:0".parse().expect("addr"),
        fleet.clone(),
        sink,
        options,
    )
    .expect("serving the page");
    Setup { web, fleet, sent }
}

fn setup() -> Setup {
    setup_with(grid(V1_COLS, V1_ROWS, V1_CELL_M), PageOptions::default())
}

fn open(s: &Setup) -> (Chrome, Page) {
    let chrome = Chrome::start().expect("starting Chromium");
    let page = chrome.open(&s.web.url()).expect("opening the page");
    page.wait_for("#heat[data-map-version=\"7\"]", WAIT)
        .expect("uav1's heat map drawn");
    (chrome, page)
}

fn decode(png: &[u8]) -> RgbImage {
    image::load_from_memory(png)
        .expect("the screenshot is a PNG")
        .to_rgb8()
}

fn close(a: [u8; 3], b: [u8; 3], tol: u8) -> bool {
    a.iter().zip(b).all(|(x, y)| x.abs_diff(y) <= tol)
}

/// The palette entry of each cell under `scale`, as the page's legend describes it.
fn expected(map: &[f32], cell: u32, scale: &str) -> [u8; 3] {
    let max = f64::from(map.iter().copied().fold(0.0f32, f32::max));
    let p = f64::from(map[cell as usize]);
    let t = match scale {
        "linear" => p / max,
        _ if p <= 0.0 => 0.0,
        _ => 1.0 + (p / max).log10() / LOG_DECADES,
    };
    heat_colour(t)
}

/// Removes the overlays other than the heat map (Leaflet's own `removeLayer`).
fn heat_only(page: &Page) {
    page.eval(
        "['path','drone','next','alerts','seen','claims','graticule'].forEach(k => ground.map.removeLayer(ground.layers[k]))",
    )
    .expect("removing the overlays");
    show_controls(page, false);
}

/// Shows or hides Leaflet's controls (scale bar, legend, readout), which lie over the map.
fn show_controls(page: &Page, show: bool) {
    let v = if show { "" } else { "hidden" };
    page.eval(&format!(
        "document.querySelectorAll('.leaflet-control-container').forEach(c => c.style.visibility = '{v}')"
    ))
    .expect("the controls");
}

/// Where Leaflet puts the grid's south-west and north-east corners on the map container
/// (local metres: the CRS's units), as `(x_sw, y_sw, x_ne, y_ne)`.
fn corners(page: &Page, cols: usize, rows: usize, cell_m: f64) -> (f64, f64, f64, f64) {
    let (w, h) = (cols as f64 * cell_m, rows as f64 * cell_m);
    let v = page
        .eval(&format!(
            "[ground.map.latLngToContainerPoint([0, 0]), ground.map.latLngToContainerPoint([{h}, {w}])].flatMap(p => [p.x, p.y])"
        ))
        .expect("corners");
    let n = |i: usize| v[i].as_f64().expect("a number");
    (n(0), n(1), n(2), n(3))
}

fn map_shot(page: &Page) -> RgbImage {
    decode(&page.screenshot_png("#map").expect("screenshot of the map"))
}

/// Every cell's centre pixel has the colour its probability takes in `scale`.
fn check_every_cell(img: &RgbImage, at: (f64, f64, f64, f64), map: &[f32], scale: &str) {
    let (x0, y0, x1, y1) = at;
    let wrong: Vec<String> = (0..(V1_COLS * V1_ROWS) as u32)
        .filter_map(|cell| {
            let (col, row) = (cell as usize % V1_COLS, cell as usize / V1_COLS);
            let x = x0 + (col as f64 + 0.5) / V1_COLS as f64 * (x1 - x0);
            let y = y0 + (row as f64 + 0.5) / V1_ROWS as f64 * (y1 - y0);
            let got = img.get_pixel(x as u32, y as u32).0;
            let want = expected(map, cell, scale);
            (!close(got, want, TOLERANCE))
                .then(|| format!("cell {cell} (col {col}, row {row}): {got:?} not {want:?}"))
        })
        .collect();
    assert!(
        wrong.is_empty(),
        "{scale}: {} of {} cells drawn wrong, e.g. {:?}",
        wrong.len(),
        V1_COLS * V1_ROWS,
        &wrong[..wrong.len().min(5)]
    );
}

fn set_scale(page: &Page, scale: &str) {
    page.eval(&format!(
        "(() => {{ const s = document.getElementById('scale'); s.value = '{scale}'; s.dispatchEvent(new Event('change')); }})()"
    ))
    .expect("choosing the scale");
    page.wait_for(&format!("#heat[data-scale=\"{scale}\"]"), WAIT)
        .expect("redrawn in the scale");
}

#[test]
fn the_heat_map_layer_shows_each_cells_probability_in_the_chosen_colour_scale() {
    let t0 = Instant::now();
    let s = setup();
    let (chrome, page) = open(&s);
    heat_only(&page);
    let m1 = v1_map();
    let at = corners(&page, V1_COLS, V1_ROWS, V1_CELL_M);
    assert!(
        at.1 > at.3,
        "north (row 29) is above south (row 0) on screen: {at:?}"
    );
    // The default log scale keeps the floor, 1/1000 of the bump, legible; linear does not.
    let img = map_shot(&page);
    check_every_cell(&img, at, &m1, "log");
    let floor = expected(&m1, 4 * 40 + 5, "log");
    assert!(
        !close(floor, heat_colour(0.0), 40),
        "the floor is visible in the log scale: {floor:?}"
    );
    set_scale(&page, "linear");
    let img = map_shot(&page);
    check_every_cell(&img, at, &m1, "linear");
    // Orientation from the picture alone: the centroid of the pixels in the hottest colour.
    let hot: Vec<(f64, f64)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 == heat_colour(1.0))
        .map(|(x, y, _)| (f64::from(x) + 0.5, f64::from(y) + 0.5))
        .collect();
    assert!(!hot.is_empty(), "a pixel in the hottest colour");
    let n = hot.len() as f64;
    let (hx, hy) = (
        hot.iter().map(|p| p.0).sum::<f64>() / n,
        hot.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let col = ((hx - at.0) / (at.2 - at.0) * V1_COLS as f64).floor() as u32;
    let row = ((hy - at.1) / (at.3 - at.1) * V1_ROWS as f64).floor() as u32;
    assert_eq!(row * 40 + col, V1_HOT, "the hot cell's place on screen");

    // A map delta arrives: the page fetches the new version and redraws.
    let max = f64::from(m1.iter().copied().fold(0.0f32, f32::max));
    s.fleet
        .lock()
        .expect("fleet")
        .apply(&GroundEvent::Map(MapDelta {
            vehicle: V1.into(),
            version: 8,
            base_version: 7,
            scale: 1.0,
            cells: vec![(V1_ZERO, 2.0 * max)],
            searched: 0.5,
        }))
        .expect("delta applies");
    page.wait_for("#heat[data-map-version=\"8\"]", WAIT)
        .expect("redrawn");
    let mut m8 = m1.clone();
    m8[V1_ZERO as usize] = (2.0 * max) as f32;
    check_every_cell(&map_shot(&page), at, &m8, "linear");

    let pid = chrome.pid();
    drop(page);
    drop(chrome);
    assert!(
        !std::path::Path::new(&format!("/proc/{pid}")).exists(),
        "Chromium {pid} still running"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(40),
        "took {:?}",
        t0.elapsed()
    );
}

/// The heat map's left and right edges on the middle row of the grid, pixels.
fn drawn_width(img: &RgbImage, y: u32) -> f64 {
    let xs: Vec<u32> = (0..img.width())
        .filter(|&x| !close(img.get_pixel(x, y).0, BACKGROUND, 2))
        .collect();
    let (a, b) = (
        xs.first().copied().unwrap_or(0),
        xs.last().copied().unwrap_or(0),
    );
    f64::from(b - a + 1)
}

/// The scale bar's metres and width in pixels.
fn scale_bar(page: &Page) -> (f64, f64) {
    let v = page
        .eval("(() => { const e = document.querySelector('.leaflet-control-scale-line'); return [e.textContent, e.getBoundingClientRect().width]; })()")
        .expect("the scale bar");
    let text = v[0].as_str().expect("its text").trim().to_owned();
    let (n, unit) = text.split_once(' ').expect("number and unit");
    let n: f64 = n.parse().expect("a number");
    let metres = if unit == "km" { n * 1000.0 } else { n };
    (metres, v[1].as_f64().expect("its width"))
}

#[test]
fn the_scale_bar_matches_the_grids_metres_and_zoom_doubles_the_map() {
    let s = setup();
    let (_chrome, page) = open(&s);
    // Nothing else drawn: the heat map is the only thing off the background on its row.
    heat_only(&page);
    let z0 = page.eval("ground.map.getZoom()").expect("zoom");
    let at = corners(&page, V1_COLS, V1_ROWS, V1_CELL_M);
    let mid = ((at.1 + at.3) / 2.0) as u32;
    let w0 = drawn_width(&map_shot(&page), mid);
    let grid_m = V1_COLS as f64 * V1_CELL_M;
    show_controls(&page, true);
    let (metres, px) = scale_bar(&page);
    let (bar, drawn) = (metres / px, grid_m / w0);
    assert!(
        (bar / drawn - 1.0).abs() < 0.02,
        "scale bar {metres} m in {px} px ({bar} m/px), the 400 m grid in {w0} px ({drawn} m/px)"
    );
    // Real clicks on Leaflet's zoom buttons: out, the grid is drawn half as wide (and the
    // scale bar agrees); in again, as wide as before.
    let z = z0.as_i64().expect("integer zoom");
    for (button, zoom, factor) in [("out", z - 1, 0.5), ("in", z, 1.0)] {
        page.click(&format!(".leaflet-control-zoom-{button}"))
            .expect("a zoom click");
        page.wait_for(&format!("#heat[data-zoom=\"{zoom}\"]"), WAIT)
            .expect("redrawn at the zoom");
        show_controls(&page, false);
        let at = corners(&page, V1_COLS, V1_ROWS, V1_CELL_M);
        let w = drawn_width(&map_shot(&page), ((at.1 + at.3) / 2.0) as u32);
        assert!(
            (w - w0 * factor).abs() <= 2.0,
            "zoomed {button}: the grid {w} px wide, {w0} px before"
        );
        show_controls(&page, true);
        let (metres, px) = scale_bar(&page);
        assert!(
            (metres / px / (grid_m / w) - 1.0).abs() < 0.02,
            "zoomed {button}: {metres} m in {px} px, the grid {grid_m} m in {w} px"
        );
    }
}

fn text(page: &Page, sel: &str) -> String {
    page.eval(&format!("document.querySelector({sel:?})?.textContent"))
        .expect("text")
        .as_str()
        .unwrap_or("")
        .to_owned()
}

#[test]
fn the_layers_and_legend_show_path_drone_waypoint_alerts_and_claims() {
    let s = setup();
    let (_chrome, page) = open(&s);
    page.wait_for("#map[data-path-length=\"4\"]", WAIT)
        .expect("the path drawn");
    page.eval("(ground.map.removeLayer(ground.layers.graticule), true)")
        .expect("graticule off");
    show_controls(&page, false);
    let at = corners(&page, V1_COLS, V1_ROWS, V1_CELL_M);
    let img = map_shot(&page);
    let centre = |cell: u32| {
        let (col, row) = (cell as usize % V1_COLS, cell as usize / V1_COLS);
        (
            at.0 + (col as f64 + 0.5) / V1_COLS as f64 * (at.2 - at.0),
            at.1 + (row as f64 + 0.5) / V1_ROWS as f64 * (at.3 - at.1),
        )
    };
    let px = |(x, y): (f64, f64)| img.get_pixel(x as u32, y as u32).0;
    let near = |(x, y): (f64, f64), r: f64, colour: [u8; 3], tol: u8| {
        let r = r as i64;
        (-r..=r).any(|dy| {
            (-r..=r).any(|dx| {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                xx >= 0 && yy >= 0 && close(img.get_pixel(xx as u32, yy as u32).0, colour, tol)
            })
        })
    };
    assert!(
        close(px(centre(V1_PATH[3])), [255, 0, 255], 8),
        "drone at look 4's cell"
    );
    assert!(
        near(centre(V1_NEXT), 12.0, [0, 229, 255], 30),
        "next waypoint's ring"
    );
    assert!(
        near(centre(V1_PATH[1]), 12.0, [255, 59, 48], 30),
        "open alert's outline"
    );
    assert!(
        near(centre(V1_PATH[2]), 12.0, [139, 148, 158], 20),
        "the rejected look's claim"
    );
    // The open alert's person, 3 m east and 2 m south of its cell's centre, in yellow; the
    // rejected look's is not marked.
    let seen_at = |cell: u32| {
        let (x, y) = centre(cell);
        let per_m = (at.2 - at.0) / (V1_COLS as f64 * V1_CELL_M);
        (x + 3.0 * per_m, y + 2.0 * per_m)
    };
    assert!(
        close(px(seen_at(V1_PATH[1])), [255, 214, 10], 12),
        "the seen point's marker: {:?}",
        px(seen_at(V1_PATH[1]))
    );
    assert!(
        !near(seen_at(V1_PATH[2]), 3.0, [255, 214, 10], 40),
        "no marker for a rejected alert"
    );
    let seen = page.eval("ground.seen").expect("the seen markers");
    let g = grid(V1_COLS, V1_ROWS, V1_CELL_M);
    let p = fixture::seen(&g, V1_PATH[3]);
    let marked = (seen["4"][0].as_f64(), seen["4"][1].as_f64());
    assert_eq!(marked, (Some(p.north_m), Some(p.east_m)), "{seen}");
    assert!(seen.get("3").is_none(), "{seen}");
    let w = text(&page, &format!("#alert-{V1}-2 .where"));
    let p = fixture::seen(&g, V1_PATH[1]);
    let want = format!("person seen at {:.1} m E, {:.1} m N", p.east_m, p.north_m);
    assert!(w.contains(&want), "{w:?} names {want:?}");
    let (a, b) = (centre(V1_PATH[0]), centre(V1_PATH[1]));
    let mid = px(((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0));
    assert!(
        mid.iter().all(|&c| c > 180),
        "path line at the segment's middle: {mid:?}"
    );
    // Each layer can be switched in Leaflet's layer control, and the legend names its mark.
    let names = page
        .eval("[...document.querySelectorAll('.leaflet-control-layers-overlays label')].map(l => l.textContent.trim())")
        .expect("layer names");
    for want in [
        "Heat map",
        "Path flown",
        "Drone",
        "Next waypoint",
        "Claims (verdicts)",
        "Alerts",
        "Persons seen",
        "Graticule",
    ] {
        assert!(
            names
                .as_array()
                .is_some_and(|n| n.iter().any(|x| x == want)),
            "{want} in {names}"
        );
    }
    let legend = text(&page, "#legend");
    for want in [
        "path flown",
        "drone",
        "next waypoint",
        "open alert",
        "claim: confirmed",
        "ruled out",
        "person seen",
    ] {
        assert!(legend.contains(want), "{want} in the legend: {legend}");
    }
    // The lat/lon (here metres) readout follows the mouse.
    show_controls(&page, true);
    let (x, y) = centre(V1_HOT);
    page.tab()
        .move_mouse_to_point(Point {
            x: x + map_left(&page),
            y: y + map_top(&page),
        })
        .expect("mouse over the hot cell");
    page.wait_until(
        "document.getElementById('readout').textContent.includes('cell 910 (col 30, row 22)')",
        WAIT,
    )
    .expect("the readout names the cell under the mouse");
    assert_eq!(text(&page, "#stat-time"), "1:23");
    assert_eq!(text(&page, "#stat-energy"), "12.3 kJ");
    assert_eq!(text(&page, "#stat-next"), "look 5 → cell 1060");
    assert_eq!(text(&page, "#state"), "running");
    assert!(text(&page, "#graticule").is_empty());
}

fn map_top(page: &Page) -> f64 {
    page.eval("document.getElementById('map').getBoundingClientRect().top")
        .expect("map's top")
        .as_f64()
        .expect("a number")
}

fn map_left(page: &Page) -> f64 {
    page.eval("document.getElementById('map').getBoundingClientRect().left")
        .expect("map's left")
        .as_f64()
        .expect("a number")
}

#[test]
fn an_ended_mission_shows_no_next_waypoint_stopped_stages_disabled_commands_and_unanswered_alerts()
{
    let s = setup();
    {
        let mut f = s.fleet.lock().expect("fleet");
        let mut st = status(V1, 4, 90.0, 12_345.0, 0.5);
        st.state = MissionState::Aborted;
        f.apply(&GroundEvent::Status(st)).expect("applies");
    }
    let (_chrome, page) = open(&s);
    page.wait_until(
        "document.getElementById('state').textContent === 'aborted'",
        WAIT,
    )
    .expect("the state shown");
    assert_eq!(text(&page, "#stat-next"), "–");
    assert_eq!(
        page.eval("ground.layers.next.getLayers().length")
            .expect("n"),
        0
    );
    assert!(text(&page, "#ended").contains("Mission ended: aborted"));
    let stages = page
        .eval("[...document.querySelectorAll('#stages .stage')].map(s => s.textContent)")
        .expect("stages");
    assert_eq!(
        stages,
        serde_json::json!(["camera stopped", "detector stopped", "planner stopped"])
    );
    let enabled = page
        .eval("[...document.querySelectorAll('#side button')].filter(b => !b.disabled && b.offsetParent).map(b => b.textContent)")
        .expect("buttons");
    assert_eq!(enabled, serde_json::json!([]), "no command can be given");
    for look in [2, 4] {
        assert_eq!(
            page.eval(&format!(
                "document.getElementById('alert-{V1}-{look}').dataset.state"
            ))
            .expect("state"),
            "unanswered"
        );
        assert!(text(&page, &format!("#alert-{V1}-{look} .info")).contains("unanswered"));
    }
    assert_eq!(
        page.eval("ground.layers.alerts.getLayers().length")
            .expect("n"),
        2
    );
}

#[test]
fn confirm_asks_for_a_second_click_and_the_notice_follows_the_reply() {
    let s = setup();
    let (_chrome, page) = open(&s);
    let confirm = format!("button.confirm[data-vehicle=\"{V1}\"][data-look=\"2\"]");
    page.wait_for(&confirm, WAIT).expect("confirm button");
    page.click(&confirm).expect("first click");
    assert!(
        s.sent.recv_timeout(Duration::from_millis(700)).is_err(),
        "one click sends nothing"
    );
    assert!(
        text(&page, &confirm).contains("click again"),
        "{}",
        text(&page, &confirm)
    );
    page.click(&confirm).expect("second click");
    let (vehicle, c) = s.sent.recv_timeout(WAIT).expect("a command sent");
    assert_eq!(
        (vehicle.as_str(), c.kind, c.look, c.cell),
        (V1, CommandKind::Confirm, Some(2), Some(V1_PATH[1]))
    );
    page.wait_until(
        &format!(
            "document.getElementById('notice').textContent.includes('#{}, waiting')",
            c.id
        ),
        WAIT,
    )
    .expect("the notice names the command");
    s.fleet
        .lock()
        .expect("fleet")
        .apply(&GroundEvent::Reply(ReplyMsg {
            vehicle: V1.into(),
            id: c.id,
            outcome: ReplyOutcome::Refused,
            reason: Some("look 2 is closed already".into()),
        }))
        .expect("applies");
    page.wait_until("document.getElementById('notice').textContent.includes('refused by uav1: look 2 is closed already')", WAIT)
        .expect("the notice follows the refusal");
    // An armed Confirm left alone disarms.
    let other = format!("button.confirm[data-vehicle=\"{V1}\"][data-look=\"4\"]");
    page.click(&other).expect("arming");
    page.wait_until(
        &format!("!document.querySelector({other:?}).classList.contains('armed')"),
        Duration::from_secs(5),
    )
    .expect("disarmed after 3 s");
    assert!(
        s.sent.recv_timeout(Duration::from_millis(300)).is_err(),
        "nothing sent"
    );
    // Reject takes one click; on the other vehicle's tab.
    page.click(&format!(".tab[data-vehicle=\"{V2}\"]"))
        .expect("uav2's tab");
    let reject = format!("button.reject[data-vehicle=\"{V2}\"][data-look=\"7\"]");
    page.wait_for(&reject, WAIT).expect("reject button");
    page.click(&reject).expect("reject");
    let (vehicle, r) = s.sent.recv_timeout(WAIT).expect("a command sent");
    assert_eq!(
        (vehicle.as_str(), r.kind, r.look),
        (V2, CommandKind::Reject, Some(7))
    );
    page.wait_until(
        &format!(
            "document.getElementById('notice').textContent.includes('#{}')",
            r.id
        ),
        WAIT,
    )
    .expect("the notice names it");
    s.fleet
        .lock()
        .expect("fleet")
        .apply(&GroundEvent::Reply(ReplyMsg {
            vehicle: V2.into(),
            id: r.id,
            outcome: ReplyOutcome::Applied,
            reason: None,
        }))
        .expect("applies");
    page.wait_until(
        "document.getElementById('notice').textContent.includes('applied by uav2')",
        WAIT,
    )
    .expect("the notice follows the answer");
}

/// A grid of `cols` × `rows` cells of `cell_m` placed at a latitude and longitude.
fn geo_grid(cols: usize, rows: usize, cell_m: f64) -> GridInfo {
    GridInfo {
        origin_lat_deg: Some(42.38),
        origin_lon_deg: Some(-72.53),
        ..grid(cols, rows, cell_m)
    }
}

/// The tile colour of the test basemap.
const TILE: [u8; 3] = [200, 40, 40];

/// A small MBTiles file: zooms 10 to 13, every tile over the area a plain PNG of [`TILE`].
fn make_mbtiles(path: &std::path::Path) {
    let db = rusqlite::Connection::open(path).expect("create the MBTiles file");
    db.execute_batch(
        "CREATE TABLE metadata (name TEXT, value TEXT);
         CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB);
         INSERT INTO metadata VALUES ('name', 'test field'), ('format', 'png'),
             ('attribution', 'generated by the test');",
    )
    .expect("schema");
    let png = {
        let img = RgbImage::from_pixel(256, 256, image::Rgb(TILE));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .expect("encode a tile");
        out.into_inner()
    };
    for z in 10u32..=13 {
        let n = f64::from(1u32 << z);
        let x = ((-72.53 + 180.0) / 360.0 * n) as i64;
        let lat = 42.38_f64.to_radians();
        let y =
            ((1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n) as i64;
        for dx in -2..=2 {
            for dy in -2..=2 {
                let tms = (1i64 << z) - 1 - (y + dy);
                db.execute(
                    "INSERT INTO tiles VALUES (?1, ?2, ?3, ?4)",
                    rusqlite::params![z, x + dx, tms, png],
                )
                .expect("a tile");
            }
        }
    }
}

#[test]
fn the_basemap_comes_from_the_mbtiles_file_the_station_serves() {
    let dir = testkit::TempDir::new("ground-basemap");
    let file = dir.join("field.mbtiles");
    make_mbtiles(&file);
    let basemap = Basemap::mbtiles(&file).expect("an MBTiles basemap");
    assert_eq!((basemap.info().min_zoom, basemap.info().max_zoom), (10, 13));
    let s = setup_with(
        geo_grid(V1_COLS, V1_ROWS, 25.0),
        PageOptions {
            basemap: Some(Arc::new(basemap)),
        },
    );
    let (_chrome, page) = open(&s);
    page.wait_until(
        "document.querySelectorAll('img.leaflet-tile-loaded').length",
        WAIT,
    )
    .expect("tiles loaded");
    let srcs = page
        .eval("[...document.querySelectorAll('img.leaflet-tile-loaded')].map(i => new URL(i.src).pathname)")
        .expect("tile URLs");
    assert!(
        srcs.as_array().is_some_and(|s| s
            .iter()
            .all(|p| p.as_str().is_some_and(|p| p.starts_with("/tiles/13/")))),
        "the station's tiles, enlarged past the file's zoom 13: {srcs}"
    );
    // Beside the grid, the basemap shows; over it, the heat map at 60 % over the basemap.
    heat_only(&page);
    let img = map_shot(&page);
    let top: Value = page
        .eval("ground.map.latLngToContainerPoint(ground.view.corner(0, ground.view.grid.rows)).y")
        .expect("the grid's top on screen");
    let top = top.as_f64().expect("a number");
    assert!(top > 4.0, "room above the grid: {top}");
    let above = img.get_pixel(img.width() / 2, (top / 2.0) as u32).0;
    assert!(
        close(above, TILE, 3),
        "the tile's colour beside the grid: {above:?}"
    );
    let lat = page.eval("ground.view.corner(0, 0).lat").expect("lat");
    assert!(
        (lat.as_f64().expect("a number") - 42.38).abs() < 1e-9,
        "the grid's corner at its origin"
    );
    // A tile is served over HTTP with XYZ rows, and a missing one is a 404.
    let n = 1u32 << 13;
    let x = ((-72.53 + 180.0) / 360.0 * f64::from(n)) as u32;
    let got = common::http::get(s.web.addr(), &format!("/tiles/13/{x}/0")).expect("request");
    assert_eq!(got.status, 404);
    let lat = 42.38_f64.to_radians();
    let y = ((1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * f64::from(n))
        as u32;
    let got = common::http::get(s.web.addr(), &format!("/tiles/13/{x}/{y}")).expect("request");
    assert_eq!(
        (got.status, got.header("content-type")),
        (200, Some("image/png"))
    );
}

#[test]
fn the_page_uses_the_window_at_1400_by_900() {
    let s = setup_with(geo_grid(V1_COLS, V1_ROWS, 25.0), PageOptions::default());
    let chrome = Chrome::start_sized(1400, 1000).expect("starting Chromium");
    let page = chrome.open(&s.web.url()).expect("opening the page");
    page.set_viewport(1400, 900).expect("a 1400 × 900 viewport");
    page.wait_for("#heat[data-map-version=\"7\"]", WAIT)
        .expect("heat map drawn");
    page.wait_until(
        &format!("document.querySelector('#alert-{V1}-2 img')?.naturalWidth"),
        WAIT,
    )
    .expect("photo loaded");
    let rect = |sel: &str| {
        let v = page
            .eval(&format!("(() => {{ const r = document.querySelector({sel:?}).getBoundingClientRect(); return [r.width, r.height]; }})()"))
            .expect("a box");
        (v[0].as_f64().expect("w"), v[1].as_f64().expect("h"))
    };
    let (mw, mh) = rect("#map");
    assert!(
        mw >= 0.6 * 1400.0 && mh >= 0.85 * 900.0,
        "the map takes the window: {mw} × {mh}"
    );
    let (pw, _) = rect(&format!("#alert-{V1}-2 img"));
    assert!(
        pw >= 400.0,
        "an alert's photo is large enough to judge: {pw} px wide"
    );
    if let Some(path) = std::env::var_os("GROUND_FIGURE") {
        let png = page.screenshot_png("body").expect("screenshot");
        let img = decode(&png);
        assert_eq!((img.width(), img.height()), (1400, 900));
        std::fs::write(&path, png).expect("write the figure");
    }
}

/// The search uav1 flies with uav3 (on uav1's grid) in the fleet test.
const SEARCH: &str = "00000000000000a1";
const V3: &str = "uav3";

fn fleet_msg(vehicle: &str, kind: FleetMsgKind, seq: u64, cells: &[u32]) -> GroundEvent {
    GroundEvent::Fleet(FleetMsg {
        vehicle: vehicle.into(),
        search: SEARCH.into(),
        kind,
        seq,
        cell: cells.first().copied().unwrap_or(0),
        ratio: (kind == FleetMsgKind::Look).then_some(0.2),
        time_s: seq as f64,
        cells: if kind == FleetMsgKind::Claim {
            cells.to_vec()
        } else {
            Vec::new()
        },
    })
}

/// The strokes of the claimed cells drawn, sorted.
fn claim_strokes(page: &Page) -> Value {
    page.eval("[...document.querySelectorAll('path.claim-cell')].map(p => p.getAttribute('stroke')).sort()")
        .expect("claimed cells")
}

#[test]
fn a_search_shows_each_vehicle_in_its_colour_its_claims_the_fleet_map_and_commands_them_all() {
    let s = setup();
    let g1 = grid(V1_COLS, V1_ROWS, V1_CELL_M);
    {
        let mut f = s.fleet.lock().expect("fleet");
        let mut events = vec![
            GroundEvent::CatchUp(catch_up(V3, g1.clone(), &v1_map(), 2, &["planner"])),
            GroundEvent::Pose(pose(V3, &g1, 1, 300)),
            GroundEvent::Status(status(V3, 1, 5.0, 100.0, 0.1)),
            GroundEvent::Alert(alert(V3, &g1, 1, 300, AlertState::Open, None)),
            fleet_msg(V1, FleetMsgKind::Claim, 0, &[V1_NEXT, V1_NEXT + 1]),
            fleet_msg(V3, FleetMsgKind::Claim, 0, &[1, 2]),
            fleet_msg(V3, FleetMsgKind::Claim, 0, &[301, 302, 303]),
        ];
        events.push(fleet_msg(V3, FleetMsgKind::Look, 1, &[300]));
        for e in &events {
            f.apply(e).expect("applies");
        }
        // uav3 heard last: its map is the search's.
        let later = f.vehicles[V1].last_heard_unix_ms.map(|t| t + 1_000);
        f.vehicle_mut(V3).last_heard_unix_ms = later;
    }
    let (_chrome, page) = open(&s);
    page.wait_for(&format!("#fleet-vehicles tr[data-vehicle=\"{V3}\"]"), WAIT)
        .expect("the search's vehicles listed");
    // Each vehicle in its colour: uav1 white, uav3 pink; uav3's first claim replaced.
    page.wait_until(
        "document.querySelectorAll('path.claim-cell').length === 5",
        WAIT,
    )
    .expect("the claimed cells drawn");
    let strokes = claim_strokes(&page);
    assert_eq!(
        strokes,
        serde_json::json!(["#ff8fab", "#ff8fab", "#ff8fab", "#ffffff", "#ffffff"])
    );
    let n = |layer: &str| {
        page.eval(&format!("ground.layers.{layer}.getLayers().length"))
            .expect("n")
    };
    assert_eq!(
        (n("path"), n("drone")),
        (1.into(), 2.into()),
        "uav1's path, both drones"
    );
    let legend = text(&page, "#legend-fleet");
    for want in [
        format!("search {SEARCH}").as_str(),
        "uav1: path, drone, claimed cells",
        "uav3: path, drone, claimed cells",
        "fleet map layer: uav3's, the vehicle heard most recently (each vehicle's map already holds the whole fleet's looks)",
    ] {
        assert!(legend.contains(want), "{want} in the legend: {legend}");
    }
    let row = text(&page, &format!("#fleet-vehicles tr[data-vehicle=\"{V3}\"]"));
    assert!(
        row.contains("1 looks shared · last: look #1, cell 300") && row.contains("claims 3 cells"),
        "{row}"
    );
    // The fleet map layer shows uav3's map.
    page.eval("[...document.querySelectorAll('.leaflet-control-layers-overlays label')].find(l => l.textContent.trim() === 'Fleet map').querySelector('input').click()")
        .expect("the fleet map switched on");
    page.wait_for(
        "#fleet-heat[data-vehicle=\"uav3\"][data-map-version=\"2\"]",
        WAIT,
    )
    .expect("uav3's map drawn as the fleet's");
    // Every alert of the search names its vehicle.
    assert!(text(&page, &format!("#alert-{V3}-1 .info")).starts_with("uav3 · look 1"));
    assert!(text(&page, &format!("#alert-{V1}-2 .info")).starts_with("uav1 · look 2"));
    // One command per vehicle of the search, each answer shown.
    page.click("#fleet-abort").expect("arming");
    page.click("#fleet-abort").expect("sending");
    let sent: Vec<(String, CommandMsg)> = (0..2)
        .map(|_| s.sent.recv_timeout(WAIT).expect("sent"))
        .collect();
    let to: Vec<(&str, CommandKind)> = sent.iter().map(|(v, c)| (v.as_str(), c.kind)).collect();
    assert_eq!(to, [(V1, CommandKind::Abort), (V3, CommandKind::Abort)]);
    {
        let mut f = s.fleet.lock().expect("fleet");
        for ((v, c), (outcome, reason)) in sent.iter().zip([
            (ReplyOutcome::Applied, None),
            (ReplyOutcome::Refused, Some("already holding".to_owned())),
        ]) {
            let r = ReplyMsg {
                vehicle: v.clone(),
                id: c.id,
                outcome,
                reason,
            };
            f.apply(&GroundEvent::Reply(r)).expect("applies");
        }
    }
    let (id1, id3) = (sent[0].1.id, sent[1].1.id);
    if let Some(path) = std::env::var_os("GROUND_FLEET_FIGURE") {
        page.wait_for("#fleet-replies li.refused", WAIT)
            .expect("answers shown");
        let png = page.screenshot_png("body").expect("screenshot");
        std::fs::write(&path, png).expect("write the figure");
    }
    page.wait_until(
        &format!("(t => t.includes('uav1: abort #{id1} applied') && t.includes('uav3: abort #{id3} refused: already holding'))(document.getElementById('fleet-replies').textContent)"),
        WAIT,
    )
    .expect("each vehicle's answer");
    // uav3 goes quiet: its claim leaves the map.
    s.fleet
        .lock()
        .expect("fleet")
        .vehicle_mut(V3)
        .last_heard_unix_ms = Some(groundlink::unix_ms() - 120_000);
    page.wait_until(
        "document.querySelectorAll('path.claim-cell').length === 2",
        WAIT,
    )
    .expect("uav3's claim lapsed");
    assert_eq!(
        claim_strokes(&page),
        serde_json::json!(["#ffffff", "#ffffff"])
    );
}
