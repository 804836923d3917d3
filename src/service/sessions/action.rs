//! The actions a client can take on a capture session, as one enumeration: the API
//! parses the action from the path (an unknown name is refused, never mapped to one of
//! them) and [`super::super::Service::session_action`] dispatches it.

use serde::{Deserialize, Serialize};

/// What a client can tell a session to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionAction {
    /// Start a created session (takes the arm).
    Start,
    /// Pause a running session after its current capture.
    Pause,
    /// Resume a paused session.
    Resume,
    /// Abort; stored captures are kept.
    Abort,
}

impl SessionAction {
    /// Every action, in documentation order.
    pub const ALL: [SessionAction; 4] = [
        SessionAction::Start,
        SessionAction::Pause,
        SessionAction::Resume,
        SessionAction::Abort,
    ];

    /// The name in the path (`start`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            SessionAction::Start => "start",
            SessionAction::Pause => "pause",
            SessionAction::Resume => "resume",
            SessionAction::Abort => "abort",
        }
    }

    /// Inverse of [`SessionAction::as_str`] (exact).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.as_str() == name)
    }
}

impl std::fmt::Display for SessionAction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_parse_from_their_names_only() {
        for a in SessionAction::ALL {
            assert_eq!(SessionAction::parse(a.as_str()), Some(a));
            assert_eq!(serde_json::to_value(a).unwrap(), a.as_str());
        }
        for bad in ["", "Start", "stop", "abort ", "frobnicate"] {
            assert_eq!(SessionAction::parse(bad), None, "{bad:?}");
        }
    }
}
