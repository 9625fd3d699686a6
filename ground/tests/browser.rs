//! The ground station's page in a real headless Chromium: the heat map's pixels against the
//! fleet's data (colours from `heat_colour`, row 0 at the bottom), the overlay, the panel's
//! figures, and the Confirm / Reject buttons reaching the command sink.

mod common;

use common::chrome::{Chrome, Page};
use common::fixture::{self, alert, catch_up, grid, jpeg, pose, recording_sink, status, waypoint};
use ground::fleet::{Fleet, GroundEvent};
use ground::web::{self, WebServer, heat_colour};
use groundlink::wire::{AlertState, CommandKind, CommandMsg, MapDelta, ReplyMsg, ReplyOutcome};
use image::RgbImage;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Largest difference per colour channel between a screenshot pixel and `heat_colour(p/max)`:
/// both pick palette entry `round(255 · p / max)`, the page in JavaScript from the `f32`
/// map, so a value at a rounding tie may land one entry off (neighbouring entries differ by
/// at most 3 levels); the PNG is lossless and the sRGB profile forced.
const TOLERANCE: u8 = 3;

/// Bound on every wait for the page.
const WAIT: Duration = Duration::from_secs(10);

const V1: &str = "uav1";
const V2: &str = "uav2";
const V1_COLS: usize = 40;
const V1_ROWS: usize = 30;
/// uav1's hottest cell: column 30, row 22 (north-east): a flipped map shows it at row 7.
const V1_HOT: u32 = 22 * 40 + 30;
/// A cell in uav1's empty south strip.
const V1_ZERO: u32 = 40 + 10;
/// uav1's photos: path looks 1..=4, the drone over look 4's cell.
const V1_PATH: [u32; 4] = [5 * 40 + 5, 10 * 40 + 8, 18 * 40 + 10, 25 * 40 + 12];
const V1_NEXT: u32 = 26 * 40 + 20;
const V2_COLS: usize = 20;
const V2_ROWS: usize = 10;
const V2_HOT: u32 = 8 * 20 + 3;

/// uav1's map: empty south (rows 0–2) and west (columns 0–3) strips, elsewhere a bump around
/// the hot cell over a small floor; normalised to 1.
fn v1_map() -> Vec<f32> {
    let mut m = vec![0.0f64; V1_COLS * V1_ROWS];
    for row in 0..V1_ROWS {
        for col in 0..V1_COLS {
            if row >= 3 && col >= 4 {
                let d2 = (col as f64 - 30.0).powi(2) + (row as f64 - 22.0).powi(2);
                m[row * V1_COLS + col] = (-d2 / (2.0 * 36.0)).exp() + 0.02;
            }
        }
    }
    let total: f64 = m.iter().sum();
    m.iter().map(|p| (p / total) as f32).collect()
}

/// uav2's map: a ramp in cell order (brighter north), one hot cell.
fn v2_map() -> Vec<f32> {
    let mut m: Vec<f32> = (0..V2_COLS * V2_ROWS).map(|i| i as f32 / 400.0).collect();
    m[V2_HOT as usize] = 1.0;
    m
}

struct Setup {
    web: WebServer,
    fleet: Arc<Mutex<Fleet>>,
    sent: Receiver<(String, CommandMsg)>,
}

fn setup() -> Setup {
    let g1 = grid(V1_COLS, V1_ROWS, 10.0);
    let g2 = grid(V2_COLS, V2_ROWS, 25.0);
    let photo = jpeg(64, 48);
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
    // As the vehicle sends them: a photo's pose, then the status after its look, which is
    // what the ground's path follows.
    for (i, cell) in V1_PATH.iter().enumerate() {
        let look = i as u64 + 1;
        events.push(GroundEvent::Pose(pose(V1, &g1, look, *cell)));
        let mut after = status(V1, look, 10.0 * look as f64, 1_000.0, 0.1);
        after.cell = *cell;
        events.push(GroundEvent::Status(after));
    }
    events.extend([
        GroundEvent::Waypoint(waypoint(V1, &g1, 5, V1_NEXT)),
        GroundEvent::Status(status(V1, 4, 83.0, 12_345.0, 0.425)),
        GroundEvent::Alert(alert(
            V1,
            &g1,
            2,
            V1_PATH[1],
            AlertState::Open,
            Some(&photo),
        )),
        GroundEvent::Alert(alert(V1, &g1, 3, V1_PATH[2], AlertState::Rejected, None)),
        GroundEvent::Alert(alert(
            V1,
            &g1,
            4,
            V1_PATH[3],
            AlertState::Open,
            Some(&photo),
        )),
        GroundEvent::Alert(alert(V2, &g2, 7, 35, AlertState::Deferred, Some(&photo))),
        GroundEvent::Reply(ReplyMsg {
            vehicle: V1.into(),
            id: 41,
            outcome: ReplyOutcome::Refused,
            reason: Some("look 3 is closed already".into()),
        }),
    ]);
    let fleet = fixture::fleet(&events);
    let (sink, sent) = recording_sink();
    let web = web::serve("127.0.0.1:0".parse().expect("addr"), fleet.clone(), sink)
        .expect("serving the page");
    Setup { web, fleet, sent }
}

fn open(s: &Setup) -> (Chrome, Page) {
    let chrome = Chrome::start().expect("starting Chromium");
    let page = chrome.open(&s.web.url()).expect("opening the page");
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

/// The pixel at the centre of `cell` in a map screenshot, row 0 at the bottom.
fn cell_pixel(img: &RgbImage, cols: usize, rows: usize, cell: u32) -> [u8; 3] {
    let (cw, ch) = (img.width() / cols as u32, img.height() / rows as u32);
    let (col, row) = (cell % cols as u32, cell / cols as u32);
    let x = col * cw + cw / 2;
    let y = (rows as u32 - 1 - row) * ch + ch / 2;
    img.get_pixel(x, y).0
}

/// Whether some pixel of `cell`'s block is within `tol` of `colour`.
fn cell_has(img: &RgbImage, cols: usize, rows: usize, cell: u32, colour: [u8; 3], tol: u8) -> bool {
    let (cw, ch) = (img.width() / cols as u32, img.height() / rows as u32);
    let (col, row) = (cell % cols as u32, cell / cols as u32);
    let (x0, y0) = (col * cw, (rows as u32 - 1 - row) * ch);
    (y0..y0 + ch).any(|y| (x0..x0 + cw).any(|x| close(img.get_pixel(x, y).0, colour, tol)))
}

fn expected(map: &[f32], cell: u32) -> [u8; 3] {
    let max = map.iter().copied().fold(0.0f32, f32::max);
    heat_colour(f64::from(map[cell as usize]) / f64::from(max))
}

/// Screenshot of the map canvas with the overlay hidden; checks its size is the canvas's.
fn map_shot(page: &Page, vehicle: &str, cols: usize, rows: usize) -> RgbImage {
    page.eval(&format!(
        "document.getElementById('overlay-{vehicle}').style.visibility = 'hidden'"
    ))
    .expect("hiding the overlay");
    let img = decode(
        &page
            .screenshot_png(&format!("canvas#map-{vehicle}"))
            .expect("screenshot"),
    );
    page.eval(&format!(
        "document.getElementById('overlay-{vehicle}').style.visibility = ''"
    ))
    .expect("showing the overlay");
    let size = page
        .eval(&format!(
            "[document.getElementById('map-{vehicle}').width, document.getElementById('map-{vehicle}').height]"
        ))
        .expect("canvas size");
    assert_eq!(
        size,
        serde_json::json!([img.width(), img.height()]),
        "screenshot is one pixel per canvas pixel"
    );
    assert_eq!(img.width() % cols as u32, 0, "whole pixels per cell");
    assert_eq!(img.height() % rows as u32, 0, "whole pixels per cell");
    img
}

/// Every cell's centre pixel has `heat_colour(p / max)`.
fn check_every_cell(img: &RgbImage, cols: usize, rows: usize, map: &[f32], what: &str) {
    let wrong: Vec<String> = (0..(cols * rows) as u32)
        .filter_map(|cell| {
            let (got, want) = (cell_pixel(img, cols, rows, cell), expected(map, cell));
            (!close(got, want, TOLERANCE)).then(|| {
                format!(
                    "cell {cell} (col {}, row {}): {got:?} not {want:?}",
                    cell as usize % cols,
                    cell as usize / cols
                )
            })
        })
        .collect();
    assert!(
        wrong.is_empty(),
        "{what}: {} of {} cells drawn wrong, e.g. {:?}",
        wrong.len(),
        cols * rows,
        &wrong[..wrong.len().min(5)]
    );
}

#[test]
fn the_heat_map_shows_each_cells_probability_in_the_palette_with_row_0_at_the_bottom() {
    let t0 = Instant::now();
    let s = setup();
    let (chrome, page) = open(&s);
    page.wait_for(&format!("canvas#map-{V1}[data-map-version=\"7\"]"), WAIT)
        .expect("uav1's map drawn");
    page.wait_for(&format!("canvas#map-{V2}[data-map-version=\"3\"]"), WAIT)
        .expect("uav2's map drawn");
    page.wait_for(&format!("canvas#overlay-{V1}[data-pose-look=\"4\"]"), WAIT)
        .expect("uav1's overlay drawn");

    let m1 = v1_map();
    let img = map_shot(&page, V1, V1_COLS, V1_ROWS);
    // The named cells first, for a readable failure; then every cell.
    let hot = cell_pixel(&img, V1_COLS, V1_ROWS, V1_HOT);
    assert!(
        close(hot, heat_colour(1.0), TOLERANCE),
        "hottest cell {hot:?}"
    );
    let zero = cell_pixel(&img, V1_COLS, V1_ROWS, V1_ZERO);
    assert!(
        close(zero, heat_colour(0.0), TOLERANCE),
        "empty cell {zero:?}"
    );
    let max = m1.iter().copied().fold(0.0f32, f32::max);
    let middle = (0..m1.len() as u32)
        .min_by(|&a, &b| {
            let d = |c: u32| (m1[c as usize] / max - 0.5).abs();
            d(a).total_cmp(&d(b))
        })
        .expect("a cell");
    let mid = cell_pixel(&img, V1_COLS, V1_ROWS, middle);
    assert!(
        close(mid, expected(&m1, middle), TOLERANCE),
        "middle cell {middle} {mid:?} not {:?}",
        expected(&m1, middle)
    );
    // Orientation: row 22 is north, so the hot cell is in the upper half of the picture.
    let (cw, ch) = (img.width() / V1_COLS as u32, img.height() / V1_ROWS as u32);
    let hottest_px = img
        .enumerate_pixels()
        .filter(|(_, _, p)| close(p.0, heat_colour(1.0), TOLERANCE))
        .map(|(x, y, _)| (x / cw, y / ch))
        .next()
        .expect("a pixel in the hottest colour");
    assert_eq!(
        hottest_px,
        (30, (V1_ROWS - 1 - 22) as u32),
        "hot cell's place on screen"
    );
    check_every_cell(&img, V1_COLS, V1_ROWS, &m1, "uav1");
    check_every_cell(
        &map_shot(&page, V2, V2_COLS, V2_ROWS),
        V2_COLS,
        V2_ROWS,
        &v2_map(),
        "uav2",
    );

    // A map delta arrives: the page fetches the new version and redraws.
    let hot_p = f64::from(max) * 2.0;
    s.fleet
        .lock()
        .expect("fleet")
        .apply(&GroundEvent::Map(MapDelta {
            vehicle: V1.into(),
            version: 8,
            base_version: 7,
            scale: 1.0,
            cells: vec![(V1_ZERO, hot_p)],
            searched: 0.5,
        }))
        .expect("delta applies");
    page.wait_for(&format!("canvas#map-{V1}[data-map-version=\"8\"]"), WAIT)
        .expect("uav1's map redrawn");
    let img = map_shot(&page, V1, V1_COLS, V1_ROWS);
    assert!(close(
        cell_pixel(&img, V1_COLS, V1_ROWS, V1_ZERO),
        heat_colour(1.0),
        TOLERANCE
    ));
    assert!(close(
        cell_pixel(&img, V1_COLS, V1_ROWS, V1_HOT),
        heat_colour(0.5),
        TOLERANCE
    ));

    let pid = chrome.pid();
    drop(page);
    drop(chrome);
    assert!(
        !std::path::Path::new(&format!("/proc/{pid}")).exists(),
        "Chromium {pid} still running"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "took {:?}",
        t0.elapsed()
    );
}

#[test]
fn the_overlay_and_the_panel_show_path_drone_waypoint_alerts_stages_and_replies() {
    let s = setup();
    let (_chrome, page) = open(&s);
    page.wait_for(&format!("canvas#overlay-{V1}[data-pose-look=\"4\"]"), WAIT)
        .expect("uav1's overlay drawn");
    page.wait_for(&format!("canvas#map-{V1}[data-map-version=\"7\"]"), WAIT)
        .expect("uav1's map drawn");
    let img = decode(
        &page
            .screenshot_png(&format!("canvas#map-{V1}"))
            .expect("screenshot"),
    );
    let (cols, rows) = (V1_COLS, V1_ROWS);
    let drone = cell_pixel(&img, cols, rows, V1_PATH[3]);
    assert!(close(drone, [255, 0, 255], 8), "drone marker: {drone:?}");
    assert!(
        cell_has(&img, cols, rows, V1_NEXT, [0, 229, 255], 40),
        "next waypoint ring"
    );
    assert!(
        cell_has(&img, cols, rows, V1_PATH[1], [255, 59, 48], 40),
        "open alert's box"
    );
    // Path through cell centres 1 → 2: the midpoint of that segment is white-ish.
    let (a, b) = (V1_PATH[0], V1_PATH[1]);
    let (cw, ch) = (img.width() / cols as u32, img.height() / rows as u32);
    let centre = |c: u32| {
        let (col, row) = (c % cols as u32, c / cols as u32);
        (
            f64::from(col * cw) + f64::from(cw) / 2.0,
            f64::from((rows as u32 - 1 - row) * ch) + f64::from(ch) / 2.0,
        )
    };
    let (pa, pb) = (centre(a), centre(b));
    let mid = img
        .get_pixel(((pa.0 + pb.0) / 2.0) as u32, ((pa.1 + pb.1) / 2.0) as u32)
        .0;
    assert!(
        mid.iter().all(|&c| c > 180),
        "path line at the segment's middle: {mid:?}"
    );
    // Away from the overlay the heat map shows through.
    let far = cell_pixel(&img, cols, rows, V1_ZERO);
    assert!(
        close(far, heat_colour(0.0), TOLERANCE),
        "heat map under a clear overlay: {far:?}"
    );

    let text = |sel: &str| {
        page.eval(&format!("document.querySelector({sel:?})?.textContent"))
            .expect("text")
    };
    assert_eq!(text(&format!("#vehicle-{V1} .stat-time")), "1:23");
    assert_eq!(text(&format!("#vehicle-{V1} .stat-energy")), "12.3 kJ");
    assert_eq!(text(&format!("#vehicle-{V1} .stat-searched")), "42.5 %");
    assert_eq!(
        text(&format!("#vehicle-{V1} .stat-next")),
        "look 5 → cell 1060"
    );
    assert_eq!(text(&format!("#vehicle-{V1} .state")), "running");
    assert!(
        text(&format!("#vehicle-{V1} .reply.refused"))
            .as_str()
            .unwrap_or("")
            .contains("look 3 is closed already"),
        "refusal with its reason"
    );
    page.wait_for(
        &format!("#vehicle-{V1} .stage.alive[data-stage=\"detector\"]"),
        WAIT,
    )
    .expect("detector alive");
    s.fleet
        .lock()
        .expect("fleet")
        .apply(&GroundEvent::Stage {
            vehicle: V1.into(),
            stage: "detector".into(),
            alive: false,
        })
        .expect("applies");
    page.wait_for(
        &format!("#vehicle-{V1} .stage.dead[data-stage=\"detector\"]"),
        WAIT,
    )
    .expect("detector shown dead");
    // Open alerts carry buttons and their photo; the rejected one shows no buttons.
    page.wait_until(
        &format!("document.querySelector('#alert-{V1}-2 img')?.naturalWidth"),
        WAIT,
    )
    .expect("photo loaded");
    assert_eq!(
        page.eval(&format!(
            "document.querySelector('#alert-{V1}-2 img').naturalHeight"
        ))
        .expect("height"),
        48
    );
    assert_eq!(
        page.eval(&format!(
            "getComputedStyle(document.querySelector('#alert-{V1}-3 .buttons')).display"
        ))
        .expect("display"),
        "none",
        "a closed alert has no buttons"
    );
    assert_eq!(
        page.eval(&format!(
            "document.querySelectorAll('#vehicle-{V1} button.confirm').length"
        ))
        .expect("count"),
        3
    );
}

#[test]
fn confirm_and_reject_clicks_send_the_command_of_their_alert() {
    let s = setup();
    let (_chrome, page) = open(&s);
    let confirm = format!("button.confirm[data-vehicle=\"{V1}\"][data-look=\"2\"]");
    page.wait_for(&confirm, WAIT).expect("confirm button");
    page.click(&confirm).expect("click confirm");
    let (vehicle, c) = s.sent.recv_timeout(WAIT).expect("a command sent");
    assert_eq!(vehicle, V1);
    assert_eq!(
        (c.kind, c.look, c.cell),
        (CommandKind::Confirm, Some(2), Some(V1_PATH[1]))
    );
    {
        let f = s.fleet.lock().expect("fleet");
        let p = f.pending.get(&c.id).expect("confirm pending");
        assert_eq!((p.vehicle.as_str(), &p.command), (V1, &c));
    }
    page.wait_until(
        &format!(
            "document.querySelector('#vehicle-{V1} .notice').textContent.includes('#{}')",
            c.id
        ),
        WAIT,
    )
    .expect("the page shows the command's id");
    page.wait_until(
        &format!("document.querySelector({confirm:?}).disabled"),
        WAIT,
    )
    .expect("no second verdict while one is pending");

    let reject = format!("button.reject[data-vehicle=\"{V2}\"][data-look=\"7\"]");
    page.wait_for(&reject, WAIT).expect("reject button");
    page.click(&reject).expect("click reject");
    let (vehicle, r) = s.sent.recv_timeout(WAIT).expect("a command sent");
    assert_eq!(vehicle, V2);
    assert_eq!(
        (r.kind, r.look, r.cell),
        (CommandKind::Reject, Some(7), Some(35))
    );
    assert_ne!(r.id, c.id);
    assert!(s.fleet.lock().expect("fleet").pending.contains_key(&r.id));
    assert!(
        s.sent.recv_timeout(Duration::from_millis(700)).is_err(),
        "one command per click"
    );
}
