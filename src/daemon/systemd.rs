//! systemd integration: readiness, status and stopping notifications, and a watchdog
//! fed by the fusion loop. Everything is a no-op when `NOTIFY_SOCKET` is unset (run
//! from a shell, in tests, in replay).
//!
//! What the watchdog guards: the fusion loop thread being alive and iterating, not
//! the sensors delivering. The loop bumps a heartbeat counter on *every* iteration,
//! including the idle timeouts it takes while waiting for IMU data. An unplugged IMU
//! is a device fault that the driver tasks report and retry (as gpsd does); a restart
//! would not fix it and would only lose the filter state. A deadlocked or wedged loop
//! stops the counter, the pings stop, and systemd restarts the daemon.

use sd_notify::NotifyState;
use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{debug, error, info};

/// Tells systemd that start-up is complete (`Type=notify`): configuration checked,
/// the bus and the tasks running. Devices need not be open yet.
pub fn notify_ready() -> io::Result<()> {
    sd_notify::notify(&[NotifyState::Ready])
}

/// The one-line status `systemctl status georef` shows.
pub fn notify_status(status: &str) -> io::Result<()> {
    sd_notify::notify(&[NotifyState::Status(status)])
}

/// Tells systemd that the daemon is shutting down on purpose.
pub fn notify_stopping() -> io::Result<()> {
    sd_notify::notify(&[NotifyState::Stopping])
}

/// The watchdog systemd asked for (`WatchdogSec=` in the unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    interval: Duration,
}

impl Watchdog {
    /// `None` unless `WATCHDOG_USEC` is set (for this process, if `WATCHDOG_PID` is
    /// set) and `NOTIFY_SOCKET` is there to receive the pings.
    pub fn from_env() -> Option<Watchdog> {
        std::env::var_os("NOTIFY_SOCKET")?;
        sd_notify::watchdog_enabled()
            .filter(|d| !d.is_zero())
            .map(|interval| Watchdog { interval })
    }

    /// systemd's timeout: a restart follows this long after the last ping.
    pub fn interval(&self) -> Duration {
        self.interval
    }

    /// How often progress is checked and a ping may be sent: half the interval, as
    /// sd_watchdog_enabled(3) advises, so one late tick does not cost a restart.
    pub fn ping_period(&self) -> Duration {
        self.interval / 2
    }

    /// Pings `WATCHDOG=1` every [`ping_period`](Self::ping_period) while `progress`
    /// (the fusion loop's heartbeat) has advanced within the last `stall_after`,
    /// judged at tick resolution; `Duration::ZERO` means "since the previous tick".
    /// A longer `stall_after` tolerates one slow iteration, at the price of a later
    /// restart: systemd acts `stall_after + interval` after the loop stopped.
    /// Returns on shutdown.
    pub async fn run(
        self,
        progress: Arc<AtomicU64>,
        stall_after: Duration,
        mut shutdown: watch::Receiver<bool>,
    ) {
        let period = self.ping_period();
        info!(
            "watchdog: systemd restarts the daemon {:.1} s after the fusion loop stops; \
             checking every {:.1} s",
            (stall_after + self.interval).as_secs_f64(),
            period.as_secs_f64()
        );
        // The first check comes one period in: the loop has had time to iterate.
        let mut tick = tokio::time::interval_at(Instant::now() + period, period);
        tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
        let mut seen = progress.load(Ordering::Relaxed);
        let mut last_advance = Instant::now();
        let mut stalled = false;
        loop {
            tokio::select! {
                biased;
                _ = shutdown.wait_for(|&stop| stop) => return,
                _ = tick.tick() => {}
            }
            let now = Instant::now();
            let value = progress.load(Ordering::Relaxed);
            if value != seen {
                seen = value;
                last_advance = now;
                if stalled {
                    stalled = false;
                    info!("watchdog: fusion loop iterating again; pings resumed");
                    let _ = notify_status("running");
                }
            }
            let idle = now.duration_since(last_advance);
            if idle <= stall_after {
                if let Err(e) = sd_notify::notify(&[NotifyState::Watchdog]) {
                    debug!("watchdog: ping failed: {e}");
                }
            } else if !stalled {
                stalled = true;
                error!(
                    "watchdog: fusion loop made no progress for {:.1} s; withholding pings, \
                     systemd will restart the daemon",
                    idle.as_secs_f64()
                );
                let _ = notify_status("fusion loop stalled; watchdog pings withheld");
            }
        }
    }
}

/// Runs the watchdog systemd asked for (see [`Watchdog::run`]); returns at once when
/// there is none.
pub async fn run_watchdog(
    progress: Arc<AtomicU64>,
    stall_after: Duration,
    shutdown: watch::Receiver<bool>,
) {
    match Watchdog::from_env() {
        Some(w) => w.run(progress, stall_after, shutdown).await,
        None => debug!("watchdog: not requested by systemd"),
    }
}

#[cfg(test)]
mod tests {
    //! Environment variables are process-global (and `set_var` is `unsafe`), so each
    //! test re-runs itself in a child process with the environment it needs; the
    //! parent owns the socket and checks what arrived.
    use super::*;
    use std::os::unix::net::UnixDatagram;
    use std::process::Command;

    const CHILD: &str = "GEOREF_SYSTEMD_TEST_CHILD";

    /// Runs the test `name` again in a child process with `env`, returning the
    /// datagrams it sent to a fresh notify socket (absent if `with_socket` is false).
    fn run_child(name: &str, env: &[(&str, &str)], with_socket: bool) -> Vec<String> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut cmd = Command::new(std::env::current_exe().unwrap());
        cmd.args(["--exact", name, "--test-threads=1", "--nocapture"])
            .env(CHILD, "1")
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID");
        if with_socket {
            cmd.env("NOTIFY_SOCKET", &path);
        }
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut msgs = Vec::new();
        let mut buf = [0u8; 4096];
        let status = loop {
            match sock.recv(&mut buf) {
                Ok(n) => msgs.push(String::from_utf8_lossy(&buf[..n]).into_owned()),
                Err(_) => {
                    if let Some(status) = child.try_wait().unwrap() {
                        break status;
                    }
                }
            }
        };
        while let Ok(n) = sock.recv(&mut buf) {
            msgs.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        let out = child.wait_with_output().unwrap();
        assert!(
            status.success(),
            "child test failed: {status}\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        msgs
    }

    fn in_child() -> bool {
        std::env::var_os(CHILD).is_some()
    }

    /// Bumps `counter` every 10 ms for `span`, as the fusion loop does.
    async fn iterate(counter: &AtomicU64, span: Duration) {
        let end = Instant::now() + span;
        while Instant::now() < end {
            counter.fetch_add(1, Ordering::Relaxed);
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    #[test]
    fn ready_status_and_watchdog_pings_only_while_the_loop_progresses() {
        const NAME: &str = "daemon::systemd::tests::ready_status_and_watchdog_pings_only_while_the_loop_progresses";
        if in_child() {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_time()
                .build()
                .unwrap();
            rt.block_on(async {
                let wd = Watchdog::from_env().expect("the parent set WATCHDOG_USEC");
                assert_eq!(wd.interval(), Duration::from_millis(200));
                assert_eq!(wd.ping_period(), Duration::from_millis(100));
                notify_ready().unwrap();
                let progress = Arc::new(AtomicU64::new(0));
                let (stop, rx) = watch::channel(false);
                let task = tokio::spawn(wd.run(progress.clone(), Duration::ZERO, rx));
                notify_status("phase=progress").unwrap();
                iterate(&progress, Duration::from_millis(600)).await;
                notify_status("phase=stall").unwrap();
                tokio::time::sleep(Duration::from_millis(800)).await;
                notify_status("phase=resume").unwrap();
                iterate(&progress, Duration::from_millis(400)).await;
                notify_stopping().unwrap();
                stop.send(true).unwrap();
                task.await.unwrap();
            });
            return;
        }
        let msgs = run_child(NAME, &[("WATCHDOG_USEC", "200000")], true);
        let at = |m: &str| {
            msgs.iter()
                .position(|x| x == m)
                .unwrap_or_else(|| panic!("{m:?} missing from {msgs:?}"))
        };
        let pings = |a: usize, b: usize| msgs[a..b].iter().filter(|m| *m == "WATCHDOG=1\n").count();
        assert_eq!(msgs[0], "READY=1\n");
        let (progress, stall) = (at("STATUS=phase=progress\n"), at("STATUS=phase=stall\n"));
        let (resume, stopping) = (at("STATUS=phase=resume\n"), at("STOPPING=1\n"));
        assert!(
            progress < stall && stall < resume && resume < stopping,
            "{msgs:?}"
        );
        // 600 ms of progress at a 100 ms tick: about six pings.
        assert!(pings(progress, stall) >= 4, "{msgs:?}");
        // 800 ms stalled: at most the one tick that still saw the last bump.
        assert!(pings(stall, resume) <= 1, "{msgs:?}");
        let withheld = at("STATUS=fusion loop stalled; watchdog pings withheld\n");
        assert!(stall < withheld && withheld < resume, "{msgs:?}");
        assert!(pings(resume, stopping) >= 2, "{msgs:?}");
        assert!(
            !msgs[stopping..].iter().any(|m| m == "WATCHDOG=1\n"),
            "{msgs:?}"
        );
    }

    #[test]
    fn everything_is_a_no_op_without_notify_socket_or_for_another_pid() {
        const NAME: &str = "daemon::systemd::tests::everything_is_a_no_op_without_notify_socket_or_for_another_pid";
        if in_child() {
            let other_pid = std::env::var("WATCHDOG_PID").is_ok();
            let socket = std::env::var_os("NOTIFY_SOCKET").is_some();
            assert_eq!(other_pid, socket, "the parent sets both or neither");
            assert_eq!(Watchdog::from_env(), None);
            if !socket {
                notify_ready().unwrap();
                notify_status("x").unwrap();
                notify_stopping().unwrap();
            }
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_time()
                .build()
                .unwrap();
            let (_stop, rx) = watch::channel(false);
            let progress = Arc::new(AtomicU64::new(0));
            // Returns at once although shutdown is never sent.
            rt.block_on(async {
                tokio::time::timeout(
                    Duration::from_millis(200),
                    run_watchdog(progress, Duration::ZERO, rx),
                )
                .await
                .unwrap();
            });
            return;
        }
        assert!(run_child(NAME, &[("WATCHDOG_USEC", "200000")], false).is_empty());
        // PID 1 is never the child: the watchdog is someone else's.
        let msgs = run_child(
            NAME,
            &[("WATCHDOG_USEC", "200000"), ("WATCHDOG_PID", "1")],
            true,
        );
        assert!(msgs.is_empty(), "{msgs:?}");
    }
}
