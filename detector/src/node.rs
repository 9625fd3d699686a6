//! The detector stage process: camera frames in over iceoryx2 shared memory, one
//! [`Detection`] per frame out.
//!
//! [`Stage::open`] loads the model and opens the vehicle's services (node `<vehicle>-detector`);
//! [`Stage::run`] runs the transport's [`run_loop`]: it sleeps on the frame event (no
//! polling), drains every frame waiting, checks each header against the mission's camera ([`check_frame`]), classifies the
//! frame straight from shared memory ([`crate::Detector::classify_frame`], tiles are views) and
//! publishes the best tile's verdict. A frame that fails the check is refused with one line on
//! stderr and the stage carries on; it stops when the stop flag is set.
//!
//! iceoryx2 ports are not `Send`: open and run a [`Stage`] on the same thread.

use crate::DetectorError;
use crate::model::{FrameAnswer, FrameModel};
use messages::{
    Detection, FrameError, FrameHeader, FrameRef, MAX_PERSONS, PersonBox, PixelFormat, WIRE_VERSION,
};
use mission::MissionFile;
use mission::grid::GeoOrigin;
use mission::projection::{CameraModel, CameraPose, ground_point};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use transport::{
    Flow, FrameInbox, HeartbeatSender, Link, Outbox, StageLoop, TransportError, run_loop,
};

/// The node name's stage part: the node is `<vehicle>-detector`.
pub const STAGE_NAME: &str = "detector";

/// Why the stage could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The model could not be loaded or run.
    #[error(transparent)]
    Detector(#[from] DetectorError),
    /// The shared-memory services failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

impl NodeError {
    /// Whether a restart would meet the same error (launch does not restart the stage).
    pub fn is_configuration(&self) -> bool {
        matches!(self, NodeError::Transport(e) if e.is_incurable())
    }
}

/// The frames the camera was told to send (the mission's `camera` section).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExpectedFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel format.
    pub format: PixelFormat,
}

/// What the stage needs from the mission file.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeConfig {
    /// Vehicle id (names the services).
    pub vehicle: String,
    /// The ONNX model; its card is beside it with `.json`.
    pub model: PathBuf,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// Overlap of neighbouring tiles, in [0, 0.9].
    pub tile_overlap: f64,
    /// The camera's frames.
    pub frame: ExpectedFrame,
    /// The camera's geometry, for where a person seen lies on the ground.
    pub camera: CameraModel,
    /// The area's geographic origin, for the ground point's latitude and longitude.
    pub origin: Option<GeoOrigin>,
}

impl NodeConfig {
    /// The stage's settings from a loaded (checked) mission.
    pub fn from_mission(m: &MissionFile) -> Result<Self, NodeError> {
        Ok(Self {
            vehicle: m.vehicle.clone(),
            model: m.detector.model.clone(),
            threads: m.detector.threads,
            tile_overlap: m.detector.tile_overlap,
            frame: ExpectedFrame {
                width: m.camera.width,
                height: m.camera.height,
                format: m.camera.format.pixel_format(),
            },
            camera: CameraModel::from_mission(m),
            origin: match (m.area.origin_lat_deg, m.area.origin_lon_deg) {
                (Some(lat_deg), Some(lon_deg)) => Some(GeoOrigin { lat_deg, lon_deg }),
                _ => None,
            },
        })
    }
}

/// Why a received frame is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The sender speaks another wire version.
    #[error("wire version {got}, expected {expected}")]
    Version {
        /// The header's version.
        got: u32,
        /// [`WIRE_VERSION`].
        expected: u32,
    },
    /// The size is not the mission camera's.
    #[error("size {got_width}x{got_height}, the mission's camera sends {width}x{height}")]
    Size {
        /// The header's width.
        got_width: u32,
        /// The header's height.
        got_height: u32,
        /// The expected width.
        width: u32,
        /// The expected height.
        height: u32,
    },
    /// The pixel format is not the mission camera's (or not a format at all).
    #[error("pixel format {got}, the mission's camera sends {expected}")]
    Format {
        /// The header's format (name, or the raw value when unknown).
        got: String,
        /// The expected format.
        expected: PixelFormat,
    },
    /// The stride or the buffer does not fit the header.
    #[error("{0}")]
    Layout(#[from] FrameError),
}

/// Checks a received header and its payload against the mission's camera and returns the frame
/// as a view of the payload (no copy): wire version, size, format, stride ≥ width × bpp, and a
/// buffer long enough for the stride.
pub fn check_frame<'a>(
    header: &FrameHeader,
    payload: &'a [u8],
    expected: &ExpectedFrame,
) -> Result<FrameRef<'a>, Refusal> {
    if header.version != WIRE_VERSION {
        return Err(Refusal::Version {
            got: header.version,
            expected: WIRE_VERSION,
        });
    }
    if header.width != expected.width || header.height != expected.height {
        return Err(Refusal::Size {
            got_width: header.width,
            got_height: header.height,
            width: expected.width,
            height: expected.height,
        });
    }
    match header.format() {
        Ok(f) if f == expected.format => {}
        Ok(f) => {
            return Err(Refusal::Format {
                got: f.to_string(),
                expected: expected.format,
            });
        }
        Err(_) => {
            return Err(Refusal::Format {
                got: format!("value {}", header.pixel_format),
                expected: expected.format,
            });
        }
    }
    Ok(FrameRef::new(*header, payload)?)
}

/// The detection message for `header`'s frame and the model's `answer`: its score and verdict,
/// the best tile, and each reported person with the ground point of its box centre (from the
/// frame's pose and attitude through `camera`, in WGS84 when the area has an `origin`).
pub fn detection(
    header: &FrameHeader,
    answer: &FrameAnswer,
    model_id: &str,
    camera: &CameraModel,
    origin: Option<&GeoOrigin>,
) -> Detection {
    let mut d = Detection {
        frame_sequence: header.sequence,
        waypoint_sequence: header.waypoint_sequence,
        capture_timestamp_ns: header.timestamp_ns,
        score: answer.score,
        threshold: answer.threshold,
        cell: header.cell,
        class_index: answer.class_index as u32,
        positive: u32::from(answer.positive),
        tile_x: answer.tile.x,
        tile_y: answer.tile.y,
        tile_width: answer.tile.width,
        tile_height: answer.tile.height,
        tiles: answer.tiles as u32,
        ..Detection::default()
    };
    let pose = CameraPose::from_header(header);
    for (slot, p) in d
        .persons
        .iter_mut()
        .zip(answer.persons.iter().take(MAX_PERSONS))
    {
        *slot = PersonBox {
            centre_x_px: p.centre_x,
            centre_y_px: p.centre_y,
            width_px: p.width,
            height_px: p.height,
            score: p.score,
            ..PersonBox::default()
        };
        if let Some(g) = ground_point(camera, &pose, f64::from(p.centre_x), f64::from(p.centre_y)) {
            (slot.east_m, slot.north_m) = (g.east_m, g.north_m);
            if let Some(o) = origin {
                (slot.latitude_deg, slot.longitude_deg) = o.to_geo(g.east_m, g.north_m);
            }
        }
        d.person_count += 1;
    }
    d.set_model_id(model_id);
    d
}

/// Counts of what a stage did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStats {
    /// Frames received.
    pub received: u64,
    /// Frames refused by [`check_frame`].
    pub refused: u64,
    /// Detections published.
    pub published: u64,
    /// Positive detections among them.
    pub positive: u64,
}

/// A running detector stage: the model and the vehicle's frame and detection services.
pub struct Stage {
    model: FrameModel,
    config: NodeConfig,
    frames: FrameInbox,
    detections: Outbox<Detection>,
    stats: NodeStats,
    heartbeat: HeartbeatSender,
    _link: Link,
}

impl std::fmt::Debug for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stage")
            .field("config", &self.config)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Stage {
    /// Loads the model with `config.threads` threads, then opens node `<vehicle>-detector`, the
    /// frame subscriber and the detection publisher.
    pub fn open(config: &NodeConfig) -> Result<Self, NodeError> {
        let f = &config.frame;
        let model = FrameModel::load(
            &config.model,
            config.threads,
            config.tile_overlap,
            f.width,
            f.height,
        )?;
        let link = Link::open(&config.vehicle, STAGE_NAME)?;
        let frames = link.frame_inbox()?;
        let detections = link.outbox::<Detection>()?;
        Ok(Self {
            model,
            config: config.clone(),
            frames,
            detections,
            stats: NodeStats::default(),
            heartbeat: HeartbeatSender::open(&link)?,
            _link: link,
        })
    }

    /// The loaded model.
    pub fn model(&self) -> &FrameModel {
        &self.model
    }

    /// What the stage has done so far.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }

    /// One line describing the stage's set-up, for its start-up log.
    pub fn describe(&self) -> String {
        let f = &self.config.frame;
        format!(
            "{}, {} threads, {}x{} {} frames, threshold {:.2}, camera tilt {:.0}°, vehicle {}",
            self.model.describe(f.width, f.height),
            self.config.threads,
            f.width,
            f.height,
            f.format,
            self.model.threshold(),
            self.config.camera.tilt_deg(),
            self.config.vehicle
        )
    }

    /// Serves frames until `stop` is set (the transport's [`run_loop`]); returns the counts.
    /// Transport and model failures end the loop with an error (launch restarts the stage); a
    /// bad frame does not.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<NodeStats, NodeError> {
        run_loop(self, stop)?;
        Ok(self.stats)
    }

    fn handle(
        &mut self,
        header: &FrameHeader,
        payload: &[u8],
        received: Instant,
    ) -> Result<(), NodeError> {
        let frame = match check_frame(header, payload, &self.config.frame) {
            Ok(f) => f,
            Err(why) => {
                self.stats.refused += 1;
                tracing::warn!("refused frame {}: {why}", header.sequence);
                return Ok(());
            }
        };
        let answer = self.model.judge(&frame)?;
        let mut d = detection(
            header,
            &answer,
            self.model.name(),
            &self.config.camera,
            self.config.origin.as_ref(),
        );
        d.latency_ns = u64::try_from(received.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.detections.send(d)?;
        self.stats.published += 1;
        if answer.positive {
            self.stats.positive += 1;
            if let Some(p) = d.best_person() {
                tracing::debug!(
                    "frame {} cell {}: {} {:.2} at pixel ({:.0}, {:.0}), ground ({:.1}, {:.1}) m",
                    header.sequence,
                    header.cell,
                    self.model.class_name(answer.class_index),
                    answer.score,
                    p.centre_x_px,
                    p.centre_y_px,
                    p.east_m,
                    p.north_m
                );
            }
        }
        Ok(())
    }
}

impl StageLoop for Stage {
    type Error = NodeError;

    fn wait(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.frames.wait(timeout)
    }

    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        Some(&mut self.heartbeat)
    }

    /// Classifies every frame waiting and publishes its detection.
    fn turn(&mut self) -> Result<Flow, NodeError> {
        while let Some(sample) = self.frames.receive()? {
            let received = Instant::now();
            self.stats.received += 1;
            let header = *sample.user_header();
            self.handle(&header, sample.payload(), received)?;
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Tile;
    use crate::persons::Person;

    const GRAY: ExpectedFrame = ExpectedFrame {
        width: 640,
        height: 512,
        format: PixelFormat::Gray8,
    };

    #[test]
    fn a_good_frame_passes_as_a_view_of_the_payload() {
        let payload = vec![3u8; 640 * 512];
        let h = FrameHeader::packed(640, 512, PixelFormat::Gray8);
        let f = check_frame(&h, &payload, &GRAY).expect("good frame");
        assert!(std::ptr::eq(f.data(), payload.as_slice()));
        // A wider stride with a long enough buffer is fine too.
        let mut h2 = h;
        h2.stride = 700;
        let payload = vec![0u8; 700 * 511 + 640];
        assert!(check_frame(&h2, &payload, &GRAY).is_ok());
    }

    #[test]
    fn bad_frames_are_refused_with_the_reason() {
        let payload = vec![0u8; 640 * 512 * 3];
        let good = FrameHeader::packed(640, 512, PixelFormat::Gray8);
        let cases: Vec<(FrameHeader, usize, &str)> = vec![
            (
                FrameHeader {
                    version: WIRE_VERSION + 1,
                    ..good
                },
                640 * 512,
                "wire version 3",
            ),
            (
                FrameHeader::packed(320, 256, PixelFormat::Gray8),
                320 * 256,
                "size 320x256, the mission's camera sends 640x512",
            ),
            (
                FrameHeader::packed(640, 512, PixelFormat::Rgb8),
                640 * 512 * 3,
                "pixel format RGB8",
            ),
            (
                FrameHeader {
                    pixel_format: 77,
                    ..good
                },
                640 * 512,
                "value 77",
            ),
            (
                FrameHeader {
                    stride: 600,
                    ..good
                },
                640 * 512,
                "stride 600",
            ),
            (good, 640 * 512 - 1, "needs 327680"),
            (
                FrameHeader {
                    stride: 700,
                    ..good
                },
                640 * 512,
                "stride 700",
            ),
        ];
        for (h, len, want) in cases {
            let e = check_frame(&h, &payload[..len], &GRAY).expect_err(want);
            assert!(e.to_string().contains(want), "{e} should say {want}");
        }
    }

    #[test]
    fn detection_carries_the_frame_the_verdict_and_the_ground_points() {
        let mut h = FrameHeader::packed(640, 512, PixelFormat::Gray8);
        (h.sequence, h.waypoint_sequence, h.cell, h.timestamp_ns) = (12, 5, 33, 999);
        (h.x_m, h.y_m, h.altitude_m) = (100.0, 200.0, 60.0);
        let person = |centre_x, score| Person {
            centre_x,
            centre_y: 256.0,
            width: 10.0,
            height: 20.0,
            score,
        };
        let answer = FrameAnswer {
            tile: Tile {
                x: 192,
                y: 128,
                width: 256,
                height: 256,
            },
            score: 0.8,
            class_index: 0,
            tiles: 9,
            threshold: 0.5,
            positive: true,
            persons: vec![person(320.0, 0.8), person(640.0, 0.6)],
        };
        let camera = CameraModel::new(640, 512, 32.7, 26.4, 0.0);
        let origin = GeoOrigin {
            lat_deg: 42.0,
            lon_deg: -72.0,
        };
        let d = detection(&h, &answer, "sar", &camera, Some(&origin));
        assert_eq!(
            (
                d.frame_sequence,
                d.waypoint_sequence,
                d.cell,
                d.capture_timestamp_ns
            ),
            (12, 5, 33, 999)
        );
        assert_eq!(
            (d.tile_x, d.tile_y, d.tile_width, d.tile_height),
            (192, 128, 256, 256)
        );
        assert_eq!((d.tiles, d.class_index, d.positive), (9, 0, 1));
        assert_eq!((d.score, d.threshold), (0.8, 0.5));
        assert_eq!(d.model_id(), "sar");
        assert_eq!(d.version, WIRE_VERSION);
        // The first person is at the image centre: straight below the camera; the second at
        // the right edge: 60 m × tan(16.35°) east of it.
        let persons = d.persons();
        assert_eq!(persons.len(), 2);
        assert_eq!((persons[0].east_m, persons[0].north_m), (100.0, 200.0));
        assert!((persons[1].east_m - (100.0 + 60.0 * 16.35f64.to_radians().tan())).abs() < 1e-9);
        assert_eq!(
            (persons[0].latitude_deg, persons[0].longitude_deg),
            origin.to_geo(100.0, 200.0)
        );
        assert_eq!((persons[1].width_px, persons[1].score), (10.0, 0.6));
        // Without a geographic origin the point stays local.
        let d = detection(&h, &answer, "sar", &camera, None);
        assert!(d.persons()[0].latitude_deg.is_nan());
    }
}
