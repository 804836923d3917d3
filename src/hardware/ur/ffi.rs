//! Binding to the receive interface of ur_rtde (SDU Robotics' C++ RTDE client),
//! feature `ur-rtde`: [`UrRtdeReceive`] reads joints, TCP pose and modes through
//! `ur_rtde::RTDEReceiveInterface`, beside (not instead of) the native
//! [`UrRobot`](super::UrRobot). Only the receive side is bound; ur_rtde's control
//! interface uploads its own URScript control program and commands it through RTDE
//! input registers, which the fake controller does not run, so it is untested here and
//! left out.
//!
//! The C ABI shim (`ffi/shim.cpp`) catches every C++ exception and turns it into a
//! status code and message, mapped to [`RobotError`]. Behaviours of ur_rtde 1.6 this
//! wrapper works around or inherits:
//!
//! * The RTDE port is fixed at 30004 (ur_rtde has no port parameter); a fake must
//!   listen there, e.g. on its own 127.0.0.N ([`FakeUrConfig::bind_address`](super::FakeUrConfig::bind_address)).
//! * ur_rtde's getters keep returning the last values after the connection is lost;
//!   the shim checks the connection first, so reads fail with
//!   [`RobotError::Disconnected`] instead of returning stale data.
//! * Each getter locks ur_rtde's state separately: `actual_q()` then `actual_qd()` may
//!   come from two different data packages (2 ms apart at 500 Hz).
//! * [`UrRtdeReceive::reconnect`] builds a new interface (same host, frequency and
//!   variables): ur_rtde's own `reconnect()` resets the frequency to the controller
//!   default and waits without a bound for the first data package.
//! * ur_rtde's `disconnect()` sleeps 500 ms, and so does its destructor: dropping a
//!   connected receiver takes about 1 s, reconnecting after a lost connection about 0.5 s
//!   plus the handshake.
//! * On a connection that stays open but sends nothing, ur_rtde's reader gives up after
//!   2.5 s and marks the connection lost.
//! * ur_rtde writes diagnostics (e.g. "Robot closed the connection!") to stderr.

use std::ffi::{CString, c_char, c_int, c_void};
use std::ptr::NonNull;

use super::{to_robot_mode, to_safety_state};
use crate::hardware::robot::{RobotError, RobotMode, SafetyState};

/// The RTDE port ur_rtde always dials.
pub const UR_RTDE_PORT: u16 = 30004;

/// The output variables [`UrRtdeReceive`]'s getters read; a recipe passed to
/// [`UrRtdeReceive::connect`] must contain those a caller uses.
pub const RECEIVE_VARIABLES: &[&str] = &[
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "robot_mode",
    "safety_mode",
    "runtime_state",
];

const ERR_LEN: usize = 1024;

mod status {
    pub const OK: i32 = 0;
    pub const DISCONNECTED: i32 = 1;
    pub const REJECTED: i32 = 2;
    pub const INVALID: i32 = 3;
    pub const PROTOCOL: i32 = 4;
}

unsafe extern "C" {
    fn armcal_urrtde_recv_new(
        host: *const c_char,
        frequency: f64,
        vars: *const *const c_char,
        n_vars: usize,
        out: *mut *mut c_void,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_free(h: *mut c_void, err: *mut c_char, err_len: usize) -> c_int;
    fn armcal_urrtde_recv_is_connected(h: *mut c_void) -> c_int;
    fn armcal_urrtde_recv_reconnect(h: *mut c_void, err: *mut c_char, err_len: usize) -> c_int;
    fn armcal_urrtde_recv_disconnect(h: *mut c_void, err: *mut c_char, err_len: usize) -> c_int;
    fn armcal_urrtde_recv_timestamp(
        h: *mut c_void,
        out: *mut f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_actual_q(
        h: *mut c_void,
        out6: *mut f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_actual_qd(
        h: *mut c_void,
        out6: *mut f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_actual_tcp_pose(
        h: *mut c_void,
        out6: *mut f64,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_robot_mode(
        h: *mut c_void,
        out: *mut i32,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_safety_mode(
        h: *mut c_void,
        out: *mut i32,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn armcal_urrtde_recv_runtime_state(
        h: *mut c_void,
        out: *mut u32,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
}

/// Caller-owned message buffer for one shim call.
struct ErrBuf([c_char; ERR_LEN]);

impl ErrBuf {
    fn new() -> Self {
        ErrBuf([0; ERR_LEN])
    }
    fn ptr(&mut self) -> *mut c_char {
        self.0.as_mut_ptr()
    }
    fn text(&self) -> String {
        // The shim always NUL-terminates within ERR_LEN; the buffer starts zeroed.
        let bytes: Vec<u8> = self
            .0
            .iter()
            .take_while(|&&c| c != 0)
            .map(|&c| c as u8)
            .collect();
        let s = String::from_utf8_lossy(&bytes).into_owned();
        if s.is_empty() {
            "ur_rtde: no message".into()
        } else {
            s
        }
    }
}

/// Map a shim status and message to a typed error (`Ok` for status OK).
fn check(code: c_int, err: &ErrBuf) -> Result<(), RobotError> {
    match code {
        status::OK => Ok(()),
        status::DISCONNECTED => Err(RobotError::Disconnected { what: err.text() }),
        status::REJECTED => Err(RobotError::Rejected { reason: err.text() }),
        status::INVALID => Err(RobotError::InvalidRequest { what: err.text() }),
        status::PROTOCOL => Err(RobotError::Protocol { what: err.text() }),
        other => Err(RobotError::Protocol {
            what: format!("{} (shim status {other})", err.text()),
        }),
    }
}

/// A connected ur_rtde `RTDEReceiveInterface`. Dropping it disconnects (about 1 s,
/// see the module docs).
///
/// `Send` (ur_rtde's interface runs its own reader thread and may be used from any one
/// thread) but not `Sync`: [`reconnect`](Self::reconnect) replaces the interface the
/// getters read.
pub struct UrRtdeReceive {
    handle: NonNull<c_void>,
    host: String,
}

// SAFETY: the handle is owned exclusively by this value; ur_rtde's interface has no
// thread affinity (its reader thread is internal and synchronised by ur_rtde's mutex).
unsafe impl Send for UrRtdeReceive {}

impl UrRtdeReceive {
    /// Connect to `host` on port [`UR_RTDE_PORT`], set up an output recipe of
    /// `variables` (empty: ur_rtde's default recipe of about 50 variables) at
    /// `frequency_hz` (None: the controller's maximum, 500 Hz on e-Series, 125 Hz on
    /// CB3), start the stream and wait for the first data package.
    ///
    /// Errors: [`RobotError::Disconnected`] when the controller cannot be reached or sends
    /// no data, [`RobotError::Rejected`] when it refuses a variable,
    /// [`RobotError::InvalidRequest`] for a bad argument.
    pub fn connect(
        host: &str,
        frequency_hz: Option<f64>,
        variables: &[&str],
    ) -> Result<Self, RobotError> {
        let frequency = match frequency_hz {
            None => -1.0,
            Some(f) if f.is_finite() && f > 0.0 => f,
            Some(f) => {
                return Err(RobotError::InvalidRequest {
                    what: format!("RTDE frequency {f} Hz must be finite and > 0"),
                });
            }
        };
        let c_host = CString::new(host).map_err(|_| RobotError::InvalidRequest {
            what: format!("host {host:?} contains a NUL byte"),
        })?;
        let mut c_vars = Vec::with_capacity(variables.len());
        for v in variables {
            // ur_rtde joins names with ',' into one recipe string.
            if v.is_empty() || v.contains(',') {
                return Err(RobotError::InvalidRequest {
                    what: format!("RTDE variable name {v:?} is empty or contains ','"),
                });
            }
            c_vars.push(CString::new(*v).map_err(|_| RobotError::InvalidRequest {
                what: format!("RTDE variable name {v:?} contains a NUL byte"),
            })?);
        }
        let ptrs: Vec<*const c_char> = c_vars.iter().map(|c| c.as_ptr()).collect();
        let mut out: *mut c_void = std::ptr::null_mut();
        let mut err = ErrBuf::new();
        // SAFETY: all pointers are valid for the call; the shim copies the strings.
        let code = unsafe {
            armcal_urrtde_recv_new(
                c_host.as_ptr(),
                frequency,
                ptrs.as_ptr(),
                ptrs.len(),
                &mut out,
                err.ptr(),
                ERR_LEN,
            )
        };
        check(code, &err)?;
        let handle = NonNull::new(out).ok_or_else(|| RobotError::Protocol {
            what: "ur_rtde shim returned OK without a handle".into(),
        })?;
        Ok(UrRtdeReceive {
            handle,
            host: host.to_string(),
        })
    }

    /// Host this receiver dials.
    pub fn host(&self) -> &str {
        &self.host
    }

    /// Whether the RTDE connection is up (false once ur_rtde saw it close or time out).
    pub fn is_connected(&self) -> bool {
        // SAFETY: the handle is live for as long as self.
        unsafe { armcal_urrtde_recv_is_connected(self.handle.as_ptr()) == 1 }
    }

    /// Drop the current connection, if any, and connect again with the same host,
    /// frequency and variables (a new ur_rtde interface; see the module docs).
    pub fn reconnect(&mut self) -> Result<(), RobotError> {
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live; &mut self excludes concurrent getters.
        let code =
            unsafe { armcal_urrtde_recv_reconnect(self.handle.as_ptr(), err.ptr(), ERR_LEN) };
        check(code, &err)
    }

    /// Pause the stream and close the connection (about 0.5 s); getters then fail with
    /// [`RobotError::Disconnected`] until [`reconnect`](Self::reconnect).
    pub fn disconnect(&mut self) -> Result<(), RobotError> {
        let mut err = ErrBuf::new();
        // SAFETY: as in reconnect.
        let code =
            unsafe { armcal_urrtde_recv_disconnect(self.handle.as_ptr(), err.ptr(), ERR_LEN) };
        check(code, &err)
    }

    fn read6(
        &self,
        f: unsafe extern "C" fn(*mut c_void, *mut f64, *mut c_char, usize) -> c_int,
    ) -> Result<[f64; 6], RobotError> {
        let mut out = [0.0; 6];
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live and `out` holds the 6 values the shim writes.
        let code = unsafe { f(self.handle.as_ptr(), out.as_mut_ptr(), err.ptr(), ERR_LEN) };
        check(code, &err).map(|()| out)
    }

    /// Controller timestamp of the latest data package, s since controller start.
    pub fn timestamp(&self) -> Result<f64, RobotError> {
        let mut out = 0.0;
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live and `out` is a valid f64.
        let code = unsafe {
            armcal_urrtde_recv_timestamp(self.handle.as_ptr(), &mut out, err.ptr(), ERR_LEN)
        };
        check(code, &err).map(|()| out)
    }

    /// Actual joint positions, rad.
    pub fn actual_q(&self) -> Result<[f64; 6], RobotError> {
        self.read6(armcal_urrtde_recv_actual_q)
    }

    /// Actual joint velocities, rad/s.
    pub fn actual_qd(&self) -> Result<[f64; 6], RobotError> {
        self.read6(armcal_urrtde_recv_actual_qd)
    }

    /// Actual TCP pose `[x, y, z, rx, ry, rz]`: position in metres, rotation vector
    /// (axis · angle) in rad, in the base frame.
    pub fn actual_tcp_pose(&self) -> Result<[f64; 6], RobotError> {
        self.read6(armcal_urrtde_recv_actual_tcp_pose)
    }

    /// RTDE `robot_mode` (see [`super::robot_mode`]).
    pub fn robot_mode(&self) -> Result<i32, RobotError> {
        let mut out = 0;
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live and `out` is a valid i32.
        let code = unsafe {
            armcal_urrtde_recv_robot_mode(self.handle.as_ptr(), &mut out, err.ptr(), ERR_LEN)
        };
        check(code, &err).map(|()| out)
    }

    /// RTDE `safety_mode` (see [`super::safety_mode`]).
    pub fn safety_mode(&self) -> Result<i32, RobotError> {
        let mut out = 0;
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live and `out` is a valid i32.
        let code = unsafe {
            armcal_urrtde_recv_safety_mode(self.handle.as_ptr(), &mut out, err.ptr(), ERR_LEN)
        };
        check(code, &err).map(|()| out)
    }

    /// RTDE `runtime_state` (see [`super::runtime_state`]).
    pub fn runtime_state(&self) -> Result<u32, RobotError> {
        let mut out = 0;
        let mut err = ErrBuf::new();
        // SAFETY: the handle is live and `out` is a valid u32.
        let code = unsafe {
            armcal_urrtde_recv_runtime_state(self.handle.as_ptr(), &mut out, err.ptr(), ERR_LEN)
        };
        check(code, &err).map(|()| out)
    }

    /// Generic mode from `robot_mode` and `runtime_state` (as the native driver maps them).
    pub fn mode(&self) -> Result<RobotMode, RobotError> {
        Ok(to_robot_mode(self.robot_mode()?, self.runtime_state()?))
    }

    /// Generic safety state from `safety_mode`.
    pub fn safety(&self) -> Result<SafetyState, RobotError> {
        Ok(to_safety_state(self.safety_mode()?))
    }
}

impl Drop for UrRtdeReceive {
    fn drop(&mut self) {
        // A failed disconnect has nowhere to go from Drop; the shim has released the
        // interface either way (or leaked it, when destroying it could abort).
        // SAFETY: the handle is live and freed exactly once, here.
        unsafe { armcal_urrtde_recv_free(self.handle.as_ptr(), std::ptr::null_mut(), 0) };
    }
}
