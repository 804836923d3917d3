//! The `armcal` binary run from tests: one-shot commands, and long-running children
//! (`armcal serve`, `armcal fake-ur`) that end with the test, passing or not.

use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long `armcal serve` may take to print its address (a cold start on a loaded CI
/// machine, migrations included, takes a few seconds).
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// Runs `armcal ARGS` to completion, without a config from the environment.
pub fn armcal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(args)
        .env_remove("ARMCAL_CONFIG")
        .output()
        .expect("run armcal")
}

/// Bytes of a child's output as text.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A child process, killed (SIGKILL) and reaped when dropped.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `armcal serve ARGS` as a child process, up once it has printed the address it
/// listens on. Its stdout is read on a thread for its whole life (so a full pipe never
/// blocks it), echoed with an `armcal serve:` prefix (captured by the test harness:
/// shown when the test fails) and kept. Killed with SIGKILL when dropped.
pub struct Daemon {
    child: KillOnDrop,
    /// `http://ADDR`, as printed.
    pub url: String,
    stdout: Arc<Mutex<Vec<String>>>,
    stdout_reader: Option<JoinHandle<()>>,
    stderr_reader: Option<JoinHandle<String>>,
}

impl Daemon {
    /// Starts `armcal serve ARGS` with its stderr inherited.
    pub fn start<S: AsRef<OsStr>>(args: &[S]) -> Daemon {
        Self::spawn(args, false, &[])
    }

    /// As [`Daemon::start`], with stderr captured too (see [`Daemon::terminate`]).
    pub fn start_capturing_stderr<S: AsRef<OsStr>>(args: &[S]) -> Daemon {
        Self::spawn(args, true, &[])
    }

    /// As [`Daemon::start_capturing_stderr`], with these environment variables set
    /// (`RUST_LOG`, ...).
    pub fn start_with_env<S: AsRef<OsStr>>(args: &[S], env: &[(&str, &str)]) -> Daemon {
        Self::spawn(args, true, env)
    }

    fn spawn<S: AsRef<OsStr>>(args: &[S], capture_stderr: bool, env: &[(&str, &str)]) -> Daemon {
        let mut child = Command::new(env!("CARGO_BIN_EXE_armcal"))
            .arg("serve")
            .args(args)
            .env_remove("ARMCAL_CONFIG")
            // The log format is each test's choice (human unless it passes one).
            .env_remove("ARMCAL_LOG_FORMAT")
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(if capture_stderr {
                Stdio::piped()
            } else {
                Stdio::inherit()
            })
            .spawn()
            .expect("start armcal serve");
        let out = child.stdout.take().expect("stdout");
        let err = child.stderr.take();
        let child = KillOnDrop(child);
        let stderr_reader = err.map(|mut e| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = e.read_to_string(&mut s);
                s
            })
        });
        let stdout = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        let lines = stdout.clone();
        let stdout_reader = std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                println!("armcal serve: {line}");
                let addr = line
                    .split(" on http://")
                    .nth(1)
                    .and_then(|rest| rest.split('/').next())
                    .map(|addr| format!("http://{addr}"));
                // Kept before the address is passed on: the lines up to it are there
                // once `start` returns.
                lines.lock().expect("stdout lines").push(line);
                if let Some(url) = addr {
                    let _ = tx.send(url);
                }
            }
        });
        let url = rx
            .recv_timeout(START_TIMEOUT)
            .unwrap_or_else(|e| panic!("armcal serve did not print its address ({e})"));
        Daemon {
            child,
            url,
            stdout,
            stdout_reader: Some(stdout_reader),
            stderr_reader,
        }
    }

    /// The API's base URL, `http://ADDR/api/v1`.
    pub fn api(&self) -> String {
        format!("{}/api/v1", self.url)
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.0.id()
    }

    /// The stdout lines printed so far.
    pub fn stdout_lines(&self) -> Vec<String> {
        self.stdout.lock().expect("stdout lines").clone()
    }

    /// Kills the daemon with SIGKILL (a crash: nothing runs on its way out) and reaps it.
    pub fn kill9(mut self) {
        self.child.0.kill().expect("SIGKILL");
        self.child.0.wait().expect("reap");
    }

    /// Stops the daemon gracefully (SIGTERM), waits up to `within` for it to exit, and
    /// returns everything it wrote: stdout, then stderr when captured.
    pub fn terminate(mut self, within: Duration) -> (String, String) {
        let _ = Command::new("kill").arg(self.id().to_string()).status();
        let deadline = Instant::now() + within;
        while self
            .child
            .0
            .try_wait()
            .expect("wait for armcal serve")
            .is_none()
        {
            assert!(Instant::now() < deadline, "serve did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
        if let Some(r) = self.stdout_reader.take() {
            let _ = r.join();
        }
        let err = self
            .stderr_reader
            .take()
            .map(|r| r.join().unwrap_or_default())
            .unwrap_or_default();
        (self.stdout_lines().join("\n"), err)
    }
}
