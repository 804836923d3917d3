//! RTDE (Real-Time Data Exchange, TCP port 30004), protocol version 2.
//!
//! [`codec`] is a pure encoder/decoder of every packet type used here; [`RtdeClient`]
//! is the blocking socket client built on it. Layout (all big-endian): a header of
//! `u16 size` (header included) and `u8 type`, then the payload.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

pub mod codec;

use codec::{ClientPacket, CodecError, DataType, Framer, ServerPacket, Value};

use crate::hardware::robot::RobotError;

impl From<CodecError> for RobotError {
    fn from(e: CodecError) -> Self {
        RobotError::Protocol {
            what: e.to_string(),
        }
    }
}

fn io_to_robot(e: std::io::Error, what: &str) -> RobotError {
    use std::io::ErrorKind::*;
    match e.kind() {
        WouldBlock | TimedOut => RobotError::Timeout {
            what: what.to_string(),
            after: Duration::ZERO,
        },
        _ => RobotError::Disconnected {
            what: format!("{what}: {e}"),
        },
    }
}

/// Controller software version reported over RTDE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// e-Series (and later) controllers run software 5.x or newer; CB3 runs 3.x.
    pub fn is_e_series(&self) -> bool {
        self.major >= 5
    }
}

/// What a read of the stream produced.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// A data package decoded by the output recipe, in recipe order.
    Data(Vec<Value>),
    /// A text message from the controller.
    Text {
        message: String,
        source: String,
        level: u8,
    },
}

/// Blocking RTDE client: connect, negotiate v2, set up one output recipe, start, read.
pub struct RtdeClient {
    stream: TcpStream,
    framer: Framer,
    version: ControllerVersion,
    recipe: Option<(u8, Vec<String>, Vec<DataType>)>,
    io_timeout: Duration,
    /// Text messages that arrived while waiting for a reply.
    pub pending_text: Vec<(String, String, u8)>,
}

impl RtdeClient {
    /// Connect to `addr`, negotiate protocol version 2 and read the controller version.
    pub fn connect(addr: impl ToSocketAddrs, io_timeout: Duration) -> Result<Self, RobotError> {
        let addrs: Vec<SocketAddr> = addr
            .to_socket_addrs()
            .map_err(|e| RobotError::Disconnected {
                what: format!("cannot resolve RTDE address: {e}"),
            })?
            .collect();
        let first = addrs.first().ok_or_else(|| RobotError::Disconnected {
            what: "RTDE address resolves to nothing".into(),
        })?;
        let stream = TcpStream::connect_timeout(first, io_timeout).map_err(|e| {
            RobotError::Disconnected {
                what: format!("cannot connect to RTDE at {first}: {e}"),
            }
        })?;
        let _ = stream.set_nodelay(true);
        stream
            .set_read_timeout(Some(io_timeout))
            .and_then(|_| stream.set_write_timeout(Some(io_timeout)))
            .map_err(|e| io_to_robot(e, "configuring RTDE socket"))?;
        let mut c = RtdeClient {
            stream,
            framer: Framer::new(),
            version: ControllerVersion {
                major: 0,
                minor: 0,
                bugfix: 0,
                build: 0,
            },
            recipe: None,
            io_timeout,
            pending_text: Vec::new(),
        };
        c.send(&ClientPacket::RequestProtocolVersion(
            codec::PROTOCOL_VERSION,
        ))?;
        match c.reply(codec::kind::REQUEST_PROTOCOL_VERSION)? {
            ServerPacket::ProtocolVersionAccepted(true) => {}
            _ => {
                return Err(RobotError::Rejected {
                    reason: "controller refused RTDE protocol version 2; update the controller to software 3.10/5.4 or newer"
                        .into(),
                });
            }
        }
        c.send(&ClientPacket::GetControllerVersion)?;
        if let ServerPacket::ControllerVersion {
            major,
            minor,
            bugfix,
            build,
        } = c.reply(codec::kind::GET_URCONTROL_VERSION)?
        {
            c.version = ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            };
        }
        Ok(c)
    }

    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }

    /// Configure the output recipe. Every variable must be known to the controller.
    pub fn setup_outputs(&mut self, variables: &[&str], frequency: f64) -> Result<u8, RobotError> {
        let names: Vec<String> = variables.iter().map(|s| s.to_string()).collect();
        self.send(&ClientPacket::SetupOutputs {
            frequency,
            variables: names.clone(),
        })?;
        let ServerPacket::SetupOutputsReply { recipe_id, types } =
            self.reply(codec::kind::SETUP_OUTPUTS)?
        else {
            return Err(RobotError::Protocol {
                what: "setup outputs: wrong reply".into(),
            });
        };
        if types.len() != names.len() {
            return Err(RobotError::Protocol {
                what: format!(
                    "setup outputs: asked for {} variables, controller answered {} types",
                    names.len(),
                    types.len()
                ),
            });
        }
        let unknown: Vec<&str> = names
            .iter()
            .zip(&types)
            .filter(|(_, t)| DataType::parse(t).is_none())
            .map(|(n, _)| n.as_str())
            .collect();
        if !unknown.is_empty() || recipe_id == 0 {
            return Err(RobotError::Rejected {
                reason: format!(
                    "RTDE output recipe refused (recipe id {recipe_id}); unknown variables: [{}] — this controller software does not provide them",
                    unknown.join(", ")
                ),
            });
        }
        let dtypes = codec::parse_types(&types)?;
        self.recipe = Some((recipe_id, names, dtypes));
        Ok(recipe_id)
    }

    /// Start the data stream.
    pub fn start(&mut self) -> Result<(), RobotError> {
        self.send(&ClientPacket::Start)?;
        match self.reply(codec::kind::START)? {
            ServerPacket::StartAccepted(true) => Ok(()),
            _ => Err(RobotError::Rejected {
                reason: "RTDE start refused: set up an output recipe first".into(),
            }),
        }
    }

    /// Pause the data stream (packets already sent may still arrive and are skipped).
    pub fn pause(&mut self) -> Result<(), RobotError> {
        self.send(&ClientPacket::Pause)?;
        match self.reply(codec::kind::PAUSE)? {
            ServerPacket::PauseAccepted(true) => Ok(()),
            _ => Err(RobotError::Rejected {
                reason: "RTDE pause refused".into(),
            }),
        }
    }

    /// Change the socket read timeout used by [`RtdeClient::read`].
    pub fn set_read_timeout(&mut self, t: Duration) -> Result<(), RobotError> {
        self.io_timeout = t;
        self.stream
            .set_read_timeout(Some(t))
            .map_err(|e| io_to_robot(e, "configuring RTDE socket"))
    }

    /// Read the next data package or text message. Times out with [`RobotError::Timeout`]
    /// when nothing arrives within the read timeout.
    pub fn read(&mut self) -> Result<Incoming, RobotError> {
        loop {
            if let Some(t) = self.pending_text.pop() {
                return Ok(Incoming::Text {
                    message: t.0,
                    source: t.1,
                    level: t.2,
                });
            }
            let (kind, payload) = self.next_raw()?;
            match codec::decode_server(kind, &payload)? {
                ServerPacket::Data { recipe_id, payload } => {
                    let Some((id, _, types)) = &self.recipe else {
                        continue;
                    };
                    if recipe_id != *id {
                        continue;
                    }
                    return Ok(Incoming::Data(codec::decode_values(&payload, types)?));
                }
                ServerPacket::TextMessage {
                    message,
                    source,
                    level,
                } => {
                    return Ok(Incoming::Text {
                        message,
                        source,
                        level,
                    });
                }
                // Late replies (e.g. to a pause) are ignored.
                _ => continue,
            }
        }
    }

    /// Names of the output recipe, in order.
    pub fn output_names(&self) -> &[String] {
        self.recipe.as_ref().map(|r| r.1.as_slice()).unwrap_or(&[])
    }

    fn send(&mut self, p: &ClientPacket) -> Result<(), RobotError> {
        let bytes = codec::encode_client(p)?;
        self.stream
            .write_all(&bytes)
            .map_err(|e| io_to_robot(e, "sending to RTDE"))
    }

    fn next_raw(&mut self) -> Result<(u8, Vec<u8>), RobotError> {
        let mut buf = [0u8; 4096];
        loop {
            if let Some(p) = self.framer.next_packet()? {
                return Ok(p);
            }
            match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(RobotError::Disconnected {
                        what: "RTDE connection closed by the controller".into(),
                    });
                }
                Ok(n) => self.framer.push(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(match io_to_robot(e, "RTDE data") {
                        RobotError::Timeout { what, .. } => RobotError::Timeout {
                            what,
                            after: self.io_timeout,
                        },
                        other => other,
                    });
                }
            }
        }
    }

    /// Wait for the reply of type `kind`, keeping text messages and skipping data packages.
    fn reply(&mut self, kind: u8) -> Result<ServerPacket, RobotError> {
        for _ in 0..10_000 {
            let (k, payload) = self.next_raw()?;
            if k == codec::kind::TEXT_MESSAGE {
                if let Ok(ServerPacket::TextMessage {
                    message,
                    source,
                    level,
                }) = codec::decode_server(k, &payload)
                {
                    self.pending_text.push((message, source, level));
                }
                continue;
            }
            if k == codec::kind::DATA_PACKAGE {
                continue;
            }
            if k != kind {
                return Err(RobotError::Protocol {
                    what: format!(
                        "expected RTDE reply {:?}, got packet type {:?}",
                        kind as char, k as char
                    ),
                });
            }
            return Ok(codec::decode_server(k, &payload)?);
        }
        Err(RobotError::Protocol {
            what: "no RTDE reply among 10000 packets".into(),
        })
    }

    /// Close the connection (also done on drop).
    pub fn shutdown(&self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }

    /// A handle that can close this connection from another thread.
    pub fn closer(&self) -> Option<TcpStream> {
        self.stream.try_clone().ok()
    }
}
