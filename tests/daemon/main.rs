//! The daemon and the binary end to end: `armcal serve` killed with SIGKILL (`crash`),
//! its tokens (`secrets`), faults injected into running sessions (`faults`), sessions
//! on a cell that is not the simulator (`real_cell`), its log lines (`logs`), the
//! dashboard in headless Chromium (`dashboard`), and the `robot`, `fake-ur` and `sim`
//! commands (`cli_robot`, `cli_sim`).

#[path = "../common/mod.rs"]
mod common;

mod cli_robot;
mod cli_sim;
mod crash;
mod dashboard;
mod faults;
mod logs;
mod real_cell;
mod secrets;
