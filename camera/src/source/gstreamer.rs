//! A live camera through a GStreamer pipeline: the mission's `camera.pipeline` up to the raw
//! video, then conversion and scaling to the output, then an `appsink` the camera pulls from.

use super::{FlightWatch, FrameSource, OutputSpec, Shot, arrival_time_ns};
use crate::CameraError;
use ::gstreamer as gst;
use ::gstreamer::prelude::*;
use gstreamer_app::AppSink;
use gstreamer_video::{VideoFormat, VideoFrameExt, VideoFrameRef, VideoInfo};
use messages::{PixelFormat, Waypoint};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Longest wait for the pipeline to reach PLAYING, and for a frame captured after a call to
/// [`FrameSource::capture`] (or [`crate::check_frames`]) to arrive.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(5);

/// Longest single wait on the sink, so that [`FlightWatch::keep_flying`] is called at least
/// every 50 ms (40 ms of waiting leaves room for the copy of a frame).
const STOP_CHECK: Duration = Duration::from_millis(40);

/// Why a capture failed when the stream ended.
const ENDED: &str = "the stream ended (end of stream): a file or a still image plays once; \
                     end a still image's pipeline with `imagefreeze`, or use a looping or live \
                     source";

/// Name of the `appsink` the camera adds at the end of the pipeline.
const SINK_NAME: &str = "camera_gstsource_sink";

/// `gstreamer::init()`, once per process; its error, if any, for every caller.
fn init() -> Result<(), CameraError> {
    static INIT: OnceLock<Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| gst::init().map_err(|e| e.to_string()))
        .clone()
        .map_err(|e| CameraError::Config(format!("GStreamer cannot be initialised: {e}")))
}

/// A live camera (or any video) through a GStreamer pipeline.
///
/// [`GstSource::new`] runs `<pipeline> ! videoconvert ! videoscale add-borders=false !
/// video/x-raw,format=GRAY8|RGB,width=W,height=H,pixel-aspect-ratio=1/1 ! appsink
/// max-buffers=1 drop=true sync=false` (see [`GstSource::launch_line`]):
///
/// - The whole picture is scaled to exactly W×H with square output pixels, as
///   [`super::FrameSet`] does with a folder's images: no black borders and no crop, so a source
///   of another display aspect ratio (or with non-square pixels) is stretched. Without
///   `pixel-aspect-ratio=1/1` videoscale would keep the display aspect ratio by declaring
///   non-square output pixels, and with its default `add-borders=true` it would letterbox.
/// - No `videorate` and no framerate in the caps: frames come at the source's own rate (any
///   rate, also a variable one), and the sink keeps only the newest (`drop=true`), so a live
///   camera is never held up by the camera stage, which takes a frame only per waypoint.
///   `sync=false`: a frame reaches the sink as soon as it is converted, not at its clock time.
/// - A pipeline that is not live (a file, `videotestsrc` without `is-live=true`) would then
///   run flat out, converting frames nobody takes; for it the sink is switched to
///   `drop=false` once the pipeline plays, so the pipeline waits for the camera instead.
/// - Gray8 is the source's luma as videoconvert gives it: from a YUV source, its Y as it is,
///   so a limited-range source (most YUV cameras, `videotestsrc`) gives 16..=235 and a
///   full-range one (a JPEG) 0..=255, where [`super::FrameSet`] always spans 0..=255.
///
/// [`FrameSource::capture`] writes the first frame *captured after the call* (the camera
/// triggers on arrival at a waypoint): the frame queued in the sink is dropped, and for a live
/// pipeline every frame whose capture time lies before the call is dropped too. It does not
/// fly: the shot's mission time is [`arrival_time_ns`] of the waypoint, and
/// [`Shot::captured_unix_ns`] is the frame's capture time on the wall clock (see
/// [`GstSource::capture_clock_time`] and [`GstSource::clock_to_unix_ns`]).
///
/// Dropping it sets the pipeline to NULL, which releases the device.
pub struct GstSource {
    pipeline: gst::Pipeline,
    sink: AppSink,
    bus: gst::Bus,
    clock: gst::Clock,
    base_time: gst::ClockTime,
    live: bool,
    spec: OutputSpec,
    text: String,
    frames: u64,
}

impl std::fmt::Debug for GstSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GstSource")
            .field("pipeline", &self.text)
            .field("spec", &self.spec)
            .field("live", &self.live)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl GstSource {
    /// The whole pipeline [`GstSource::new`] runs for the user's `pipeline` (gst-launch-1.0
    /// syntax, up to the raw video) and the output `spec`.
    pub fn launch_line(pipeline: &str, spec: OutputSpec) -> String {
        let format = match spec.format {
            PixelFormat::Rgb8 => "RGB",
            _ => "GRAY8",
        };
        format!(
            "{} ! videoconvert ! videoscale add-borders=false ! \
             video/x-raw,format={format},width={},height={},pixel-aspect-ratio=1/1 ! \
             appsink name={SINK_NAME} max-buffers=1 drop=true sync=false enable-last-sample=false",
            pipeline.trim(),
            spec.width,
            spec.height
        )
    }

    /// Parses and starts `pipeline` (the mission's `camera.pipeline`: gst-launch-1.0 syntax up
    /// to the camera's raw video, e.g. `v4l2src device=/dev/video0`) converted and scaled to
    /// `spec`, and waits (at most [`FRAME_TIMEOUT`]) until it plays.
    ///
    /// A pipeline that does not parse (an element that does not exist, bad syntax), that does
    /// not reach PLAYING in time, or that posts an error while starting (a missing file, a
    /// busy device) is a [`CameraError::Config`] naming the pipeline, with GStreamer's message.
    pub fn new(pipeline: &str, spec: OutputSpec) -> Result<GstSource, CameraError> {
        init()?;
        let text = pipeline.trim().to_owned();
        let config =
            |what: &str| CameraError::Config(format!("GStreamer pipeline `{text}` {what}"));
        if text.is_empty() {
            return Err(CameraError::Config("camera.pipeline is empty".into()));
        }
        if !matches!(spec.format, PixelFormat::Gray8 | PixelFormat::Rgb8) {
            return Err(config(&format!(
                "cannot give {} frames: use Gray8 or RGB8",
                spec.format
            )));
        }
        let line = GstSource::launch_line(&text, spec);
        let element = gst::parse::launch_full(&line, None, gst::ParseFlags::FATAL_ERRORS)
            .map_err(|e| config(&format!("does not parse: {}", e.message())))?;
        let pipeline = element
            .downcast::<gst::Pipeline>()
            .map_err(|_| config("is not a pipeline"))?;
        match start(&pipeline) {
            Ok((sink, bus, clock, base_time, live)) => Ok(GstSource {
                pipeline,
                sink,
                bus,
                clock,
                base_time,
                live,
                spec,
                text,
                frames: 0,
            }),
            Err(message) => {
                // Whatever state it reached, it must not keep the device or its threads.
                let _ = pipeline.set_state(gst::State::Null);
                Err(config(&message))
            }
        }
    }

    /// The user's pipeline text (without what the camera adds).
    pub fn pipeline(&self) -> &str {
        &self.text
    }

    /// Whether the pipeline is live (a camera, `videotestsrc is-live=true`), by GStreamer's
    /// latency query upstream of the sink once it played. A live pipeline's frames carry their capture time.
    pub fn is_live(&self) -> bool {
        self.live
    }

    /// Frames captured so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// When `sample` was captured, on the pipeline's clock (nanoseconds of
    /// [`gstreamer::prelude::ClockExt::time`]).
    ///
    /// For a live pipeline this is the buffer's PTS turned into running time by the sample's
    /// segment, plus the pipeline's base time: a live source stamps each buffer with the running
    /// time of its capture (running time = clock time − base time while playing). A time in the
    /// future is clamped to now. For a pipeline that is not live, or a buffer without a PTS,
    /// the PTS says nothing about the clock (a file's frames are numbered from 0 and are made
    /// as fast as they are taken), so it is the clock's time now, when the frame arrived.
    pub fn capture_clock_time(&self, sample: &gst::Sample) -> gst::ClockTime {
        let now = self.clock.time();
        if !self.live {
            return now;
        }
        let running = sample.buffer().and_then(|b| b.pts()).and_then(|pts| {
            let segment = sample.segment()?.downcast_ref::<gst::ClockTime>()?;
            segment.to_running_time(pts)
        });
        match running {
            Some(running) => (self.base_time + running).min(now),
            None => now,
        }
    }

    /// `clock_time` (nanoseconds of the pipeline clock) on the wall clock, nanoseconds since
    /// the Unix epoch; `None` before the epoch or past `u64::MAX`.
    ///
    /// The pipeline clock (usually GStreamer's system clock, `CLOCK_MONOTONIC`) has no fixed
    /// relation to the wall clock, so the two are read together: the pipeline clock just before
    /// and just after `SystemTime::now()`, their midpoint standing for the instant of
    /// `SystemTime::now()`. Then unix = now_unix − (now_clock − clock_time). The difference is a
    /// frame's latency (milliseconds), so the clocks' drift over it is negligible, and a step of
    /// the wall clock (NTP) moves the result as it moves `SystemTime::now()`.
    pub fn clock_to_unix_ns(&self, clock_time: gst::ClockTime) -> Option<u64> {
        let before = self.clock.time().nseconds();
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .ok()?
            .as_nanos() as i128;
        let after = self.clock.time().nseconds();
        let clock_now = i128::from(before) + (i128::from(after) - i128::from(before)) / 2;
        let unix = wall - (clock_now - i128::from(clock_time.nseconds()));
        u64::try_from(unix).ok()
    }

    /// A failure of the running pipeline, naming it.
    fn stream_error(&self, message: String) -> CameraError {
        CameraError::Stream {
            pipeline: self.text.clone(),
            message,
        }
    }

    /// An error or end of stream posted on the bus since the last look; warnings are logged.
    fn check_bus(&self) -> Result<(), CameraError> {
        use gst::MessageType as T;
        while let Some(msg) = self.bus.pop_filtered(&[T::Error, T::Eos, T::Warning]) {
            match msg.view() {
                gst::MessageView::Error(e) => {
                    return Err(self.stream_error(error_text(
                        msg.src(),
                        &e.error(),
                        e.debug().as_deref(),
                    )));
                }
                gst::MessageView::Eos(_) => {
                    return Err(self.stream_error(ENDED.into()));
                }
                gst::MessageView::Warning(w) => {
                    tracing::warn!(
                        "GStreamer pipeline `{}`: {}",
                        self.text,
                        error_text(msg.src(), &w.error(), w.debug().as_deref())
                    );
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Copies `sample`'s frame into `out` row by row, honouring the buffer's stride.
    fn copy(&self, sample: &gst::Sample, out: &mut [u8]) -> Result<(), CameraError> {
        let bad = |what: String| self.stream_error(what);
        let caps = sample
            .caps()
            .ok_or_else(|| bad("a frame came without caps".into()))?;
        let info = VideoInfo::from_caps(caps)
            .map_err(|e| bad(format!("a frame's caps {caps} are not raw video: {e}")))?;
        let buffer = sample
            .buffer()
            .ok_or_else(|| bad("a sample came without a buffer".into()))?;
        let frame = VideoFrameRef::from_buffer_ref_readable(buffer, &info)
            .map_err(|e| bad(format!("a frame cannot be mapped: {e}")))?;
        let format = match self.spec.format {
            PixelFormat::Rgb8 => VideoFormat::Rgb,
            _ => VideoFormat::Gray8,
        };
        if (frame.format(), frame.width(), frame.height())
            != (format, self.spec.width, self.spec.height)
        {
            return Err(bad(format!(
                "a frame is {:?} {}x{}, not {format:?} {}x{}",
                frame.format(),
                frame.width(),
                frame.height(),
                self.spec.width,
                self.spec.height
            )));
        }
        let row = self.spec.stride() as usize;
        let stride = frame.plane_stride().first().copied().unwrap_or(0);
        let stride = usize::try_from(stride)
            .ok()
            .filter(|&s| s >= row)
            .ok_or_else(|| bad(format!("a frame's stride {stride} is below its row, {row}")))?;
        let data = frame
            .plane_data(0)
            .map_err(|e| bad(format!("a frame's pixels cannot be read: {e}")))?;
        for (y, dst) in out.chunks_exact_mut(row).enumerate() {
            let src = data
                .get(y * stride..y * stride + row)
                .ok_or_else(|| bad(format!("a frame's buffer ends at row {y}")))?;
            dst.copy_from_slice(src);
        }
        Ok(())
    }
}

impl Drop for GstSource {
    fn drop(&mut self) {
        // Synchronous: when it returns the device is closed and the streaming threads stopped.
        let _ = self.pipeline.set_state(gst::State::Null);
    }
}

/// What the pipeline's start gave: its sink, bus, clock, base time and liveness.
type Started = (AppSink, gst::Bus, gst::Clock, gst::ClockTime, bool);

/// Sets `pipeline` to PLAYING and waits (at most [`FRAME_TIMEOUT`]) until it plays; the error
/// is GStreamer's message. The caller sets the pipeline to NULL on an error.
fn start(pipeline: &gst::Pipeline) -> Result<Started, String> {
    let sink = pipeline
        .by_name(SINK_NAME)
        .and_then(|e| e.downcast::<AppSink>().ok())
        .ok_or("has no appsink at its end")?;
    let bus = pipeline.bus().ok_or("has no bus")?;
    let failed = |what: &str| {
        let reason = bus_error(&bus).unwrap_or_else(|| "no message from GStreamer".into());
        format!("{what}: {reason}")
    };
    if pipeline.set_state(gst::State::Playing).is_err() {
        return Err(failed("cannot start"));
    }
    let deadline = Instant::now() + FRAME_TIMEOUT;
    loop {
        if let Some(reason) = bus_error(&bus) {
            return Err(format!("cannot start: {reason}"));
        }
        let (result, current, _pending) = pipeline.state(gst::ClockTime::from_mseconds(50));
        match result {
            Err(_) => return Err(failed("cannot start")),
            Ok(gst::StateChangeSuccess::Success | gst::StateChangeSuccess::NoPreroll)
                if current == gst::State::Playing =>
            {
                break;
            }
            Ok(_) if Instant::now() >= deadline => {
                return Err(format!(
                    "did not reach PLAYING within {} s (it is {current:?})",
                    FRAME_TIMEOUT.as_secs()
                ));
            }
            Ok(_) => {}
        }
    }
    let clock = pipeline.clock().ok_or("plays without a clock")?;
    let base_time = pipeline.base_time().ok_or("plays without a base time")?;
    // Asked upstream of the sink: the sink itself answers "not live" since it does not sync.
    let mut query = gst::query::Latency::new();
    let live = sink
        .static_pad("sink")
        .is_some_and(|pad| pad.peer_query(&mut query))
        && query.result().0;
    if !live {
        // Not live: let the pipeline wait for the camera instead of converting frames flat out.
        sink.set_drop(false);
    }
    Ok((sink, bus, clock, base_time, live))
}

/// The first error on `bus`, if one was posted (other messages are discarded).
fn bus_error(bus: &gst::Bus) -> Option<String> {
    let msg = bus.pop_filtered(&[gst::MessageType::Error])?;
    match msg.view() {
        gst::MessageView::Error(e) => Some(error_text(msg.src(), &e.error(), e.debug().as_deref())),
        _ => None,
    }
}

/// GStreamer's error or warning as one line: the element, the message, the debug detail.
fn error_text(src: Option<&gst::Object>, error: &gst::glib::Error, debug: Option<&str>) -> String {
    let from = src.map_or_else(|| "the pipeline".to_owned(), |s| s.name().to_string());
    match debug {
        Some(d) if !d.is_empty() => format!("{from}: {error} ({})", d.replace('\n', " ")),
        _ => format!("{from}: {error}"),
    }
}

impl FrameSource for GstSource {
    fn spec(&self) -> OutputSpec {
        self.spec
    }

    fn capture(
        &mut self,
        w: &Waypoint,
        out: &mut [u8],
        watch: &mut FlightWatch<'_>,
    ) -> Result<Shot, CameraError> {
        let called = self.clock.time();
        self.check_bus()?;
        // What waits in the sink was captured before the call.
        while self.sink.try_pull_sample(gst::ClockTime::ZERO).is_some() {}
        let deadline = Instant::now() + FRAME_TIMEOUT;
        let mut early = 0u64;
        loop {
            if !watch.keep_flying() {
                return Err(CameraError::Stopped {
                    sequence: w.sequence,
                });
            }
            self.check_bus()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let early = if early > 0 {
                    format!(
                        "; {early} frames came, all captured before the call (their \
                         timestamps do not follow the pipeline clock?)"
                    )
                } else {
                    String::new()
                };
                return Err(self.stream_error(format!(
                    "no frame captured within {} s of waypoint {}{early}",
                    FRAME_TIMEOUT.as_secs(),
                    w.sequence
                )));
            }
            let wait = gst::ClockTime::from_nseconds(left.min(STOP_CHECK).as_nanos() as u64);
            let Some(sample) = self.sink.try_pull_sample(wait) else {
                if self.sink.is_eos() {
                    self.check_bus()?;
                    return Err(self.stream_error(ENDED.into()));
                }
                continue;
            };
            let captured = self.capture_clock_time(&sample);
            if captured < called {
                early += 1;
                continue;
            }
            self.copy(&sample, out)?;
            self.frames += 1;
            return Ok(Shot {
                mission_time_ns: arrival_time_ns(w),
                label: format!("gstreamer/{}", self.frames),
                captured_unix_ns: self.clock_to_unix_ns(captured),
            });
        }
    }
}
