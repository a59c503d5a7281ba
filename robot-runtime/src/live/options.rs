//! `[serve]` of configs/runtime.toml: the live service's settings.

use plumb_geometry::options::{OptionError, Validated, count, positive};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeOptions {
    /// iceoryx2 prefix of the shared-memory resources (`--prefix` overrides it).
    pub prefix: String,
    /// Load the bundle into private memory verifying every checksum and the contents (the
    /// default). `false` maps the file instead (faster start for a large map, structure checked
    /// only; the file must then never be modified in place while serving).
    pub verify_on_start: bool,
    /// The camera id frames must carry.
    pub camera_id: u64,
    /// A frame older than this when plumb takes it is not localised (SKIPPED_DEADLINE), and a
    /// pose published later than this after capture is flagged (DEGRADED), milliseconds.
    pub budget_ms: f64,
    /// No frame for this long: status DEGRADED with reason NO_FRAMES, milliseconds.
    pub frame_timeout_ms: f64,
    /// After this many frames in a row without an SCR pose the service re-localises with HGVL
    /// by itself (0: never).
    pub lost_frames_to_escalate: u64,
    /// Status messages per second (and one on every state change).
    pub status_rate_hz: f64,
    /// The status event service's deadline: a controller that hears nothing for this long
    /// knows plumb is stalled or dead, milliseconds (at least two status periods).
    pub status_deadline_ms: f64,
    /// A pose farther than this from the previous one is flagged as a jump (metres, degrees).
    pub jump_m: f64,
    pub jump_deg: f64,
    pub services: ServiceNames,
    pub fix: FixDefaults,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            prefix: plumb_messages::services::DEFAULT_PREFIX.into(),
            verify_on_start: true,
            camera_id: 0,
            budget_ms: 150.0,
            frame_timeout_ms: 500.0,
            lost_frames_to_escalate: 10,
            status_rate_hz: 10.0,
            status_deadline_ms: 500.0,
            jump_m: 0.5,
            jump_deg: 10.0,
            services: ServiceNames::default(),
            fix: FixDefaults::default(),
        }
    }
}

/// iceoryx2 service names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceNames {
    pub frames: String,
    pub pose: String,
    pub fix: String,
    pub status: String,
}

impl Default for ServiceNames {
    fn default() -> Self {
        let d = plumb_messages::services::ServiceNames::default();
        Self { frames: d.frames, pose: d.pose, fix: d.fix, status: d.status }
    }
}

impl From<&ServiceNames> for plumb_messages::services::ServiceNames {
    fn from(s: &ServiceNames) -> Self {
        Self { frames: s.frames.clone(), pose: s.pose.clone(), fix: s.fix.clone(), status: s.status.clone() }
    }
}

/// What a fix request leaves at 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FixDefaults {
    /// A frame agrees with the fused fix within this rotation (degrees) and translation (m).
    pub max_rot_deg: f64,
    pub max_trans_m: f64,
}

impl Default for FixDefaults {
    fn default() -> Self {
        Self { max_rot_deg: 1.0, max_trans_m: 0.03 }
    }
}

/// The iceoryx2 prefix a command uses: its `--prefix`, else `[serve] prefix`, checked.
pub fn prefix_of(arg: Option<&str>, opts: &ServeOptions) -> Result<String, OptionError> {
    let prefix = arg.unwrap_or(&opts.prefix).to_string();
    check_prefix("--prefix", &prefix)?;
    Ok(prefix)
}

/// An iceoryx2 prefix: a file-name prefix of shared-memory files.
pub fn check_prefix(key: &str, prefix: &str) -> Validated {
    let ok = (1..=32).contains(&prefix.len()) && prefix.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if ok { Ok(()) } else { Err(OptionError::new(key, format!("\"{prefix}\""), "must be 1..=32 characters of A-Z a-z 0-9 _ - .")) }
}

fn check_service(key: &str, name: &str) -> Validated {
    let ok = (1..=200).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_graphic());
    if ok { Ok(()) } else { Err(OptionError::new(key, format!("\"{name}\""), "must be 1..=200 printable characters, no spaces")) }
}

impl ServeOptions {
    pub fn validate(&self) -> Validated {
        check_prefix("prefix", &self.prefix)?;
        count("camera_id", self.camera_id as usize, 0, u32::MAX as usize)?;
        positive("budget_ms", self.budget_ms, 10_000.0)?;
        positive("frame_timeout_ms", self.frame_timeout_ms, 60_000.0)?;
        count("lost_frames_to_escalate", self.lost_frames_to_escalate as usize, 0, 100_000)?;
        positive("status_rate_hz", self.status_rate_hz, 100.0)?;
        positive("status_deadline_ms", self.status_deadline_ms, 60_000.0)?;
        let period_ms = 1e3 / self.status_rate_hz;
        if self.status_deadline_ms < 2.0 * period_ms {
            return Err(OptionError::new(
                "status_deadline_ms",
                self.status_deadline_ms,
                format!("must be at least two status periods ({:.0} ms)", 2.0 * period_ms),
            ));
        }
        positive("jump_m", self.jump_m, 1000.0)?;
        positive("jump_deg", self.jump_deg, 180.0)?;
        let s = &self.services;
        for (key, name) in [("services.frames", &s.frames), ("services.pose", &s.pose), ("services.fix", &s.fix), ("services.status", &s.status)] {
            check_service(key, name)?;
        }
        positive("fix.max_rot_deg", self.fix.max_rot_deg, 180.0)?;
        positive("fix.max_trans_m", self.fix.max_trans_m, 100.0)
    }
}
