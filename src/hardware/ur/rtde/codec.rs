//! Pure RTDE codec: no I/O, no panics on any input.
//!
//! About 750 lines of code; the rest of the file is its unit tests.

/// Packet type bytes.
pub mod kind {
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V'; // 86
    pub const GET_URCONTROL_VERSION: u8 = b'v'; // 118
    pub const TEXT_MESSAGE: u8 = b'M'; // 77
    pub const DATA_PACKAGE: u8 = b'U'; // 85
    pub const SETUP_OUTPUTS: u8 = b'O'; // 79
    pub const SETUP_INPUTS: u8 = b'I'; // 73
    pub const START: u8 = b'S'; // 83
    pub const PAUSE: u8 = b'P'; // 80
}

pub const HEADER_LEN: usize = 3;
pub const PROTOCOL_VERSION: u16 = 2;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("RTDE packet header announces size {0}, below the 3-byte header")]
    BadSize(u16),
    #[error("RTDE {what}: payload too short (need {need} bytes, have {have})")]
    Truncated {
        what: &'static str,
        need: usize,
        have: usize,
    },
    #[error("RTDE {what}: {extra} unexpected trailing bytes")]
    Trailing { what: &'static str, extra: usize },
    #[error("RTDE packet type {0} ({1:?}) is not used in this direction")]
    UnknownType(u8, char),
    #[error("RTDE {what}: text is not UTF-8")]
    NotUtf8 { what: &'static str },
    #[error("RTDE packet would be {0} bytes, above the 65535-byte limit")]
    TooLarge(usize),
    #[error("RTDE unknown data type {0:?}")]
    UnknownDataType(String),
    #[error(
        "RTDE data package: recipe has {types} fields but {values} values were given / value types differ"
    )]
    ValueMismatch { types: usize, values: usize },
}

/// Field types of data packages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl DataType {
    pub fn parse(s: &str) -> Option<DataType> {
        Some(match s {
            "BOOL" => DataType::Bool,
            "UINT8" => DataType::Uint8,
            "UINT32" => DataType::Uint32,
            "UINT64" => DataType::Uint64,
            "INT32" => DataType::Int32,
            "DOUBLE" => DataType::Double,
            "VECTOR3D" => DataType::Vector3d,
            "VECTOR6D" => DataType::Vector6d,
            "VECTOR6INT32" => DataType::Vector6Int32,
            "VECTOR6UINT32" => DataType::Vector6Uint32,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            DataType::Bool => "BOOL",
            DataType::Uint8 => "UINT8",
            DataType::Uint32 => "UINT32",
            DataType::Uint64 => "UINT64",
            DataType::Int32 => "INT32",
            DataType::Double => "DOUBLE",
            DataType::Vector3d => "VECTOR3D",
            DataType::Vector6d => "VECTOR6D",
            DataType::Vector6Int32 => "VECTOR6INT32",
            DataType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Encoded size in bytes.
    pub fn size(self) -> usize {
        match self {
            DataType::Bool | DataType::Uint8 => 1,
            DataType::Uint32 | DataType::Int32 => 4,
            DataType::Uint64 | DataType::Double => 8,
            DataType::Vector3d => 24,
            DataType::Vector6d => 48,
            DataType::Vector6Int32 | DataType::Vector6Uint32 => 24,
        }
    }
}

/// One field value of a data package.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn data_type(&self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Bool,
            Value::Uint8(_) => DataType::Uint8,
            Value::Uint32(_) => DataType::Uint32,
            Value::Uint64(_) => DataType::Uint64,
            Value::Int32(_) => DataType::Int32,
            Value::Double(_) => DataType::Double,
            Value::Vector3d(_) => DataType::Vector3d,
            Value::Vector6d(_) => DataType::Vector6d,
            Value::Vector6Int32(_) => DataType::Vector6Int32,
            Value::Vector6Uint32(_) => DataType::Vector6Uint32,
        }
    }

    /// Zero of a type (the fake controller's value for unmodelled fields).
    pub fn zero(t: DataType) -> Value {
        match t {
            DataType::Bool => Value::Bool(false),
            DataType::Uint8 => Value::Uint8(0),
            DataType::Uint32 => Value::Uint32(0),
            DataType::Uint64 => Value::Uint64(0),
            DataType::Int32 => Value::Int32(0),
            DataType::Double => Value::Double(0.0),
            DataType::Vector3d => Value::Vector3d([0.0; 3]),
            DataType::Vector6d => Value::Vector6d([0.0; 6]),
            DataType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            DataType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }
}

/// Packets a client sends to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientPacket {
    RequestProtocolVersion(u16),
    GetControllerVersion,
    /// Output recipe: frequency (Hz) and variable names.
    SetupOutputs {
        frequency: f64,
        variables: Vec<String>,
    },
    SetupInputs {
        variables: Vec<String>,
    },
    Start,
    Pause,
    TextMessage {
        message: String,
        source: String,
        level: u8,
    },
    /// Input data package: recipe id and raw field bytes.
    Data {
        recipe_id: u8,
        payload: Vec<u8>,
    },
}

/// Packets the controller sends to a client.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerPacket {
    ProtocolVersionAccepted(bool),
    ControllerVersion {
        major: u32,
        minor: u32,
        bugfix: u32,
        build: u32,
    },
    /// Recipe id and one type name per variable (`"NOT_FOUND"` for unknown names).
    SetupOutputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    /// Recipe id and one type name per variable (`"IN_USE"`, `"NOT_FOUND"` on failure).
    SetupInputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    StartAccepted(bool),
    PauseAccepted(bool),
    TextMessage {
        message: String,
        source: String,
        level: u8,
    },
    /// Output data package: recipe id and raw field bytes.
    Data {
        recipe_id: u8,
        payload: Vec<u8>,
    },
}

/// Text-message levels.
pub mod level {
    pub const EXCEPTION: u8 = 0;
    pub const ERROR: u8 = 1;
    pub const WARNING: u8 = 2;
    pub const INFO: u8 = 3;
}

fn frame(kind: u8, payload: &[u8]) -> Result<Vec<u8>, CodecError> {
    let size = payload.len() + HEADER_LEN;
    let size16 = u16::try_from(size).map_err(|_| CodecError::TooLarge(size))?;
    let mut out = Vec::with_capacity(size);
    out.extend_from_slice(&size16.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

fn text_payload(message: &str, source: &str, level: u8) -> Vec<u8> {
    // Each string is length-prefixed with one byte: longer text is cut at a char boundary.
    fn cut(s: &str) -> &str {
        if s.len() <= 255 {
            return s;
        }
        let mut end = 255;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        &s[..end]
    }
    let (m, s) = (cut(message), cut(source));
    let mut p = Vec::with_capacity(m.len() + s.len() + 3);
    p.push(m.len() as u8);
    p.extend_from_slice(m.as_bytes());
    p.push(s.len() as u8);
    p.extend_from_slice(s.as_bytes());
    p.push(level);
    p
}

/// Encode a client packet (header included).
pub fn encode_client(p: &ClientPacket) -> Result<Vec<u8>, CodecError> {
    match p {
        ClientPacket::RequestProtocolVersion(v) => {
            frame(kind::REQUEST_PROTOCOL_VERSION, &v.to_be_bytes())
        }
        ClientPacket::GetControllerVersion => frame(kind::GET_URCONTROL_VERSION, &[]),
        ClientPacket::SetupOutputs {
            frequency,
            variables,
        } => {
            let mut pl = frequency.to_be_bytes().to_vec();
            pl.extend_from_slice(variables.join(",").as_bytes());
            frame(kind::SETUP_OUTPUTS, &pl)
        }
        ClientPacket::SetupInputs { variables } => {
            frame(kind::SETUP_INPUTS, variables.join(",").as_bytes())
        }
        ClientPacket::Start => frame(kind::START, &[]),
        ClientPacket::Pause => frame(kind::PAUSE, &[]),
        ClientPacket::TextMessage {
            message,
            source,
            level,
        } => frame(kind::TEXT_MESSAGE, &text_payload(message, source, *level)),
        ClientPacket::Data { recipe_id, payload } => {
            let mut pl = vec![*recipe_id];
            pl.extend_from_slice(payload);
            frame(kind::DATA_PACKAGE, &pl)
        }
    }
}

/// Encode a server packet (header included).
pub fn encode_server(p: &ServerPacket) -> Result<Vec<u8>, CodecError> {
    match p {
        ServerPacket::ProtocolVersionAccepted(ok) => {
            frame(kind::REQUEST_PROTOCOL_VERSION, &[*ok as u8])
        }
        ServerPacket::ControllerVersion {
            major,
            minor,
            bugfix,
            build,
        } => {
            let mut pl = Vec::with_capacity(16);
            for v in [major, minor, bugfix, build] {
                pl.extend_from_slice(&v.to_be_bytes());
            }
            frame(kind::GET_URCONTROL_VERSION, &pl)
        }
        ServerPacket::SetupOutputsReply { recipe_id, types } => {
            let mut pl = vec![*recipe_id];
            pl.extend_from_slice(types.join(",").as_bytes());
            frame(kind::SETUP_OUTPUTS, &pl)
        }
        ServerPacket::SetupInputsReply { recipe_id, types } => {
            let mut pl = vec![*recipe_id];
            pl.extend_from_slice(types.join(",").as_bytes());
            frame(kind::SETUP_INPUTS, &pl)
        }
        ServerPacket::StartAccepted(ok) => frame(kind::START, &[*ok as u8]),
        ServerPacket::PauseAccepted(ok) => frame(kind::PAUSE, &[*ok as u8]),
        ServerPacket::TextMessage {
            message,
            source,
            level,
        } => frame(kind::TEXT_MESSAGE, &text_payload(message, source, *level)),
        ServerPacket::Data { recipe_id, payload } => {
            let mut pl = vec![*recipe_id];
            pl.extend_from_slice(payload);
            frame(kind::DATA_PACKAGE, &pl)
        }
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], what: &'static str) -> Self {
        Reader { buf, pos: 0, what }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        let have = self.buf.len() - self.pos;
        if have < n {
            return Err(CodecError::Truncated {
                what: self.what,
                need: self.pos + n,
                have: self.buf.len(),
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    fn arr<const N: usize>(&mut self) -> Result<[u8; N], CodecError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.buf[self.pos..];
        self.pos = self.buf.len();
        s
    }
    fn str(&mut self, n: usize) -> Result<String, CodecError> {
        let what = self.what;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| CodecError::NotUtf8 { what })
    }
    fn finish(&self) -> Result<(), CodecError> {
        if self.pos != self.buf.len() {
            return Err(CodecError::Trailing {
                what: self.what,
                extra: self.buf.len() - self.pos,
            });
        }
        Ok(())
    }
}

fn split_list(s: &str) -> Vec<String> {
    // Clients such as SDU's ur_rtde end the list with a comma ("a,b,c,"): a real
    // controller accepts that, so empty items are dropped.
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(String::from)
        .collect()
}

fn text_message(r: &mut Reader<'_>) -> Result<(String, String, u8), CodecError> {
    let n = r.u8()? as usize;
    let m = String::from_utf8_lossy(r.take(n)?).into_owned();
    let n = r.u8()? as usize;
    let s = String::from_utf8_lossy(r.take(n)?).into_owned();
    let level = r.u8()?;
    Ok((m, s, level))
}

/// Decode one client→controller packet from its type byte and payload (header removed).
pub fn decode_client(kind_byte: u8, payload: &[u8]) -> Result<ClientPacket, CodecError> {
    match kind_byte {
        kind::REQUEST_PROTOCOL_VERSION => {
            let mut r = Reader::new(payload, "request protocol version");
            let v = u16::from_be_bytes(r.arr()?);
            r.finish()?;
            Ok(ClientPacket::RequestProtocolVersion(v))
        }
        kind::GET_URCONTROL_VERSION => {
            Reader::new(payload, "get controller version").finish()?;
            Ok(ClientPacket::GetControllerVersion)
        }
        kind::SETUP_OUTPUTS => {
            let mut r = Reader::new(payload, "setup outputs");
            let frequency = f64::from_be_bytes(r.arr()?);
            let rest = r.rest();
            let names = std::str::from_utf8(rest).map_err(|_| CodecError::NotUtf8 {
                what: "setup outputs",
            })?;
            Ok(ClientPacket::SetupOutputs {
                frequency,
                variables: split_list(names),
            })
        }
        kind::SETUP_INPUTS => {
            let names = std::str::from_utf8(payload).map_err(|_| CodecError::NotUtf8 {
                what: "setup inputs",
            })?;
            Ok(ClientPacket::SetupInputs {
                variables: split_list(names),
            })
        }
        kind::START => {
            Reader::new(payload, "start").finish()?;
            Ok(ClientPacket::Start)
        }
        kind::PAUSE => {
            Reader::new(payload, "pause").finish()?;
            Ok(ClientPacket::Pause)
        }
        kind::TEXT_MESSAGE => {
            let mut r = Reader::new(payload, "text message");
            let (message, source, level) = text_message(&mut r)?;
            r.finish()?;
            Ok(ClientPacket::TextMessage {
                message,
                source,
                level,
            })
        }
        kind::DATA_PACKAGE => {
            let mut r = Reader::new(payload, "data package");
            let recipe_id = r.u8()?;
            Ok(ClientPacket::Data {
                recipe_id,
                payload: r.rest().to_vec(),
            })
        }
        k => Err(CodecError::UnknownType(k, k as char)),
    }
}

fn accepted(payload: &[u8], what: &'static str) -> Result<bool, CodecError> {
    let mut r = Reader::new(payload, what);
    let v = r.u8()?;
    r.finish()?;
    Ok(v != 0)
}

/// Decode one controller→client packet from its type byte and payload (header removed).
pub fn decode_server(kind_byte: u8, payload: &[u8]) -> Result<ServerPacket, CodecError> {
    match kind_byte {
        kind::REQUEST_PROTOCOL_VERSION => Ok(ServerPacket::ProtocolVersionAccepted(accepted(
            payload,
            "protocol version reply",
        )?)),
        kind::GET_URCONTROL_VERSION => {
            let mut r = Reader::new(payload, "controller version");
            let major = u32::from_be_bytes(r.arr()?);
            let minor = u32::from_be_bytes(r.arr()?);
            let bugfix = u32::from_be_bytes(r.arr()?);
            let build = u32::from_be_bytes(r.arr()?);
            r.finish()?;
            Ok(ServerPacket::ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            })
        }
        kind::SETUP_OUTPUTS | kind::SETUP_INPUTS => {
            let what = if kind_byte == kind::SETUP_OUTPUTS {
                "setup outputs reply"
            } else {
                "setup inputs reply"
            };
            let mut r = Reader::new(payload, what);
            let recipe_id = r.u8()?;
            let n = payload.len() - 1;
            let types = split_list(&r.str(n)?);
            if kind_byte == kind::SETUP_OUTPUTS {
                Ok(ServerPacket::SetupOutputsReply { recipe_id, types })
            } else {
                Ok(ServerPacket::SetupInputsReply { recipe_id, types })
            }
        }
        kind::START => Ok(ServerPacket::StartAccepted(accepted(
            payload,
            "start reply",
        )?)),
        kind::PAUSE => Ok(ServerPacket::PauseAccepted(accepted(
            payload,
            "pause reply",
        )?)),
        kind::TEXT_MESSAGE => {
            let mut r = Reader::new(payload, "text message");
            let (message, source, level) = text_message(&mut r)?;
            r.finish()?;
            Ok(ServerPacket::TextMessage {
                message,
                source,
                level,
            })
        }
        kind::DATA_PACKAGE => {
            let mut r = Reader::new(payload, "data package");
            let recipe_id = r.u8()?;
            Ok(ServerPacket::Data {
                recipe_id,
                payload: r.rest().to_vec(),
            })
        }
        k => Err(CodecError::UnknownType(k, k as char)),
    }
}

/// Parse a list of type names from a setup reply into data types.
pub fn parse_types(types: &[String]) -> Result<Vec<DataType>, CodecError> {
    types
        .iter()
        .map(|t| DataType::parse(t).ok_or_else(|| CodecError::UnknownDataType(t.clone())))
        .collect()
}

/// Encode the field values of a data package (without recipe id).
pub fn encode_values(values: &[Value]) -> Vec<u8> {
    let mut out = Vec::new();
    for v in values {
        match v {
            Value::Bool(b) => out.push(*b as u8),
            Value::Uint8(x) => out.push(*x),
            Value::Uint32(x) => out.extend_from_slice(&x.to_be_bytes()),
            Value::Uint64(x) => out.extend_from_slice(&x.to_be_bytes()),
            Value::Int32(x) => out.extend_from_slice(&x.to_be_bytes()),
            Value::Double(x) => out.extend_from_slice(&x.to_be_bytes()),
            Value::Vector3d(a) => a
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(a) => a
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(a) => a
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(a) => a
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }
    out
}

/// Decode the field bytes of a data package (without recipe id) by recipe types.
/// The payload must be exactly as long as the recipe.
pub fn decode_values(payload: &[u8], types: &[DataType]) -> Result<Vec<Value>, CodecError> {
    let mut r = Reader::new(payload, "data package fields");
    let mut out = Vec::with_capacity(types.len());
    for t in types {
        let v = match t {
            DataType::Bool => Value::Bool(r.u8()? != 0),
            DataType::Uint8 => Value::Uint8(r.u8()?),
            DataType::Uint32 => Value::Uint32(u32::from_be_bytes(r.arr()?)),
            DataType::Uint64 => Value::Uint64(u64::from_be_bytes(r.arr()?)),
            DataType::Int32 => Value::Int32(i32::from_be_bytes(r.arr()?)),
            DataType::Double => Value::Double(f64::from_be_bytes(r.arr()?)),
            DataType::Vector3d => {
                let mut a = [0.0; 3];
                for x in &mut a {
                    *x = f64::from_be_bytes(r.arr()?);
                }
                Value::Vector3d(a)
            }
            DataType::Vector6d => {
                let mut a = [0.0; 6];
                for x in &mut a {
                    *x = f64::from_be_bytes(r.arr()?);
                }
                Value::Vector6d(a)
            }
            DataType::Vector6Int32 => {
                let mut a = [0i32; 6];
                for x in &mut a {
                    *x = i32::from_be_bytes(r.arr()?);
                }
                Value::Vector6Int32(a)
            }
            DataType::Vector6Uint32 => {
                let mut a = [0u32; 6];
                for x in &mut a {
                    *x = u32::from_be_bytes(r.arr()?);
                }
                Value::Vector6Uint32(a)
            }
        };
        out.push(v);
    }
    r.finish()?;
    Ok(out)
}

/// Incremental splitter of a byte stream into `(type, payload)` packets.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
}

impl Framer {
    pub fn new() -> Self {
        Framer { buf: Vec::new() }
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held that do not yet form a whole packet.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// The next whole packet, `Ok(None)` if more bytes are needed, or an error if the
    /// stream is corrupt (a size below the header size; the stream cannot be resynchronised).
    pub fn next_packet(&mut self) -> Result<Option<(u8, Vec<u8>)>, CodecError> {
        if self.buf.len() < HEADER_LEN {
            return Ok(None);
        }
        let size = u16::from_be_bytes([self.buf[0], self.buf[1]]);
        if (size as usize) < HEADER_LEN {
            return Err(CodecError::BadSize(size));
        }
        let size = size as usize;
        if self.buf.len() < size {
            return Ok(None);
        }
        let kind = self.buf[2];
        let payload = self.buf[HEADER_LEN..size].to_vec();
        self.buf.drain(..size);
        Ok(Some((kind, payload)))
    }
}

/// RTDE output variables this crate knows, with their types (RTDE guide, output table).
/// The fake controller serves these; others get `NOT_FOUND`.
pub fn output_type(name: &str) -> Option<DataType> {
    use DataType::*;
    Some(match name {
        "timestamp"
        | "actual_execution_time"
        | "speed_scaling"
        | "target_speed_fraction"
        | "actual_momentum"
        | "actual_main_voltage"
        | "actual_robot_voltage"
        | "actual_robot_current"
        | "standard_analog_input0"
        | "standard_analog_input1"
        | "standard_analog_output0"
        | "standard_analog_output1"
        | "tool_analog_input0"
        | "tool_analog_input1"
        | "tool_output_current"
        | "tool_temperature"
        | "payload"
        | "io_current"
        | "speed_scaling_combined" => Double,
        "target_q"
        | "target_qd"
        | "target_qdd"
        | "target_current"
        | "target_moment"
        | "actual_q"
        | "actual_qd"
        | "actual_current"
        | "joint_control_output"
        | "actual_TCP_pose"
        | "actual_TCP_speed"
        | "actual_TCP_force"
        | "target_TCP_pose"
        | "target_TCP_speed"
        | "joint_temperatures"
        | "actual_joint_voltage"
        | "elbow_position"
        | "elbow_velocity"
        | "tcp_force_scalar_dummy"
        | "ft_raw_wrench"
        | "actual_current_window"
        | "actual_current_as_torque"
        | "payload_inertia" => Vector6d,
        "actual_tool_accelerometer" | "payload_cog" => Vector3d,
        "robot_mode" | "safety_mode" | "safety_status" | "tool_mode" | "tool_output_voltage" => {
            Int32
        }
        "joint_mode" => Vector6Int32,
        "runtime_state"
        | "robot_status_bits"
        | "safety_status_bits"
        | "analog_io_types"
        | "tool_analog_input_types"
        | "output_bit_registers0_to_31"
        | "output_bit_registers32_to_63"
        | "script_control_line" => Uint32,
        "actual_digital_input_bits" | "actual_digital_output_bits" => Uint64,
        "tool_output_mode" | "tool_digital_output0_mode" | "tool_digital_output1_mode" => Uint8,
        _ => {
            if let Some(n) = name.strip_prefix("output_int_register_") {
                if n.parse::<u8>().map(|i| i < 48).unwrap_or(false) {
                    return Some(Int32);
                }
            } else if let Some(n) = name.strip_prefix("output_double_register_") {
                if n.parse::<u8>().map(|i| i < 48).unwrap_or(false) {
                    return Some(Double);
                }
            } else if let Some(n) = name.strip_prefix("output_bit_register_")
                && n.parse::<u8>()
                    .map(|i| (64..128).contains(&i))
                    .unwrap_or(false)
            {
                return Some(Bool);
            }
            return None;
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_protocol_version_bytes() {
        let b = encode_client(&ClientPacket::RequestProtocolVersion(2)).unwrap();
        assert_eq!(b, vec![0x00, 0x05, 0x56, 0x00, 0x02]);
        assert_eq!(
            decode_client(b[2], &b[3..]).unwrap(),
            ClientPacket::RequestProtocolVersion(2)
        );
    }

    #[test]
    fn get_version_and_reply_bytes() {
        assert_eq!(
            encode_client(&ClientPacket::GetControllerVersion).unwrap(),
            vec![0, 3, b'v']
        );
        let reply = [
            0u8, 19, b'v', 0, 0, 0, 5, 0, 0, 0, 11, 0, 0, 0, 1, 0, 1, 0xA8, 0x5E,
        ];
        assert_eq!(
            decode_server(reply[2], &reply[3..]).unwrap(),
            ServerPacket::ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108_638
            }
        );
        let encoded = encode_server(&ServerPacket::ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108_638,
        })
        .unwrap();
        assert_eq!(encoded, reply.to_vec());
    }

    #[test]
    fn setup_outputs_hand_built_with_trailing_comma() {
        // 125.0 as big-endian f64 is 40 5F 40 00 00 00 00 00.
        let mut b = vec![0, 0, b'O', 0x40, 0x5F, 0x40, 0, 0, 0, 0, 0];
        b.extend_from_slice(b"actual_q,robot_mode,");
        let n = b.len() as u16;
        b[0..2].copy_from_slice(&n.to_be_bytes());
        let p = decode_client(b[2], &b[3..]).unwrap();
        assert_eq!(
            p,
            ClientPacket::SetupOutputs {
                frequency: 125.0,
                variables: vec!["actual_q".to_string(), "robot_mode".to_string()]
            }
        );
        // Re-encoded without the trailing comma: one byte shorter, size field adjusted.
        let again = encode_client(&p).unwrap();
        assert_eq!(again.len(), b.len() - 1);
        assert_eq!(
            u16::from_be_bytes([again[0], again[1]]) as usize,
            again.len()
        );
        assert_eq!(&again[2..], &b[2..b.len() - 1]);
    }

    #[test]
    fn setup_outputs_reply_with_not_found() {
        let mut b = vec![0, 0, b'O', 1];
        b.extend_from_slice(b"VECTOR6D,NOT_FOUND,INT32");
        let n = b.len() as u16;
        b[0..2].copy_from_slice(&n.to_be_bytes());
        let p = decode_server(b[2], &b[3..]).unwrap();
        let ServerPacket::SetupOutputsReply { recipe_id, types } = &p else {
            panic!("{p:?}")
        };
        assert_eq!(*recipe_id, 1);
        assert_eq!(types, &["VECTOR6D", "NOT_FOUND", "INT32"]);
        assert_eq!(
            parse_types(types),
            Err(CodecError::UnknownDataType("NOT_FOUND".into()))
        );
        assert_eq!(encode_server(&p).unwrap(), b);
    }

    #[test]
    fn start_pause_and_replies() {
        assert_eq!(
            encode_client(&ClientPacket::Start).unwrap(),
            vec![0, 3, b'S']
        );
        assert_eq!(
            encode_client(&ClientPacket::Pause).unwrap(),
            vec![0, 3, b'P']
        );
        assert_eq!(
            decode_server(b'S', &[1]).unwrap(),
            ServerPacket::StartAccepted(true)
        );
        assert_eq!(
            decode_server(b'P', &[0]).unwrap(),
            ServerPacket::PauseAccepted(false)
        );
        assert_eq!(
            decode_server(b'V', &[1]).unwrap(),
            ServerPacket::ProtocolVersionAccepted(true)
        );
        assert!(matches!(
            decode_server(b'S', &[]),
            Err(CodecError::Truncated { .. })
        ));
        assert!(matches!(
            decode_server(b'S', &[1, 1]),
            Err(CodecError::Trailing { .. })
        ));
        assert!(matches!(
            decode_client(b'S', &[9]),
            Err(CodecError::Trailing { .. })
        ));
    }

    #[test]
    fn text_message_v2_layout() {
        let b = encode_server(&ServerPacket::TextMessage {
            message: "hi".into(),
            source: "ctl".into(),
            level: level::WARNING,
        })
        .unwrap();
        assert_eq!(b, vec![0, 11, b'M', 2, b'h', b'i', 3, b'c', b't', b'l', 2]);
        assert!(matches!(
            decode_server(b'M', &[5, b'a']),
            Err(CodecError::Truncated { .. })
        ));
        assert!(matches!(
            decode_server(b'M', &[0, 0]),
            Err(CodecError::Truncated { .. })
        ));
        // Over-long text is cut to 255 bytes, not wrapped.
        let long = "é".repeat(200);
        let b = encode_client(&ClientPacket::TextMessage {
            message: long,
            source: String::new(),
            level: 3,
        })
        .unwrap();
        assert_eq!(b[3], 254);
        let ClientPacket::TextMessage { message, .. } = decode_client(b[2], &b[3..]).unwrap()
        else {
            panic!()
        };
        assert_eq!(message.chars().count(), 127);
    }

    #[test]
    fn data_values_round_trip_and_exact_layout() {
        let types = [
            DataType::Double,
            DataType::Int32,
            DataType::Uint32,
            DataType::Vector6d,
            DataType::Bool,
        ];
        let vals = vec![
            Value::Double(1.5),
            Value::Int32(-3),
            Value::Uint32(7),
            Value::Vector6d([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]),
            Value::Bool(true),
        ];
        let bytes = encode_values(&vals);
        assert_eq!(bytes.len(), 8 + 4 + 4 + 48 + 1);
        assert_eq!(&bytes[..8], &[0x3F, 0xF8, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&bytes[8..12], &[0xFF, 0xFF, 0xFF, 0xFD]);
        assert_eq!(decode_values(&bytes, &types).unwrap(), vals);
        for cut in 0..bytes.len() {
            assert!(decode_values(&bytes[..cut], &types).is_err(), "cut {cut}");
        }
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(
            decode_values(&long, &types),
            Err(CodecError::Trailing { .. })
        ));
        let pkt = encode_server(&ServerPacket::Data {
            recipe_id: 1,
            payload: bytes.clone(),
        })
        .unwrap();
        assert_eq!(pkt[2], b'U');
        assert_eq!(pkt[3], 1);
        assert_eq!(
            decode_server(pkt[2], &pkt[3..]).unwrap(),
            ServerPacket::Data {
                recipe_id: 1,
                payload: bytes
            }
        );
    }

    #[test]
    fn framer_splits_and_waits_and_rejects() {
        let mut f = Framer::new();
        let a = encode_client(&ClientPacket::Start).unwrap();
        let b = encode_client(&ClientPacket::RequestProtocolVersion(2)).unwrap();
        let mut all = a.clone();
        all.extend_from_slice(&b);
        // Byte by byte.
        let mut got = Vec::new();
        for byte in &all {
            f.push(&[*byte]);
            while let Some(p) = f.next_packet().unwrap() {
                got.push(p);
            }
        }
        assert_eq!(got, vec![(b'S', vec![]), (b'V', vec![0, 2])]);
        assert_eq!(f.pending(), 0);
        let mut bad = Framer::new();
        bad.push(&[0, 2, b'S']);
        assert_eq!(bad.next_packet(), Err(CodecError::BadSize(2)));
    }

    #[test]
    fn malformed_inputs_never_panic() {
        let kinds = [b'V', b'v', b'M', b'U', b'O', b'I', b'S', b'P', b'X', 0, 255];
        let mut seed: u32 = 12345;
        for len in 0..40 {
            for _ in 0..20 {
                let buf: Vec<u8> = (0..len)
                    .map(|_| {
                        seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
                        (seed >> 16) as u8
                    })
                    .collect();
                for k in kinds {
                    let _ = decode_client(k, &buf);
                    let _ = decode_server(k, &buf);
                }
                let _ = decode_values(&buf, &[DataType::Vector6d, DataType::Int32]);
                let mut f = Framer::new();
                f.push(&buf);
                for _ in 0..50 {
                    match f.next_packet() {
                        Ok(Some(_)) => {}
                        _ => break,
                    }
                }
            }
        }
        assert!(matches!(
            decode_server(b'X', &[]),
            Err(CodecError::UnknownType(b'X', 'X'))
        ));
        assert!(matches!(
            decode_server(b'O', &[1, 0xFF, 0xFE]),
            Err(CodecError::NotUtf8 { .. })
        ));
        assert!(matches!(
            decode_server(b'v', &[0; 15]),
            Err(CodecError::Truncated { .. })
        ));
    }

    #[test]
    fn output_table_knows_the_driver_recipe() {
        assert_eq!(output_type("actual_q"), Some(DataType::Vector6d));
        assert_eq!(output_type("runtime_state"), Some(DataType::Uint32));
        assert_eq!(output_type("safety_mode"), Some(DataType::Int32));
        assert_eq!(output_type("output_int_register_12"), Some(DataType::Int32));
        assert_eq!(output_type("output_int_register_99"), None);
        assert_eq!(output_type("no_such_thing"), None);
    }
}
