//! A real headless Chromium for tests, driven over the DevTools protocol (`headless_chrome`).
//!
//! ```ignore
//! let chrome = Chrome::start()?;                    // fresh profile, own process group
//! let page = chrome.open(&web.url())?;              // new tab, navigated
//! page.wait_for("canvas#map-uav1[data-map-version]", Duration::from_secs(10))?;
//! page.click("button.confirm[data-look=\"5\"]")?;
//! let v = page.eval("document.title")?;             // JSON value of the expression
//! page.wait_until("document.querySelectorAll('.alert').length == 2", Duration::from_secs(5))?;
//! let png = page.screenshot_png("canvas#map-uav1")?; // the element's box, 1 CSS px = 1 px
//! ```
//!
//! Chromium is started by this code, not by `headless_chrome` (whose own launcher cannot put
//! the browser in a process group of its own): `/usr/bin/chromium` or `$CHROMIUM`, in a new
//! process group, killed with its whole group (renderers, GPU and zygote processes) when the
//! [`Chrome`] is dropped — on a failed assertion too — and with `PR_SET_PDEATHSIG` so that it
//! dies with the thread that started it if the test process is killed. Its profile lives in a
//! temporary directory removed on drop. Nothing is ever downloaded.

use anyhow::{Context, Result, anyhow, bail};
use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::{Browser, Tab};
use serde_json::Value;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long Chromium may take to start and print its DevTools address.
pub const START_TIMEOUT: Duration = Duration::from_secs(20);

/// Bound on any single DevTools call (navigate, find, click, screenshot).
pub const CALL_TIMEOUT: Duration = Duration::from_secs(10);

/// Lines of Chromium's stderr kept for the error message of a failed start.
const STDERR_KEPT: usize = 40;

/// The browser executable: `$CHROMIUM` if set, else Debian's `/usr/bin/chromium`.
pub fn chromium_path() -> PathBuf {
    std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"))
}

/// A running headless Chromium; dropping it kills the browser and removes its profile.
pub struct Chrome {
    // Declared (and dropped, see `Drop`) before the process and the profile.
    browser: Option<Browser>,
    child: Child,
    profile: Option<tempfile::TempDir>,
    stderr: Arc<Mutex<VecDeque<String>>>,
}

impl Chrome {
    /// Starts Chromium headless on a free DevTools port with a fresh profile and connects;
    /// the window is 1400 × 1000.
    pub fn start() -> Result<Chrome> {
        Chrome::start_sized(1400, 1000)
    }

    /// [`Chrome::start`] with a window of `width` × `height` CSS pixels.
    pub fn start_sized(width: u32, height: u32) -> Result<Chrome> {
        let path = chromium_path();
        if !path.exists() {
            bail!(
                "no Chromium at {} (install Debian's `chromium` or set CHROMIUM)",
                path.display()
            );
        }
        let profile = tempfile::Builder::new()
            .prefix("telemetry-chromium-")
            .tempdir()
            .context("creating the browser profile directory")?;
        let mut cmd = Command::new(&path);
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--disable-default-apps",
            "--disable-dev-shm-usage",
            "--force-color-profile=srgb",
            "--force-device-scale-factor=1",
            "--hide-scrollbars",
            "--mute-audio",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
        ])
        .arg(format!("--window-size={width},{height}"))
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("about:blank")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .process_group(0);
        // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {}", path.display()))?;
        let stderr = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_KEPT)));
        let (url_tx, url_rx) = mpsc::channel();
        let pipe = child.stderr.take().context("Chromium's stderr")?;
        {
            let stderr = stderr.clone();
            // Drains stderr to its end (a full pipe would stall the browser), passes on the
            // DevTools address and keeps the last lines.
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines() {
                    let Ok(line) = line else { break };
                    if let Some(at) = line.find("ws://") {
                        let _ = url_tx.send(line[at..].trim().to_owned());
                    }
                    let mut kept = stderr.lock().unwrap_or_else(|e| e.into_inner());
                    if kept.len() == STDERR_KEPT {
                        kept.pop_front();
                    }
                    kept.push_back(line);
                }
            });
        }
        let mut chrome = Chrome {
            browser: None,
            child,
            profile: Some(profile),
            stderr,
        };
        let ws = match url_rx.recv_timeout(START_TIMEOUT) {
            Ok(ws) => ws,
            Err(_) => bail!(
                "Chromium printed no DevTools address within {START_TIMEOUT:?}; its stderr:\n{}",
                chrome.stderr_tail()
            ),
        };
        let browser = Browser::connect_with_timeout(ws, Duration::from_secs(120))
            .map_err(|e| anyhow!("connecting to Chromium's DevTools: {e}"))?;
        browser.set_default_timeout(CALL_TIMEOUT);
        chrome.browser = Some(browser);
        Ok(chrome)
    }

    /// The browser's process id (its process group has the same id).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The last lines Chromium wrote to stderr.
    pub fn stderr_tail(&self) -> String {
        let kept = self.stderr.lock().unwrap_or_else(|e| e.into_inner());
        kept.iter().cloned().collect::<Vec<_>>().join("\n")
    }

    /// Opens `url` in a new tab and waits for the navigation to finish.
    pub fn open(&self, url: &str) -> Result<Page> {
        let browser = self.browser.as_ref().context("browser not connected")?;
        let tab = browser
            .new_tab()
            .map_err(|e| anyhow!("opening a tab: {e}"))?;
        tab.set_default_timeout(CALL_TIMEOUT);
        tab.navigate_to(url)
            .and_then(|t| t.wait_until_navigated())
            .map_err(|e| anyhow!("navigating to {url}: {e}"))?;
        Ok(Page { tab })
    }
}

impl Drop for Chrome {
    fn drop(&mut self) {
        // Close the DevTools connection first, then kill the whole group, reap, and only
        // then remove the profile (no process left writing into it).
        drop(self.browser.take());
        let _ = testkit::signal_group(self.child.id(), testkit::Signal::SIGKILL);
        let _ = self.child.kill();
        let _ = self.child.wait();
        // Children of the group are reparented and reaped by init; wait until none is left
        // so that the profile is not written while it is removed (bounded).
        let deadline = Instant::now() + Duration::from_secs(5);
        while testkit::group_alive(self.child.id()) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some(p) = self.profile.take() {
            let _ = p.close();
        }
    }
}

/// One tab of the browser.
pub struct Page {
    tab: Arc<Tab>,
}

impl Page {
    /// The underlying `headless_chrome` tab, for anything this driver does not wrap.
    pub fn tab(&self) -> &Tab {
        &self.tab
    }

    /// Waits (at most `timeout`) until an element matches the CSS `selector`.
    pub fn wait_for(&self, selector: &str, timeout: Duration) -> Result<()> {
        self.tab
            .wait_for_element_with_custom_timeout(selector, timeout)
            .map(|_| ())
            .map_err(|e| anyhow!("waiting {timeout:?} for {selector:?}: {e}"))
    }

    /// Clicks the middle of the first element matching `selector` (a real mouse event).
    pub fn click(&self, selector: &str) -> Result<()> {
        let e = self
            .tab
            .find_element(selector)
            .map_err(|e| anyhow!("no element {selector:?}: {e}"))?;
        e.click()
            .map(|_| ())
            .map_err(|e| anyhow!("clicking {selector:?}: {e}"))
    }

    /// Evaluates the JavaScript expression `js` (a promise is awaited) and returns its value
    /// as JSON (`null` for `undefined`).
    pub fn eval(&self, js: &str) -> Result<Value> {
        let wrapped = format!(
            "(async () => {{ const v = await ({js}); return JSON.stringify(v === undefined ? null : v); }})()"
        );
        let r = self
            .tab
            .evaluate(&wrapped, true)
            .map_err(|e| anyhow!("evaluating {js:?}: {e}"))?;
        if let Some(ex) = r.description.filter(|_| r.subtype.is_some()) {
            bail!("evaluating {js:?} threw: {ex}");
        }
        let text = r
            .value
            .as_ref()
            .and_then(Value::as_str)
            .ok_or_else(|| anyhow!("evaluating {js:?} gave no value: {:?}", r.value))?;
        serde_json::from_str(text).with_context(|| format!("result of {js:?}"))
    }

    /// Polls the expression `js` every 50 ms until it is truthy, at most `timeout`; returns
    /// its last value.
    pub fn wait_until(&self, js: &str, timeout: Duration) -> Result<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let v = self.eval(js)?;
            let truthy = match &v {
                Value::Null | Value::Bool(false) => false,
                Value::Number(n) => n.as_f64().is_some_and(|x| x != 0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy {
                return Ok(v);
            }
            if Instant::now() >= deadline {
                bail!("{js:?} still {v} after {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sets the page's viewport to `width` × `height` CSS pixels at scale 1 (the window's size
    /// includes the browser's own bars).
    pub fn set_viewport(&self, width: u32, height: u32) -> Result<()> {
        use headless_chrome::protocol::cdp::Emulation::SetDeviceMetricsOverride;
        self.tab
            .call_method(SetDeviceMetricsOverride {
                width,
                height,
                device_scale_factor: 1.0,
                mobile: false,
                scale: None,
                screen_width: None,
                screen_height: None,
                position_x: None,
                position_y: None,
                dont_set_visible_size: None,
                screen_orientation: None,
                viewport: None,
                display_feature: None,
                device_posture: None,
            })
            .map(|_| ())
            .map_err(|e| anyhow!("setting the viewport: {e}"))
    }

    /// Waits for two animation frames, so that what was drawn is on screen.
    pub fn settle(&self) -> Result<()> {
        self.eval(
            "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))",
        )
        .map(|_| ())
    }

    /// A PNG of the first element matching `selector` (its content box, one pixel per CSS
    /// pixel at the driver's device scale factor 1).
    pub fn screenshot_png(&self, selector: &str) -> Result<Vec<u8>> {
        self.settle()?;
        let e = self
            .tab
            .find_element(selector)
            .map_err(|e| anyhow!("no element {selector:?}: {e}"))?;
        e.capture_screenshot(CaptureScreenshotFormatOption::Png)
            .map_err(|e| anyhow!("screenshot of {selector:?}: {e}"))
    }
}
