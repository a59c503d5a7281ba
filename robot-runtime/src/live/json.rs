//! The JSON lines of `listen` and `request-fix`: one object per message, codes by name.

use plumb_messages::*;
use serde_json::{Value, json};

fn name<T: TryFrom<u32, Error = UnknownCode> + std::fmt::Display>(code: u32) -> Value {
    match T::try_from(code) {
        Ok(v) => Value::String(v.to_string()),
        Err(_) => Value::String(format!("UNKNOWN({code})")),
    }
}

fn flag_names(flags: u32) -> Vec<&'static str> {
    [
        (POSE_FLAG_VALID, "valid"),
        (POSE_FLAG_COVARIANCE, "covariance"),
        (POSE_FLAG_JUMP, "jump"),
        (POSE_FLAG_PRIOR_USED, "prior_used"),
        (POSE_FLAG_DEADLINE_MISSED, "deadline_missed"),
        (POSE_FLAG_ESCALATING, "escalating"),
    ]
    .iter()
    .filter(|(bit, _)| flags & bit != 0)
    .map(|(_, n)| *n)
    .collect()
}

/// A pose line; `received_ns` is the consumer's CLOCK_MONOTONIC receive time.
pub fn pose(p: &PoseMsg, received_ns: u64) -> Value {
    let valid = p.flags & POSE_FLAG_VALID != 0;
    json!({
        "type": "pose",
        "seq": p.seq,
        "frame_seq": p.frame_seq,
        "stamp_ns": p.stamp_ns,
        "method": name::<Method>(p.method),
        "status": name::<PoseStatus>(p.status),
        "reason": name::<Reason>(p.reason),
        "flags": flag_names(p.flags),
        "valid": valid,
        "jump": p.flags & POSE_FLAG_JUMP != 0,
        "position": if valid { json!(p.position) } else { Value::Null },
        "orientation_xyzw": if valid { json!(p.orientation_xyzw) } else { Value::Null },
        "covariance": if p.flags & POSE_FLAG_COVARIANCE != 0 { json!(p.covariance.to_vec()) } else { Value::Null },
        "inliers": p.inliers,
        "confidence": p.confidence,
        "latency_ms": p.latency_ms,
        "compute_ms": p.compute_ms,
        "consumer_latency_ms": received_ns.saturating_sub(p.capture_mono_ns) as f64 / 1e6,
        "capture_mono_ns": p.capture_mono_ns,
        "received_mono_ns": p.received_mono_ns,
        "published_mono_ns": p.published_mono_ns,
        "map_id": format!("{:016x}", p.map_id),
        "reset_counter": p.reset_counter,
    })
}

pub fn status(s: &StatusMsg) -> Value {
    let c = &s.counters;
    json!({
        "type": "status",
        "state": name::<ServiceState>(s.state),
        "last_reason": name::<Reason>(s.last_reason),
        "seq": s.seq,
        "pid": s.pid,
        "map_id": format!("{:016x}", s.map_id),
        "config_hash": format!("{:016x}", s.config_hash),
        "counters": {
            "frames_in": c.frames_in, "upstream_gaps": c.upstream_gaps, "overwritten": c.overwritten, "invalid": c.invalid,
            "poses_out": c.poses_out, "lost": c.lost, "deadline_misses": c.deadline_misses, "fixes_ok": c.fixes_ok,
            "fixes_failed": c.fixes_failed, "escalations": c.escalations, "reset_counter": c.reset_counter,
        },
        "latency_p50_ms": s.latency_p50_ms,
        "latency_p99_ms": s.latency_p99_ms,
        "latency_max_ms": s.latency_max_ms,
        "last_frame_age_ms": s.last_frame_age_ms,
        "budget_ms": s.budget_ms,
    })
}

pub fn fix_response(r: &FixResponse) -> Value {
    let result = r.kind == FixResponseKind::Result as u32;
    let ok = result && r.code == FixCode::Succeeded as u32;
    json!({
        "type": "fix",
        "kind": name::<FixResponseKind>(r.kind),
        "request_id": r.request_id,
        "code": if result { name::<FixCode>(r.code) } else { Value::Null },
        "frames_done": r.frames_done,
        "frames_wanted": r.frames_wanted,
        "frames_localised": r.frames_localised,
        "map_id": format!("{:016x}", r.map_id),
        "stamp_ns": r.stamp_ns,
        "position": if ok { json!(r.position) } else { Value::Null },
        "orientation_xyzw": if ok { json!(r.orientation_xyzw) } else { Value::Null },
        "covariance": if ok { json!(r.covariance.to_vec()) } else { Value::Null },
        "spread_rot_deg": r.spread_rot_deg,
        "spread_trans_m": r.spread_trans_m,
        "inliers_min": r.inliers_min,
        "inliers_total": r.inliers_total,
        "elapsed_ms": r.elapsed_ms,
    })
}
