//! Frame delivery from the camera to a receiver in another process: iceoryx2 shared memory
//! (the stages' `FrameOutbox` / `FrameInbox`, woken by events) against the same frames copied
//! through a Unix socket.
//!
//! `cargo run --release -p camera --example frame_delivery -- [--frames N] [--json out.json]`
//!
//! The example starts itself again as the receiver, under a vehicle id of its own. For each
//! frame the sender stamps the wall clock into the header just before sending; the receiver
//! touches one byte per 4 KiB page and takes the time, so the figure is one-way latency up to
//! pixels the receiver can read. Frames go one at a time (the next one `--gap-ms` after the
//! receiver's acknowledgement, so the receiver sleeps on its event as in flight), after a few
//! unmeasured warm-up frames. Nothing is left in shared memory
//! or running afterwards; the example checks it and fails otherwise.

use anyhow::{Context, Result, bail};
use clap::Parser;
use iceoryx2::prelude::*;
use messages::{FrameHeader, PixelFormat};
use mission::mix64;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use transport::{FrameOutbox, Link, live_nodes};

/// Frames sent before measuring (shared-memory pages are touched for the first time here).
const WARM_UP: usize = 5;
/// Bytes of the header that precedes a frame on the socket (the size of `FrameHeader`).
const SOCKET_HEADER: usize = std::mem::size_of::<FrameHeader>();
/// How long the receiver waits for one frame before reporting it lost.
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

/// Command line.
#[derive(Debug, Parser)]
struct Args {
    /// Measured frames per size and transport.
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Pause between frames, milliseconds, so that the receiver is asleep when a frame comes
    /// (as in flight, where frames are hundreds of milliseconds apart).
    #[arg(long, default_value_t = 5)]
    gap_ms: u64,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// (internal) Run as the receiver for this vehicle id.
    #[arg(long, hide = true)]
    receiver: Option<String>,
    /// (internal) The sender's Unix socket.
    #[arg(long, hide = true)]
    socket: Option<PathBuf>,
}

/// One frame size's results, microseconds.
#[derive(Debug, serde::Serialize)]
struct Row {
    frame: String,
    gap_ms: u64,
    bytes: usize,
    frames: usize,
    iceoryx2_p50_us: f64,
    iceoryx2_p99_us: f64,
    iceoryx2_lost: usize,
    socket_p50_us: f64,
    socket_p99_us: f64,
    socket_over_iceoryx2_p50: f64,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Reads one byte per 4 KiB page, as a consumer that starts working on the frame would.
fn touch_pages(data: &[u8]) {
    let mut sum = 0u8;
    for i in (0..data.len()).step_by(4096) {
        sum = sum.wrapping_add(data[i]);
    }
    std::hint::black_box(sum);
}

fn main() -> Result<()> {
    let args = Args::parse();
    match (&args.receiver, &args.socket) {
        (Some(vehicle), Some(socket)) => receiver(vehicle, socket),
        (None, None) => sender(&args),
        _ => bail!("--receiver and --socket go together"),
    }
}

// ---- receiver (the child process) ----

fn receiver(vehicle: &str, socket: &std::path::Path) -> Result<()> {
    let link = Link::open(vehicle, "receiver").context("receiver link")?;
    let inbox = link.frame_inbox().context("frame inbox")?;
    let mut stream = UnixStream::connect(socket).context("connect to the sender's socket")?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready")?;
    out.flush()?;
    let mut buf = Vec::new();
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["ipc", n] => {
                for _ in 0..n.parse::<usize>()? {
                    let answer = match receive_one(&inbox)? {
                        Some(ns) => ns.to_string(),
                        None => "lost".to_owned(),
                    };
                    writeln!(out, "{answer}")?;
                    out.flush()?;
                }
            }
            ["sock", n, bytes] => {
                buf.resize(bytes.parse::<usize>()?, 0);
                let mut header = [0u8; SOCKET_HEADER];
                for _ in 0..n.parse::<usize>()? {
                    stream.read_exact(&mut header)?;
                    stream.read_exact(&mut buf)?;
                    touch_pages(&buf);
                    let t = now_ns();
                    let sent = u64::from_le_bytes(header[..8].try_into()?);
                    writeln!(out, "{}", t.saturating_sub(sent))?;
                    out.flush()?;
                }
            }
            ["quit"] => break,
            _ => bail!("receiver: unknown command {line:?}"),
        }
    }
    Ok(())
}

/// Waits for one frame over iceoryx2 and returns its one-way latency, or None when it is lost.
fn receive_one(inbox: &transport::FrameInbox) -> Result<Option<u64>> {
    let deadline = Instant::now() + FRAME_TIMEOUT;
    loop {
        if let Some(sample) = inbox.receive()? {
            touch_pages(sample.payload());
            let t = now_ns();
            return Ok(Some(t.saturating_sub(sample.user_header().timestamp_ns)));
        }
        if Instant::now() >= deadline {
            return Ok(None);
        }
        // A failed wait (e.g. interrupted) is only a wake-up; the deadline bounds the loop.
        let _ = inbox.wait(Duration::from_millis(100));
    }
}

// ---- sender (the parent process) ----

/// The receiver process, killed if the sender stops early.
struct Receiver {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Receiver {
    fn command(&mut self, line: &str) -> Result<()> {
        writeln!(self.stdin, "{line}").context("write to the receiver")?;
        self.stdin.flush()?;
        Ok(())
    }

    /// The receiver's next answer: a latency in ns, or None for a lost frame.
    fn answer(&mut self) -> Result<Option<u64>> {
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            bail!("the receiver exited");
        }
        match line.trim() {
            "lost" => Ok(None),
            n => Ok(Some(
                n.parse().with_context(|| format!("receiver said {n:?}"))?,
            )),
        }
    }

    fn finish(mut self) -> Result<()> {
        self.command("quit")?;
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the receiver failed: {status}");
        }
        Ok(())
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A test frame: pseudo-random bytes.
fn pattern(len: usize) -> Vec<u8> {
    (0..len)
        .map(|i| mix64(i as u64 / 8).to_le_bytes()[i % 8])
        .collect()
}

fn percentile_us(sorted_ns: &[u64], p: f64) -> f64 {
    if sorted_ns.is_empty() {
        return f64::NAN;
    }
    let rank = ((p * sorted_ns.len() as f64).ceil() as usize).clamp(1, sorted_ns.len());
    sorted_ns[rank - 1] as f64 / 1e3
}

fn send_ipc(outbox: &FrameOutbox, frame: &[u8], header: FrameHeader) -> Result<()> {
    outbox
        .send_with(frame.len(), |out: &mut [u8]| {
            out.copy_from_slice(frame);
            let mut h = header;
            h.timestamp_ns = now_ns();
            Ok::<_, std::convert::Infallible>(h)
        })?
        .map_err(|e| match e {})?;
    Ok(())
}

fn sender(args: &Args) -> Result<()> {
    let vehicle = format!("fdbench{}", std::process::id());
    let socket = std::env::temp_dir().join(format!("{vehicle}.sock"));
    let _ = std::fs::remove_file(&socket);
    let listener = UnixListener::bind(&socket).context("bind the socket")?;
    let mut child = Command::new(std::env::current_exe()?)
        .arg("--receiver")
        .arg(&vehicle)
        .arg("--socket")
        .arg(&socket)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .context("start the receiver")?;
    let (stdin, stdout) = match (child.stdin.take(), child.stdout.take()) {
        (Some(i), Some(o)) => (i, o),
        _ => bail!("receiver pipes missing"),
    };
    let mut rx = Receiver {
        child,
        stdin,
        stdout: BufReader::new(stdout),
    };
    let (mut stream, _) = listener.accept().context("accept the receiver")?;
    let _ = std::fs::remove_file(&socket);
    let mut ready = String::new();
    rx.stdout.read_line(&mut ready)?;
    if ready.trim() != "ready" {
        bail!("receiver did not start: {ready:?}");
    }

    let link = Link::open(&vehicle, "camera").context("sender link")?;
    let sizes = [
        (640, 512, PixelFormat::Gray8),
        (1920, 1080, PixelFormat::Rgb8),
        (3840, 2160, PixelFormat::Rgb8),
    ];
    let n = args.frames;
    let gap = Duration::from_millis(args.gap_ms);
    let mut rows = Vec::new();
    for (w, h, format) in sizes {
        let header = FrameHeader::packed(w, h, format);
        let len = header.required_len()?;
        let frame = pattern(len);
        // iceoryx2: a publisher sized for this frame, woken receiver.
        let outbox = link.frame_outbox(len)?;
        let mut ipc = Vec::with_capacity(n);
        let mut lost = 0;
        rx.command(&format!("ipc {}", n + WARM_UP))?;
        for i in 0..n + WARM_UP {
            std::thread::sleep(gap);
            let mut hd = header;
            hd.sequence = i as u64;
            send_ipc(&outbox, &frame, hd)?;
            match rx.answer()? {
                Some(ns) if i >= WARM_UP => ipc.push(ns),
                Some(_) => {}
                None => lost += 1,
            }
        }
        drop(outbox);
        // Unix socket: the same bytes copied through the kernel.
        let mut sock = Vec::with_capacity(n);
        rx.command(&format!("sock {} {len}", n + WARM_UP))?;
        let mut head = [0u8; SOCKET_HEADER];
        for i in 0..n + WARM_UP {
            std::thread::sleep(gap);
            head[..8].copy_from_slice(&now_ns().to_le_bytes());
            stream.write_all(&head)?;
            stream.write_all(&frame)?;
            match rx.answer()? {
                Some(ns) if i >= WARM_UP => sock.push(ns),
                _ => {}
            }
        }
        ipc.sort_unstable();
        sock.sort_unstable();
        let (ipc_p50, sock_p50) = (percentile_us(&ipc, 0.5), percentile_us(&sock, 0.5));
        rows.push(Row {
            frame: format!("{w}x{h} {format}"),
            gap_ms: args.gap_ms,
            bytes: len,
            frames: n,
            iceoryx2_p50_us: ipc_p50,
            iceoryx2_p99_us: percentile_us(&ipc, 0.99),
            iceoryx2_lost: lost,
            socket_p50_us: sock_p50,
            socket_p99_us: percentile_us(&sock, 0.99),
            socket_over_iceoryx2_p50: sock_p50 / ipc_p50,
        });
    }
    drop(stream);
    rx.finish()?;
    drop(link);

    println!(
        "one-way frame delivery, {n} frames per row, {} ms apart (µs; receiver touches one byte per 4 KiB page)",
        args.gap_ms
    );
    println!(
        "| frame | bytes | iceoryx2 p50 | iceoryx2 p99 | lost | socket p50 | socket p99 | socket / iceoryx2 (p50) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {:.0} | {:.0} | {} | {:.0} | {:.0} | {:.1}× |",
            r.frame,
            r.bytes,
            r.iceoryx2_p50_us,
            r.iceoryx2_p99_us,
            r.iceoryx2_lost,
            r.socket_p50_us,
            r.socket_p99_us,
            r.socket_over_iceoryx2_p50
        );
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("write {}", path.display()))?;
    }
    check_clean(&vehicle)
}

/// Fails when a node or service of `vehicle` is still there.
fn check_clean(vehicle: &str) -> Result<()> {
    let nodes = live_nodes(vehicle)?;
    let prefix = format!("drone/{vehicle}/");
    let mut services = Vec::new();
    ipc::Service::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str();
        if name.starts_with(&prefix) {
            services.push(name.to_owned());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list services: {e:?}"))?;
    if !nodes.is_empty() || !services.is_empty() {
        bail!("left behind: nodes {nodes:?}, services {services:?}");
    }
    println!("clean: no node or service of vehicle {vehicle} remains");
    Ok(())
}
