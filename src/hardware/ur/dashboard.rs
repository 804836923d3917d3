//! Dashboard server client (TCP port 29999): one command line out, one reply line back.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

use crate::hardware::robot::RobotError;

/// Blocking dashboard client.
pub struct DashboardClient {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    /// The greeting line, e.g. `Connected: Universal Robots Dashboard Server`.
    pub greeting: String,
}

fn io_err(e: std::io::Error, what: &str, timeout: Duration) -> RobotError {
    match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => RobotError::Timeout {
            what: format!("dashboard reply to {what:?}"),
            after: timeout,
        },
        _ => RobotError::Disconnected {
            what: format!("dashboard server ({what}): {e}"),
        },
    }
}

impl DashboardClient {
    /// Connect and read the greeting.
    pub fn connect(addr: impl ToSocketAddrs, timeout: Duration) -> Result<Self, RobotError> {
        let addrs: Vec<SocketAddr> = addr
            .to_socket_addrs()
            .map_err(|e| RobotError::Disconnected {
                what: format!("cannot resolve dashboard address: {e}"),
            })?
            .collect();
        let first = addrs.first().ok_or_else(|| RobotError::Disconnected {
            what: "dashboard address resolves to nothing".into(),
        })?;
        let s =
            TcpStream::connect_timeout(first, timeout).map_err(|e| RobotError::Disconnected {
                what: format!("cannot connect to the dashboard server at {first}: {e}"),
            })?;
        let _ = s.set_read_timeout(Some(timeout));
        let _ = s.set_write_timeout(Some(timeout));
        let _ = s.set_nodelay(true);
        let writer = s.try_clone().map_err(|e| io_err(e, "connect", timeout))?;
        let mut c = DashboardClient {
            reader: BufReader::new(s),
            writer,
            greeting: String::new(),
        };
        c.greeting = c.read_line("greeting", timeout)?;
        Ok(c)
    }

    fn read_line(&mut self, what: &str, timeout: Duration) -> Result<String, RobotError> {
        let mut line = String::new();
        // Cap the line length so a misbehaving peer cannot grow memory without bound.
        let n = (&mut self.reader)
            .take(4096)
            .read_line(&mut line)
            .map_err(|e| io_err(e, what, timeout))?;
        if n == 0 {
            return Err(RobotError::Disconnected {
                what: format!("dashboard server closed the connection ({what})"),
            });
        }
        Ok(line.trim_end_matches(['\r', '\n']).to_string())
    }

    /// Send one command and return the reply line.
    pub fn command(&mut self, cmd: &str) -> Result<String, RobotError> {
        let t = self
            .writer
            .read_timeout()
            .ok()
            .flatten()
            .unwrap_or(Duration::from_secs(5));
        self.writer
            .write_all(format!("{cmd}\n").as_bytes())
            .map_err(|e| io_err(e, cmd, t))?;
        self.read_line(cmd, t)
    }

    /// `is in remote control` → true/false.
    pub fn is_in_remote_control(&mut self) -> Result<bool, RobotError> {
        let r = self.command("is in remote control")?;
        parse_bool(&r).ok_or_else(|| RobotError::Protocol {
            what: format!("dashboard 'is in remote control' replied {r:?}"),
        })
    }

    /// `robotmode` → the mode name (e.g. `IDLE`).
    pub fn robot_mode(&mut self) -> Result<String, RobotError> {
        let r = self.command("robotmode")?;
        after_colon(&r, "Robotmode").ok_or_else(|| RobotError::Protocol {
            what: format!("dashboard 'robotmode' replied {r:?}"),
        })
    }

    /// `safetystatus` → the status name (e.g. `NORMAL`, `PROTECTIVE_STOP`).
    pub fn safety_status(&mut self) -> Result<String, RobotError> {
        let r = self.command("safetystatus")?;
        after_colon(&r, "Safetystatus").ok_or_else(|| RobotError::Protocol {
            what: format!("dashboard 'safetystatus' replied {r:?}"),
        })
    }

    /// `power on`.
    pub fn power_on(&mut self) -> Result<(), RobotError> {
        self.expect("power on", "Powering on")
    }

    /// `brake release`.
    pub fn brake_release(&mut self) -> Result<(), RobotError> {
        self.expect("brake release", "Brake releasing")
    }

    /// `unlock protective stop`.
    pub fn unlock_protective_stop(&mut self) -> Result<(), RobotError> {
        self.expect("unlock protective stop", "Protective stop releasing")
    }

    fn expect(&mut self, cmd: &str, prefix: &str) -> Result<(), RobotError> {
        let r = self.command(cmd)?;
        if r.to_ascii_lowercase()
            .starts_with(&prefix.to_ascii_lowercase())
        {
            Ok(())
        } else {
            Err(RobotError::Rejected {
                reason: format!("dashboard refused {cmd:?}: {r}"),
            })
        }
    }
}

fn parse_bool(r: &str) -> Option<bool> {
    match r.trim().to_ascii_lowercase().as_str() {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

fn after_colon(r: &str, key: &str) -> Option<String> {
    let (k, v) = r.split_once(':')?;
    if k.trim().eq_ignore_ascii_case(key) {
        Some(v.trim().to_string())
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reply_parsing() {
        assert_eq!(parse_bool("true"), Some(true));
        assert_eq!(parse_bool("false\r"), Some(false));
        assert_eq!(parse_bool("could not understand"), None);
        assert_eq!(
            after_colon("Robotmode: IDLE", "Robotmode").as_deref(),
            Some("IDLE")
        );
        assert_eq!(
            after_colon("Safetystatus: PROTECTIVE_STOP", "Safetystatus").as_deref(),
            Some("PROTECTIVE_STOP")
        );
        assert_eq!(after_colon("IDLE", "Robotmode"), None);
    }
}
