// C ABI around ur_rtde's RTDEReceiveInterface (SDU Robotics' ur_rtde C++ library),
// for armcal's optional `ur-rtde` feature (Rust side: src/hardware/ur/ffi.rs).
//
// Contract: no C++ exception leaves this file. Every function returns a status code
// (ARMCAL_URRTDE_*) and, on failure, writes a NUL-terminated message into the caller's
// buffer `err` of `err_len` bytes (truncated to fit; untouched on success).
//
// Choices forced by ur_rtde 1.6 (see the Rust module docs for the full story):
// * Getters return the last received values even after the connection is gone, so
//   every getter here checks isConnected() first and fails with DISCONNECTED.
// * ~RTDEReceiveInterface() calls disconnect(), which can throw (it sends a pause and
//   reads the reply); a throw in a destructor terminates the process. Connected
//   interfaces are therefore disconnected explicitly inside try/catch before delete,
//   and an interface whose disconnect threw is leaked (its receive thread has already
//   been stopped by then) instead of being destroyed.
// * reconnect() replaces the interface with a new one built with the caller's
//   frequency and variables: ur_rtde's own reconnect() resets the frequency to the
//   controller default and waits without a bound for the first data package.

#include <ur_rtde/rtde_receive_interface.h>

#include <boost/system/system_error.hpp>

#include <cstdint>
#include <cstring>
#include <exception>
#include <memory>
#include <new>
#include <stdexcept>
#include <string>
#include <vector>

namespace
{
enum Status : int
{
  OK = 0,
  DISCONNECTED = 1,  // connection refused, lost, or never delivered data
  REJECTED = 2,      // the controller refused the output recipe
  INVALID = 3,       // bad argument, or a variable that is not in the recipe
  PROTOCOL = 4,      // data of an unexpected shape or type
  INTERNAL = 5,      // anything else (allocation failure, unknown exception)
};

struct Receiver
{
  std::string host;
  double frequency;
  std::vector<std::string> variables;
  ur_rtde::RTDEReceiveInterface* iface;  // null after a failed reconnect
};

void set_err(char* err, std::size_t err_len, const std::string& msg)
{
  if (err == nullptr || err_len == 0)
    return;
  std::size_t n = msg.size() < err_len - 1 ? msg.size() : err_len - 1;
  std::memcpy(err, msg.data(), n);
  err[n] = '\0';
}

bool starts_with(const std::string& s, const char* prefix)
{
  return s.compare(0, std::strlen(prefix), prefix) == 0;
}

// Classify an exception thrown by ur_rtde. ur_rtde throws std::runtime_error for
// nearly everything, so the class comes from its (stable, 1.x) message texts.
int classify(char* err, std::size_t err_len, const char* context)
{
  try
  {
    throw;
  }
  catch (const boost::system::system_error& e)
  {
    set_err(err, err_len, std::string(context) + ": socket error: " + e.what());
    return DISCONNECTED;
  }
  catch (const std::bad_alloc&)
  {
    set_err(err, err_len, std::string(context) + ": out of memory");
    return INTERNAL;
  }
  catch (const std::runtime_error& e)
  {
    std::string what = e.what();
    set_err(err, err_len, std::string(context) + ": " + what);
    if (starts_with(what, "Error: Could not connect"))
      return DISCONNECTED;
    if (what.find("not found by the controller") != std::string::npos)
      return REJECTED;
    if (starts_with(what, "unable to get state data"))
      return INVALID;
    return PROTOCOL;
  }
  catch (const std::exception& e)
  {
    set_err(err, err_len, std::string(context) + ": " + e.what());
    return PROTOCOL;
  }
  catch (...)
  {
    set_err(err, err_len, std::string(context) + ": unknown C++ exception");
    return INTERNAL;
  }
}

// Build an interface; on success *out is set and OK returned.
int build(Receiver* r, char* err, std::size_t err_len)
{
  try
  {
    std::unique_ptr<ur_rtde::RTDEReceiveInterface> iface(
        new ur_rtde::RTDEReceiveInterface(r->host, r->frequency, r->variables));
    // The constructor returns without data only when the stream timed out or closed.
    if (!iface->isConnected())
    {
      set_err(err, err_len,
              "ur_rtde: connected to " + r->host +
                  ":30004 but no data package arrived (ur_rtde gives up after 2.5 s); "
                  "check that the controller accepted the output recipe and streams");
      return DISCONNECTED;
    }
    r->iface = iface.release();
    return OK;
  }
  catch (...)
  {
    return classify(err, err_len, ("ur_rtde: connect to " + r->host + ":30004").c_str());
  }
}

// Disconnect (if connected) and delete; leak on a throwing disconnect (see the top).
int destroy(ur_rtde::RTDEReceiveInterface* iface, char* err, std::size_t err_len)
{
  if (iface == nullptr)
    return OK;
  int status = OK;
  bool leak = false;
  try
  {
    if (iface->isConnected())
      iface->disconnect();
  }
  catch (...)
  {
    status = classify(err, err_len, "ur_rtde: disconnect");
    leak = iface->isConnected();
  }
  if (!leak)
  {
    try
    {
      delete iface;
    }
    catch (...)
    {
      // Not reached: the destructor is noexcept and only disconnects a connected
      // interface, which it is not here.
    }
  }
  return status;
}

int not_connected(char* err, std::size_t err_len)
{
  set_err(err, err_len, "ur_rtde: not connected (connection lost or closed); reconnect first");
  return DISCONNECTED;
}

template <typename F>
int with_connected(void* handle, char* err, std::size_t err_len, const char* what, F f)
{
  if (handle == nullptr)
  {
    set_err(err, err_len, "ur_rtde: null handle");
    return INVALID;
  }
  Receiver* r = static_cast<Receiver*>(handle);
  try
  {
    if (r->iface == nullptr || !r->iface->isConnected())
      return not_connected(err, err_len);
    return f(*r->iface);
  }
  catch (...)
  {
    return classify(err, err_len, what);
  }
}

int copy6(const std::vector<double>& v, double* out, char* err, std::size_t err_len, const char* what)
{
  if (v.size() != 6)
  {
    set_err(err, err_len,
            std::string("ur_rtde: ") + what + " has " + std::to_string(v.size()) + " values, expected 6");
    return PROTOCOL;
  }
  for (std::size_t i = 0; i < 6; ++i)
    out[i] = v[i];
  return OK;
}
}  // namespace

extern "C" {

// Connect to `host` (RTDE port 30004, fixed by ur_rtde) with output `frequency` in Hz
// (-1: the controller default, 500 on e-Series, 125 on CB3) and `n_vars` output
// variable names (0: ur_rtde's default recipe). On success *out owns a handle that
// armcal_urrtde_recv_free releases.
int armcal_urrtde_recv_new(const char* host, double frequency, const char* const* vars, std::size_t n_vars,
                           void** out, char* err, std::size_t err_len)
{
  if (host == nullptr || out == nullptr || (n_vars > 0 && vars == nullptr))
  {
    set_err(err, err_len, "ur_rtde: null argument");
    return INVALID;
  }
  *out = nullptr;
  Receiver* r = nullptr;
  try
  {
    r = new Receiver{host, frequency, {}, nullptr};
    for (std::size_t i = 0; i < n_vars; ++i)
    {
      if (vars[i] == nullptr)
      {
        delete r;
        set_err(err, err_len, "ur_rtde: null variable name");
        return INVALID;
      }
      r->variables.emplace_back(vars[i]);
    }
  }
  catch (...)
  {
    delete r;
    return classify(err, err_len, "ur_rtde: argument copy");
  }
  int status = build(r, err, err_len);
  if (status != OK)
  {
    delete r;
    return status;
  }
  *out = r;
  return OK;
}

// Disconnect and release. Returns the disconnect's status (the handle is gone either way).
int armcal_urrtde_recv_free(void* handle, char* err, std::size_t err_len)
{
  if (handle == nullptr)
    return OK;
  Receiver* r = static_cast<Receiver*>(handle);
  int status = destroy(r->iface, err, err_len);
  delete r;
  return status;
}

// 1 if the RTDE connection is up, 0 if not (never fails).
int armcal_urrtde_recv_is_connected(void* handle)
{
  if (handle == nullptr)
    return 0;
  Receiver* r = static_cast<Receiver*>(handle);
  try
  {
    return (r->iface != nullptr && r->iface->isConnected()) ? 1 : 0;
  }
  catch (...)
  {
    return 0;
  }
}

// Drop the current connection (if any) and connect again with the same settings.
int armcal_urrtde_recv_reconnect(void* handle, char* err, std::size_t err_len)
{
  if (handle == nullptr)
  {
    set_err(err, err_len, "ur_rtde: null handle");
    return INVALID;
  }
  Receiver* r = static_cast<Receiver*>(handle);
  // A failed disconnect of the old interface does not prevent a new connection.
  destroy(r->iface, nullptr, 0);
  r->iface = nullptr;
  return build(r, err, err_len);
}

// Close the connection; getters then fail with DISCONNECTED until reconnect.
int armcal_urrtde_recv_disconnect(void* handle, char* err, std::size_t err_len)
{
  if (handle == nullptr)
  {
    set_err(err, err_len, "ur_rtde: null handle");
    return INVALID;
  }
  Receiver* r = static_cast<Receiver*>(handle);
  try
  {
    if (r->iface != nullptr && r->iface->isConnected())
      r->iface->disconnect();
    return OK;
  }
  catch (...)
  {
    return classify(err, err_len, "ur_rtde: disconnect");
  }
}

// Controller timestamp, s.
int armcal_urrtde_recv_timestamp(void* handle, double* out, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getTimestamp", [&](ur_rtde::RTDEReceiveInterface& i) {
    *out = i.getTimestamp();
    return static_cast<int>(OK);
  });
}

// Actual joint positions, rad (6 values).
int armcal_urrtde_recv_actual_q(void* handle, double* out6, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getActualQ", [&](ur_rtde::RTDEReceiveInterface& i) {
    return copy6(i.getActualQ(), out6, err, err_len, "actual_q");
  });
}

// Actual joint velocities, rad/s (6 values).
int armcal_urrtde_recv_actual_qd(void* handle, double* out6, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getActualQd", [&](ur_rtde::RTDEReceiveInterface& i) {
    return copy6(i.getActualQd(), out6, err, err_len, "actual_qd");
  });
}

// Actual TCP pose [x, y, z (m), rx, ry, rz (rotation vector, rad)].
int armcal_urrtde_recv_actual_tcp_pose(void* handle, double* out6, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getActualTCPPose", [&](ur_rtde::RTDEReceiveInterface& i) {
    return copy6(i.getActualTCPPose(), out6, err, err_len, "actual_TCP_pose");
  });
}

// RTDE robot_mode.
int armcal_urrtde_recv_robot_mode(void* handle, std::int32_t* out, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getRobotMode", [&](ur_rtde::RTDEReceiveInterface& i) {
    *out = i.getRobotMode();
    return static_cast<int>(OK);
  });
}

// RTDE safety_mode.
int armcal_urrtde_recv_safety_mode(void* handle, std::int32_t* out, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getSafetyMode", [&](ur_rtde::RTDEReceiveInterface& i) {
    *out = i.getSafetyMode();
    return static_cast<int>(OK);
  });
}

// RTDE runtime_state.
int armcal_urrtde_recv_runtime_state(void* handle, std::uint32_t* out, char* err, std::size_t err_len)
{
  return with_connected(handle, err, err_len, "ur_rtde: getRuntimeState", [&](ur_rtde::RTDEReceiveInterface& i) {
    *out = i.getRuntimeState();
    return static_cast<int>(OK);
  });
}

}  // extern "C"
