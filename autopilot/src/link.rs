//! The MAVLink 2 connection to the autopilot: opened from the mission's address through the
//! `mavlink` crate, read by a thread that stamps each message with the companion's clock as
//! it arrives (a frame's pose is matched by that time), written from the stage's loop.

use crate::AutopilotError;
use mavlink::dialects::common::MavMessage;
use mavlink::{MavConnection, MavHeader, MavlinkVersion};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// How long the reading thread blocks on the socket before it looks at its stop flag.
const READ_TIMEOUT: Duration = Duration::from_millis(100);

/// One message as it arrived.
#[derive(Debug, Clone)]
pub struct Received {
    /// The companion's wall clock when it was read, nanoseconds since the Unix epoch.
    pub at_unix_ns: u64,
    /// Its sender's system and component.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
}

type Connection = Box<dyn MavConnection<MavMessage> + Sync + Send>;

/// An open link: a reading thread and the sending side.
pub struct Link {
    connection: Arc<Connection>,
    received: Receiver<Received>,
    own: MavHeader,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
    read_error: Arc<Mutex<Option<String>>>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("own", &self.own)
            .finish_non_exhaustive()
    }
}

/// The companion's wall clock, nanoseconds since the Unix epoch.
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Link {
    /// Opens `url` (`udpin:HOST:PORT`, `udpout:…`, `tcpin:…`, `tcpout:…`, `serial:DEV:BAUD`)
    /// speaking MAVLink 2 as system `system`, component `component`.
    pub fn open(url: &str, system: u8, component: u8) -> Result<Link, AutopilotError> {
        let open_error = |source: std::io::Error| AutopilotError::Open {
            url: url.to_owned(),
            source,
        };
        let mut connection = open_connection(url).map_err(open_error)?;
        connection.set_protocol_version(MavlinkVersion::V2);
        let connection: Arc<Connection> = Arc::new(connection);
        let (sender, received) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let read_error = Arc::new(Mutex::new(None));
        let reader = {
            let (connection, stop, read_error) =
                (connection.clone(), stop.clone(), read_error.clone());
            std::thread::Builder::new()
                .name("mavlink-read".into())
                .spawn(move || read_loop(&connection, &sender, &stop, &read_error))
                .map_err(open_error)?
        };
        Ok(Link {
            connection,
            received,
            own: MavHeader {
                system_id: u32::from(system),
                component_id: component,
                sequence: 0,
            },
            stop,
            reader: Some(reader),
            read_error,
        })
    }

    /// Sends `message` with this stage's ids and the next sequence number.
    pub fn send(&mut self, message: &MavMessage) -> Result<(), AutopilotError> {
        self.own.sequence = self.own.sequence.wrapping_add(1);
        self.connection
            .send(&self.own, message)
            .map(drop)
            .map_err(|e| AutopilotError::Send(e.to_string()))
    }

    /// The next message that arrived, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Received> {
        self.received.recv_timeout(timeout).ok()
    }

    /// The last read error the thread met (a garbled or foreign packet is skipped, not fatal),
    /// taken once.
    pub fn take_read_error(&self) -> Option<String> {
        self.read_error.lock().ok().and_then(|mut e| e.take())
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(reader) = self.reader.take() {
            // The thread wakes within READ_TIMEOUT; a panic in it has been logged already.
            let _ = reader.join();
        }
    }
}

/// `url` opened; a UDP listener gets a read timeout so the reading thread can stop.
fn open_connection(url: &str) -> std::io::Result<Connection> {
    if let Some(address) = url.strip_prefix("udpin:") {
        let socket = std::net::UdpSocket::bind(address)?;
        socket.set_read_timeout(Some(READ_TIMEOUT))?;
        let config = mavlink::UdpConfig::from_socket(socket, mavlink::UdpMode::Udpin)?;
        let connection = mavlink::Connectable::connect::<MavMessage>(&config)?;
        return Ok(Box::new(connection));
    }
    Ok(Box::new(mavlink::connect::<MavMessage>(url)?))
}

fn read_loop(
    connection: &Connection,
    sender: &mpsc::Sender<Received>,
    stop: &AtomicBool,
    read_error: &Mutex<Option<String>>,
) {
    while !stop.load(Ordering::SeqCst) {
        match connection.recv() {
            Ok((header, message)) => {
                let r = Received {
                    at_unix_ns: unix_now_ns(),
                    header,
                    message,
                };
                if sender.send(r).is_err() {
                    return;
                }
            }
            Err(mavlink::error::MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => {
                if let Ok(mut slot) = read_error.lock() {
                    *slot = Some(e.to_string());
                }
                // A closed TCP peer or a serial error repeats at once: do not spin on it.
                std::thread::sleep(READ_TIMEOUT);
            }
        }
    }
}
