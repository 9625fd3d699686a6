//! Helpers shared by the workspace's tests, benches and test fixtures (never by the vehicle or
//! the ground station themselves):
//!
//! - [`mission`]: the mission file the fixtures write, as typed sections rendered to TOML;
//! - [`free_port`] and [`free_ports`]: loopback TCP ports nobody listens on;
//! - [`TempDir`]: a fresh temporary folder, removed on drop;
//! - [`signal`], [`signal_group`] and [`group_alive`]: signals to processes (through `nix`,
//!   so that test code needs no `unsafe`).
//!
//! It depends on no other crate of the workspace, so that any of them (`mission` included) can
//! take it as a dev-dependency.

pub mod mission;
pub mod pki;

pub use mission::Mission;
pub use nix::errno::Errno;
pub use nix::sys::signal::Signal;

use nix::unistd::Pid;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The names in `/dev/shm`, sorted: a process test compares them before and after to show it
/// left no shared memory behind.
pub fn shm_entries() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// A TCP port on 127.0.0.1 that nobody listened on a moment ago (the kernel's pick for
/// `127.0.0.1:0`). Panics when no port can be bound.
pub fn free_port() -> u16 {
    free_ports::<1>()[0]
}

/// `N` distinct free ports on 127.0.0.1 (all bound at once before any is released, so no two
/// are the same). Panics when they cannot be bound.
pub fn free_ports<const N: usize>() -> [u16; N] {
    let listeners: Vec<TcpListener> = (0..N)
        .map(|_| TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0"))
        .collect();
    std::array::from_fn(|i| {
        listeners[i]
            .local_addr()
            .expect("a bound listener's address")
            .port()
    })
}

/// A fresh folder under the system's temporary folder, removed with all it holds on drop.
#[derive(Debug)]
pub struct TempDir {
    path: PathBuf,
}

impl TempDir {
    /// Creates `<temp>/<tag>-<pid>-<n>`, `n` counting the folders this process made, so that
    /// parallel tests never share one (a leftover of an earlier process is emptied first).
    /// Panics when the folder cannot be made.
    pub fn new(tag: &str) -> TempDir {
        static MADE: AtomicU64 = AtomicU64::new(0);
        let n = MADE.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path)
            .unwrap_or_else(|e| panic!("creating {}: {e}", path.display()));
        TempDir { path }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `name` inside the folder (not created).
    pub fn join(&self, name: impl AsRef<Path>) -> PathBuf {
        self.path.join(name)
    }

    /// The subfolder `name`, created (with its parents) if missing. Panics when it cannot be.
    pub fn sub(&self, name: impl AsRef<Path>) -> PathBuf {
        let dir = self.path.join(name);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("creating {}: {e}", dir.display()));
        dir
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// A pid for kill(2) that names one process or group: 0 (the caller's own group) and numbers
/// past `pid_t` (negative once converted, i.e. a group) are refused with `EINVAL`.
fn target(pid: u32) -> Result<Pid, Errno> {
    match i32::try_from(pid) {
        Ok(p) if p > 0 => Ok(Pid::from_raw(p)),
        _ => Err(Errno::EINVAL),
    }
}

/// Sends `signal` to the process `pid` (e.g. `std::process::Child::id`). A process that is
/// gone gives `Err(Errno::ESRCH)`; `pid` 0 is refused (`EINVAL`) rather than signalling the
/// caller's own process group.
pub fn signal(pid: u32, signal: Signal) -> Result<(), Errno> {
    nix::sys::signal::kill(target(pid)?, signal)
}

/// Sends `signal` to every process of the process group `pgid` (a child started with
/// `process_group(0)` leads the group of its own pid). `pgid` 0 is refused (`EINVAL`).
pub fn signal_group(pgid: u32, signal: Signal) -> Result<(), Errno> {
    nix::sys::signal::killpg(target(pgid)?, signal)
}

/// Whether any process of the process group `pgid` is still alive (kill(2) with signal 0).
pub fn group_alive(pgid: u32) -> bool {
    target(pgid).is_ok_and(|g| nix::sys::signal::killpg(g, None).is_ok())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::CommandExt;
    use std::process::Command;
    use std::time::{Duration, Instant};

    #[test]
    fn free_ports_are_distinct_and_bindable() {
        let [a, b, c] = free_ports::<3>();
        assert!(a != b && b != c && a != c);
        assert_ne!(free_port(), 0);
        TcpListener::bind(("127.0.0.1", a)).expect("the port is free");
    }

    #[test]
    fn a_temp_dir_is_fresh_per_call_and_gone_on_drop() {
        let a = TempDir::new("testkit");
        let b = TempDir::new("testkit");
        assert_ne!(a.path(), b.path());
        let sub = a.sub("x/y");
        std::fs::write(sub.join("f"), b"1").expect("write");
        assert!(a.join("x/y/f").is_file());
        let path = a.path().to_owned();
        drop(a);
        assert!(!path.exists());
        assert!(b.path().is_dir());
    }

    #[test]
    fn signals_reach_a_child_and_its_group() {
        let mut child = Command::new("sleep").arg("30").spawn().expect("sleep");
        signal(child.id(), Signal::SIGTERM).expect("signal");
        let status = child.wait().expect("wait");
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(Signal::SIGTERM as i32));
        assert_eq!(signal(child.id(), Signal::SIGTERM), Err(Errno::ESRCH));
        assert_eq!(signal(0, Signal::SIGTERM), Err(Errno::EINVAL));
        assert_eq!(signal(u32::MAX, Signal::SIGTERM), Err(Errno::EINVAL));

        let mut group = Command::new("sh")
            .args(["-c", "sleep 30 & sleep 30; wait"])
            .process_group(0)
            .spawn()
            .expect("sh");
        assert!(group_alive(group.id()));
        signal_group(group.id(), Signal::SIGKILL).expect("signal the group");
        let _ = group.wait();
        let t = Instant::now();
        while group_alive(group.id()) && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(!group_alive(group.id()), "the whole group is gone");
        assert!(!group_alive(0));
    }
}
