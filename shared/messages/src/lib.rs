//! The messages of plumb's live service (`plumb-run serve`) on iceoryx2, version 1.
//!
//! Every payload is `#[repr(C)]` plain data with no implicit padding, its version field first
//! and an explicit iceoryx2 type name ending in `.v1`. iceoryx2 compares only the type name,
//! size and alignment of a service's payload, never its fields, so the sizes are asserted at
//! compile time below and a layout change must bump the type name. `include/plumb_messages.h`
//! is the same layout for C; a test compiles it and compares every field offset.
//!
//! Enumerations travel as `u32` codes, never as Rust enums: a peer may write any value, and a
//! Rust enum with an unknown discriminant in shared memory would be undefined behaviour. The
//! typed enums here convert with `TryFrom<u32>` (an unknown code is an error, not a default).
//!
//! Conventions: poses are camera-to-world in the bundle's map frame, metres; orientation is a
//! unit quaternion x y z w; covariance is 6x6 row-major in ROS order (x y z rotX rotY rotZ, map
//! frame). `stamp_ns` is the camera's capture stamp, echoed unchanged; `*_mono_ns` are
//! CLOCK_MONOTONIC nanoseconds (one clock for every process on the host).

// The ZeroCopySend derive expands to `unsafe impl ZeroCopySend`: its contract is that the type
// is self-contained plain data (no pointers, no references, no heap) with a stable layout. Every
// struct here is `#[repr(C)]` of integers, floats and arrays of them, nothing else.
#![allow(unsafe_code)]

use iceoryx2::prelude::ZeroCopySend;

mod codes;
pub mod services;

pub use codes::*;

/// The message set's version; the first field of every message.
pub const VERSION: u32 = 1;

/// The largest frame side the service accepts (pixels); larger headers are refused.
pub const MAX_FRAME_SIDE: u32 = 8192;

/// Header of one camera frame (`<prefix>/camera/frames`, payload `[u8]` of `stride * height`
/// bytes, rows top to bottom).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("plumb.FrameHeader.v1")]
pub struct FrameHeader {
    pub version: u32,
    /// [`PixelFormat`] code.
    pub format: u32,
    /// The camera this frame is from (the service is configured for one).
    pub camera_id: u32,
    /// [`FRAME_FLAG_INTRINSICS`]: `intrinsics` overrides the bundle's camera for this frame.
    pub flags: u32,
    /// +1 per frame at the source; a jump larger than one is an upstream gap.
    pub seq: u64,
    /// Capture stamp in the camera's clock (echoed in the pose).
    pub stamp_ns: u64,
    /// Capture time on CLOCK_MONOTONIC (latency is measured from it).
    pub mono_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes per row (>= width x bytes per pixel).
    pub stride: u32,
    /// Exposure time, microseconds (0: unknown).
    pub exposure_us: f32,
    /// fx fy cx cy of a pinhole camera at this frame's size, when the flag is set.
    pub intrinsics: [f64; 4],
}

/// `FrameHeader::flags`: the frame carries its own pinhole intrinsics.
pub const FRAME_FLAG_INTRINSICS: u32 = 1;

/// One pose per processed frame (`<prefix>/pose`), also when there is none (then `status` and
/// `reason` say why and [`POSE_FLAG_VALID`] is clear). A precision fix is published here too.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("plumb.Pose.v1")]
pub struct PoseMsg {
    pub version: u32,
    /// [`Method`] code.
    pub method: u32,
    /// [`PoseStatus`] code.
    pub status: u32,
    /// [`Reason`] code (0 when the pose is OK).
    pub reason: u32,
    /// `POSE_FLAG_*` bits.
    pub flags: u32,
    pub inliers: u32,
    /// +1 per pose message published by this plumb process.
    pub seq: u64,
    /// The frame's `seq` (0 for a fix, which fuses several frames).
    pub frame_seq: u64,
    /// The frame's capture stamp, unchanged.
    pub stamp_ns: u64,
    pub capture_mono_ns: u64,
    pub received_mono_ns: u64,
    pub published_mono_ns: u64,
    /// Identity of the bundle (its manifest hash): a swapped map is visible in every pose.
    pub map_id: u64,
    /// +1 whenever the pose may jump (a fix or re-localisation reset the loop, a new process).
    pub reset_counter: u64,
    pub position: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    /// Row-major 6x6, ROS order (x y z rotX rotY rotZ), map frame; valid with the flag.
    pub covariance: [f64; 36],
    /// In [0, 1], the method's own. HGVL: the probability that the pose is within 1.5° / 5 cm
    /// (calibrated on synthetic halls, `[hgvl.confidence]`); FIX: the least confident of its
    /// frames; SCR: the share of soft inliers among the sampled cells, or, for a pose from the
    /// guided path (`[hgvl.guided] refine_scr`), HGVL's figure computed on guided matches, which
    /// is not calibrated for them (tracked poses 10-15 cm off were seen at 0.99).
    pub confidence: f64,
    /// published_mono - capture_mono, milliseconds.
    pub latency_ms: f64,
    /// Time spent localising this frame, milliseconds.
    pub compute_ms: f64,
}

pub const POSE_FLAG_VALID: u32 = 1;
pub const POSE_FLAG_COVARIANCE: u32 = 1 << 1;
/// The pose may jump relative to the previous one (reset, fix, re-localisation).
pub const POSE_FLAG_JUMP: u32 = 1 << 2;
pub const POSE_FLAG_PRIOR_USED: u32 = 1 << 3;
/// The frame was older than the budget (when skipped) or its pose came later than the budget.
pub const POSE_FLAG_DEADLINE_MISSED: u32 = 1 << 4;
/// SCR is lost and the service is re-localising with HGVL by itself.
pub const POSE_FLAG_ESCALATING: u32 = 1 << 5;

impl Default for PoseMsg {
    fn default() -> Self {
        Self {
            version: VERSION,
            method: 0,
            status: PoseStatus::NotReady as u32,
            reason: Reason::None as u32,
            flags: 0,
            inliers: 0,
            seq: 0,
            frame_seq: 0,
            stamp_ns: 0,
            capture_mono_ns: 0,
            received_mono_ns: 0,
            published_mono_ns: 0,
            map_id: 0,
            reset_counter: 0,
            position: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            covariance: [0.0; 36],
            confidence: 0.0,
            latency_ms: 0.0,
            compute_ms: 0.0,
        }
    }
}

/// A precision-fix request (`<prefix>/fix`, request-response with a response stream).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("plumb.FixRequest.v1")]
pub struct FixRequest {
    pub version: u32,
    /// K frames to localise and fuse, 1..=[`MAX_FIX_FRAMES`].
    pub frames: u32,
    /// Chosen by the client, echoed in every response.
    pub request_id: u64,
    /// Only frames captured at or after this camera stamp (the robot has stopped); 0: any.
    pub earliest_stamp_ns: u64,
    /// The client gives up after this; the server answers TIMEOUT at it. 1..=60000.
    pub deadline_ms: u32,
    /// [`PriorMode`] code.
    pub prior_mode: u32,
    /// With `PriorMode::Given`.
    pub prior_position: [f64; 3],
    pub prior_orientation_xyzw: [f64; 4],
    /// A fused pose farther than this from the prior is refused (PRIOR_CONFLICT); 0: no limit.
    pub search_radius_m: f64,
    pub search_angle_deg: f64,
    /// Agreement limits between the K frames; 0: the service's defaults.
    pub max_rot_deg: f64,
    pub max_trans_m: f64,
}

/// Most frames one fix may ask for.
pub const MAX_FIX_FRAMES: u32 = 8;
/// Longest deadline a fix may ask for, milliseconds.
pub const MAX_FIX_DEADLINE_MS: u32 = 60_000;

impl Default for FixRequest {
    fn default() -> Self {
        Self {
            version: VERSION,
            frames: 3,
            request_id: 0,
            earliest_stamp_ns: 0,
            deadline_ms: 1500,
            prior_mode: PriorMode::LastPublished as u32,
            prior_position: [0.0; 3],
            prior_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            search_radius_m: 0.0,
            search_angle_deg: 0.0,
            max_rot_deg: 0.0,
            max_trans_m: 0.0,
        }
    }
}

/// One response of a fix: ACCEPTED, then PROGRESS per frame, then exactly one RESULT.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("plumb.FixResponse.v1")]
pub struct FixResponse {
    pub version: u32,
    /// [`FixResponseKind`] code.
    pub kind: u32,
    pub request_id: u64,
    /// [`FixCode`] of a RESULT (SUCCEEDED or the failure).
    pub code: u32,
    /// Frames localised so far (PROGRESS) or in all (RESULT).
    pub frames_done: u32,
    pub frames_wanted: u32,
    /// Frames that gave a pose.
    pub frames_localised: u32,
    pub map_id: u64,
    /// Capture stamp of the newest frame used.
    pub stamp_ns: u64,
    pub position: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    /// Row-major 6x6, ROS order, map frame (RESULT with SUCCEEDED).
    pub covariance: [f64; 36],
    /// Largest deviation of a kept frame's pose from the fused pose.
    pub spread_rot_deg: f64,
    pub spread_trans_m: f64,
    /// Fewest inliers of a kept frame, and all kept frames together.
    pub inliers_min: u32,
    pub inliers_total: u32,
    /// Since the request was accepted.
    pub elapsed_ms: f64,
}

impl Default for FixResponse {
    fn default() -> Self {
        Self {
            version: VERSION,
            kind: 0,
            request_id: 0,
            code: 0,
            frames_done: 0,
            frames_wanted: 0,
            frames_localised: 0,
            map_id: 0,
            stamp_ns: 0,
            position: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            covariance: [0.0; 36],
            spread_rot_deg: 0.0,
            spread_trans_m: 0.0,
            inliers_min: 0,
            inliers_total: 0,
            elapsed_ms: 0.0,
        }
    }
}

/// Health of the service (`<prefix>/status`, history 1 so a late joiner sees the state),
/// published at the status rate and on every state change.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("plumb.Status.v1")]
pub struct StatusMsg {
    pub version: u32,
    /// [`ServiceState`] code.
    pub state: u32,
    /// [`Reason`] code of the last pose without one.
    pub last_reason: u32,
    pub pid: u32,
    pub map_id: u64,
    /// xxh3 of the effective runtime config.
    pub config_hash: u64,
    pub seq: u64,
    pub mono_ns: u64,
    pub counters: Counters,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub latency_max_ms: f64,
    /// Age of the newest frame received, milliseconds (-1: none yet).
    pub last_frame_age_ms: f64,
    /// The frame budget, milliseconds.
    pub budget_ms: f64,
}

/// Everything the service counts since it started.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("plumb.Counters.v1")]
pub struct Counters {
    /// Frames that reached plumb's camera subscriber (answered or overwritten).
    pub frames_in: u64,
    /// Frames the source skipped (seq jumps that plumb's buffer did not cause).
    pub upstream_gaps: u64,
    /// Frames superseded by a newer one before plumb processed them: taken and dropped, or
    /// dropped by the full subscriber buffer (newest frame wins). `frames_in = answered +
    /// overwritten`.
    pub overwritten: u64,
    /// Frames refused as bad input (a pose with INVALID_INPUT was published).
    pub invalid: u64,
    pub poses_out: u64,
    /// Poses without a pose (LOST).
    pub lost: u64,
    /// Frames skipped because they were older than the budget, and poses published late.
    pub deadline_misses: u64,
    pub fixes_ok: u64,
    pub fixes_failed: u64,
    /// HGVL re-localisations started by the service itself (SCR lost).
    pub escalations: u64,
    pub reset_counter: u64,
}

// The layouts are a contract with other processes and languages: a change here is a new
// message version (new type name), and include/plumb_messages.h changes with it.
const _: () = assert!(size_of::<FrameHeader>() == 88 && align_of::<FrameHeader>() == 8);
const _: () = assert!(size_of::<PoseMsg>() == 456 && align_of::<PoseMsg>() == 8);
const _: () = assert!(size_of::<FixRequest>() == 120 && align_of::<FixRequest>() == 8);
const _: () = assert!(size_of::<FixResponse>() == 424 && align_of::<FixResponse>() == 8);
const _: () = assert!(size_of::<Counters>() == 88 && align_of::<Counters>() == 8);
const _: () = assert!(size_of::<StatusMsg>() == 176 && align_of::<StatusMsg>() == 8);

/// The type names, for error messages and the C header test.
pub const TYPE_NAMES: [(&str, usize); 6] = [
    ("plumb.FrameHeader.v1", size_of::<FrameHeader>()),
    ("plumb.Pose.v1", size_of::<PoseMsg>()),
    ("plumb.FixRequest.v1", size_of::<FixRequest>()),
    ("plumb.FixResponse.v1", size_of::<FixResponse>()),
    ("plumb.Counters.v1", size_of::<Counters>()),
    ("plumb.Status.v1", size_of::<StatusMsg>()),
];

#[cfg(test)]
mod tests {
    use iceoryx2::prelude::ZeroCopySend;

    use super::*;

    #[test]
    fn type_names_are_versioned_and_match_the_table() {
        // SAFETY: `type_name` is unsafe only because a wrong name breaks cross-process typing;
        // reading it is harmless.
        let names = unsafe {
            [FrameHeader::type_name(), PoseMsg::type_name(), FixRequest::type_name(), FixResponse::type_name(), Counters::type_name(), StatusMsg::type_name()]
        };
        for (name, (listed, _)) in names.iter().zip(TYPE_NAMES) {
            assert_eq!(*name, listed);
            assert!(name.starts_with("plumb.") && name.ends_with(".v1"), "{name}");
        }
    }

    #[test]
    fn defaults_carry_the_version() {
        assert_eq!(PoseMsg::default().version, VERSION);
        assert_eq!(FixRequest::default().version, VERSION);
        assert_eq!(FixResponse::default().version, VERSION);
        assert_eq!(PoseMsg::default().orientation_xyzw, [0.0, 0.0, 0.0, 1.0]);
    }
}
