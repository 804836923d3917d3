//! URScript generation and the secondary-interface sender (TCP port 30002).
//!
//! A program sent to the secondary interface as `def name(): … end` replaces whatever
//! program is running, so `stopj` sent this way interrupts a running `movej`.

use std::io::Write;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

use crate::hardware::robot::RobotError;

fn list(q: &[f64]) -> String {
    let items: Vec<String> = q.iter().map(|x| fmt_num(*x)).collect();
    format!("[{}]", items.join(", "))
}

/// A number as URScript accepts it (no exponent notation, always a decimal point).
pub fn fmt_num(x: f64) -> String {
    let s = format!("{x}");
    if s.contains('.') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

/// Program moving in joint space to `q` (rad) with leading-axis acceleration `a` (rad/s²)
/// and speed `v` (rad/s).
pub fn movej_program(q: &[f64], a: f64, v: f64) -> String {
    format!(
        "def armcal_move():\n  movej({}, a={}, v={})\nend\n",
        list(q),
        fmt_num(a),
        fmt_num(v)
    )
}

/// Program decelerating all joints to a stop with `a` (rad/s²).
pub fn stopj_program(a: f64) -> String {
    format!("def armcal_stop():\n  stopj({})\nend\n", fmt_num(a))
}

/// One command recognised in a URScript program (by the fake controller).
#[derive(Debug, Clone, PartialEq)]
pub enum ScriptCommand {
    Movej { q: Vec<f64>, a: f64, v: f64 },
    Stopj { a: f64 },
}

/// Why a program was not understood.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("URScript line {line}: {what}")]
pub struct ScriptError {
    pub line: usize,
    pub what: String,
}

/// Parse the `movej(...)` and `stopj(...)` calls of a program. Lines with other
/// statements (`def`, `end`, comments, `textmsg`, …) are skipped. `movej` accepts the
/// URScript defaults `a=1.4`, `v=1.05` and positional or named `a`/`v`.
pub fn parse_commands(program: &str) -> Result<Vec<ScriptCommand>, ScriptError> {
    let mut out = Vec::new();
    for (i, raw) in program.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        let err = |what: String| ScriptError { line: i + 1, what };
        if let Some(rest) = line.strip_prefix("movej(") {
            let body = rest
                .strip_suffix(')')
                .ok_or_else(|| err("movej( without closing )".into()))?;
            let open = body
                .find('[')
                .ok_or_else(|| err("movej needs a joint list [..]".into()))?;
            let close = body
                .find(']')
                .ok_or_else(|| err("movej joint list has no ]".into()))?;
            if close < open || !body[..open].trim().is_empty() {
                return Err(err("movej joint list must come first".into()));
            }
            let q: Result<Vec<f64>, _> = body[open + 1..close]
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect();
            let q = q.map_err(|e| err(format!("bad joint value: {e}")))?;
            let (mut a, mut v) = (1.4, 1.05);
            let mut positional = 0;
            for arg in body[close + 1..]
                .split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
            {
                let (key, val) = match arg.split_once('=') {
                    Some((k, val)) => (k.trim().to_string(), val.trim()),
                    None => {
                        positional += 1;
                        (
                            if positional == 1 {
                                "a"
                            } else if positional == 2 {
                                "v"
                            } else {
                                "_"
                            }
                            .to_string(),
                            arg,
                        )
                    }
                };
                let x: f64 = val
                    .parse()
                    .map_err(|e| err(format!("bad movej argument {arg:?}: {e}")))?;
                match key.as_str() {
                    "a" => a = x,
                    "v" => v = x,
                    _ => {} // t, r: accepted and ignored
                }
            }
            if q.iter().chain([&a, &v]).any(|x| !x.is_finite()) || a <= 0.0 || v <= 0.0 {
                return Err(err("movej values must be finite, a and v > 0".into()));
            }
            out.push(ScriptCommand::Movej { q, a, v });
        } else if let Some(rest) = line.strip_prefix("stopj(") {
            let body = rest
                .strip_suffix(')')
                .ok_or_else(|| err("stopj( without closing )".into()))?;
            let body = body.trim().strip_prefix("a=").unwrap_or(body.trim());
            let a: f64 = body
                .trim()
                .parse()
                .map_err(|e| err(format!("bad stopj argument: {e}")))?;
            if !(a.is_finite() && a > 0.0) {
                return Err(err("stopj deceleration must be > 0".into()));
            }
            out.push(ScriptCommand::Stopj { a });
        }
    }
    Ok(out)
}

/// Send a URScript program to the secondary interface and close the connection.
pub fn send_program(
    addr: impl ToSocketAddrs,
    program: &str,
    timeout: Duration,
) -> Result<(), RobotError> {
    let addrs: Vec<SocketAddr> = addr
        .to_socket_addrs()
        .map_err(|e| RobotError::Disconnected {
            what: format!("cannot resolve script address: {e}"),
        })?
        .collect();
    let first = addrs.first().ok_or_else(|| RobotError::Disconnected {
        what: "script address resolves to nothing".into(),
    })?;
    let mut s =
        TcpStream::connect_timeout(first, timeout).map_err(|e| RobotError::Disconnected {
            what: format!("cannot connect to the URScript (secondary) interface at {first}: {e}"),
        })?;
    let _ = s.set_write_timeout(Some(timeout));
    let _ = s.set_nodelay(true);
    s.write_all(program.as_bytes())
        .and_then(|_| s.flush())
        .map_err(|e| RobotError::Disconnected {
            what: format!("sending URScript to {first}: {e}"),
        })?;
    let _ = s.shutdown(std::net::Shutdown::Write);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn movej_program_round_trips() {
        let p = movej_program(&[0.0, -1.25, 1.0, 2.0, -0.25, 3.0], 0.5, 0.25);
        assert!(p.starts_with(
            "def armcal_move():\n  movej([0.0, -1.25, 1.0, 2.0, -0.25, 3.0], a=0.5, v=0.25)\n"
        ));
        assert_eq!(
            parse_commands(&p).unwrap(),
            vec![ScriptCommand::Movej {
                q: vec![0.0, -1.25, 1.0, 2.0, -0.25, 3.0],
                a: 0.5,
                v: 0.25
            }]
        );
        assert_eq!(fmt_num(1e-7), "0.0000001");
        assert_eq!(
            parse_commands(&stopj_program(2.0)).unwrap(),
            vec![ScriptCommand::Stopj { a: 2.0 }]
        );
    }

    #[test]
    fn parser_defaults_positional_and_errors() {
        let c = parse_commands("movej([1,2,3,4,5,6])\nmovej([1,2,3,4,5,6], 0.3, 0.2)  # c\nstopj(a=1.5)\ntextmsg(\"x\")").unwrap();
        assert_eq!(
            c[0],
            ScriptCommand::Movej {
                q: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                a: 1.4,
                v: 1.05
            }
        );
        assert_eq!(
            c[1],
            ScriptCommand::Movej {
                q: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                a: 0.3,
                v: 0.2
            }
        );
        assert_eq!(c[2], ScriptCommand::Stopj { a: 1.5 });
        for bad in [
            "movej([1,x])",
            "movej(1,2)",
            "movej([1,2]",
            "stopj()",
            "movej([1], a=-1)",
            "stopj(0)",
        ] {
            assert!(parse_commands(bad).is_err(), "{bad}");
        }
    }
}
