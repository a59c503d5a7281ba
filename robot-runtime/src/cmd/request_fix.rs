//! `plumb-run request-fix`: asks a running `serve` for a precision fix and prints the response
//! stream (ACCEPTED, PROGRESS per frame, one RESULT). The client owns the deadline: it returns
//! at it even when plumb is gone. Exit 0 on a fix, 1 on none (the result code says why, or
//! TIMEOUT), 2 on bad input or when no plumb serves the prefix.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use plumb_messages::services::{self, monotonic_ns};
use plumb_messages::{FixCode, FixRequest, FixResponseKind, MAX_FIX_DEADLINE_MS, MAX_FIX_FRAMES, PriorMode, VERSION};

use crate::config::RuntimeConfig;
use crate::live::json;
use crate::live::options::prefix_of;
use crate::live::worker::check_request;

/// How long past its deadline the client waits for the server's own TIMEOUT result.
const GRACE_MS: u64 = 300;

/// Arguments of `plumb-run request-fix`.
#[derive(clap::Args)]
pub struct Args {
    /// Frames to localise and fuse (1..=8).
    #[arg(long, default_value_t = 3)]
    pub frames: u32,
    /// Give up after this many milliseconds (the server answers TIMEOUT at it).
    #[arg(long, default_value_t = 1500)]
    pub deadline_ms: u32,
    /// Use only frames captured at or after this camera stamp (ns), e.g. when the robot stopped.
    #[arg(long, default_value_t = 0)]
    pub after_stamp_ns: u64,
    /// Prior: `last` (the last pose plumb published), `none`, or a pose `x,y,z,qx,qy,qz,qw`.
    #[arg(long, default_value = "last")]
    pub prior: String,
    /// Refuse a fix farther than this from the prior (metres, degrees; 0: no limit).
    #[arg(long, default_value_t = 0.0)]
    pub search_radius_m: f64,
    #[arg(long, default_value_t = 0.0)]
    pub search_angle_deg: f64,
    /// Agreement between the frames (0: the service's `[serve.fix]` defaults).
    #[arg(long, default_value_t = 0.0)]
    pub max_rot_deg: f64,
    #[arg(long, default_value_t = 0.0)]
    pub max_trans_m: f64,
    /// One JSON object per response line.
    #[arg(long)]
    pub json: bool,
    /// iceoryx2 prefix (default: `[serve] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Runtime settings (service names).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn request(args: &Args) -> anyhow::Result<FixRequest> {
    let mut r = FixRequest {
        version: VERSION,
        frames: args.frames,
        request_id: monotonic_ns(),
        earliest_stamp_ns: args.after_stamp_ns,
        deadline_ms: args.deadline_ms,
        search_radius_m: args.search_radius_m,
        search_angle_deg: args.search_angle_deg,
        max_rot_deg: args.max_rot_deg,
        max_trans_m: args.max_trans_m,
        ..FixRequest::default()
    };
    r.prior_mode = match args.prior.as_str() {
        "last" => PriorMode::LastPublished as u32,
        "none" => PriorMode::None as u32,
        pose => {
            let v: Vec<f64> = pose
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| anyhow::anyhow!("--prior {pose}: want last, none or x,y,z,qx,qy,qz,qw"))?;
            anyhow::ensure!(v.len() == 7, "--prior {pose}: want 7 numbers x,y,z,qx,qy,qz,qw, got {}", v.len());
            r.prior_position = [v[0], v[1], v[2]];
            r.prior_orientation_xyzw = [v[3], v[4], v[5], v[6]];
            PriorMode::Given as u32
        }
    };
    check_request(&r).map_err(|e| anyhow::anyhow!("{e} (--frames 1..={MAX_FIX_FRAMES}, --deadline-ms 1..={MAX_FIX_DEADLINE_MS})"))?;
    Ok(r)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let prefix = prefix_of(args.prefix.as_deref(), &cfg.serve)?;
    let req = request(&args)?;
    let name = &cfg.serve.services.fix;
    let node = services::node(&prefix, "plumb-request-fix")?;
    let client = services::fix(&node, name)?.client_builder().create().map_err(|e| anyhow::anyhow!("fix client of `{name}`: {e:?}"))?;
    let sent_at = monotonic_ns();
    let pending = client.send_copy(req).map_err(|e| anyhow::anyhow!("sending the fix request: {e:?}"))?;
    if pending.number_of_server_connections() == 0 {
        anyhow::bail!("no plumb serves `{name}` under prefix `{prefix}` (is `plumb-run serve` running?)");
    }
    let give_up = sent_at + (req.deadline_ms as u64 + GRACE_MS) * 1_000_000;
    loop {
        while let Some(r) = pending.receive().map_err(|e| anyhow::anyhow!("receiving: {e:?}"))? {
            let r = *r.payload();
            if r.request_id != req.request_id {
                continue;
            }
            print(&args, &r)?;
            if r.kind == FixResponseKind::Result as u32 {
                return Ok(if r.code == FixCode::Succeeded as u32 { ExitCode::SUCCESS } else { ExitCode::from(1) });
            }
        }
        if !pending.is_connected() {
            say(&args, "no_result", "plumb ended the request without a result (stopped or restarted)")?;
            return Ok(ExitCode::from(1));
        }
        let now = monotonic_ns();
        if now >= give_up {
            say(&args, "timeout", &format!("no result within the deadline ({} ms)", req.deadline_ms))?;
            return Ok(ExitCode::from(1));
        }
        if node.wait(Duration::from_millis(2)).is_err() {
            say(&args, "canceled", "interrupted")?;
            return Ok(ExitCode::from(1));
        }
    }
}

fn print(args: &Args, r: &plumb_messages::FixResponse) -> anyhow::Result<()> {
    if args.json {
        return outln!("{}", json::fix_response(r));
    }
    let kind = FixResponseKind::try_from(r.kind).map_or("?".into(), |k| k.to_string());
    match FixResponseKind::try_from(r.kind) {
        Ok(FixResponseKind::Result) if r.code == FixCode::Succeeded as u32 => {
            let [x, y, z] = r.position;
            let [qx, qy, qz, qw] = r.orientation_xyzw;
            outln!("fix         {x:.4} {y:.4} {z:.4}  q {qx:.6} {qy:.6} {qz:.6} {qw:.6} (camera-to-world)")?;
            outln!(
                "spread      {:.3} deg, {:.2} cm over {} of {} frames; {:.0} ms",
                r.spread_rot_deg,
                r.spread_trans_m * 100.0,
                r.frames_localised,
                r.frames_done,
                r.elapsed_ms
            )?;
        }
        Ok(FixResponseKind::Result) => {
            let code = FixCode::try_from(r.code).map_or("?".into(), |c| c.to_string());
            outln!("no fix      {code} ({} of {} frames localised; {:.0} ms)", r.frames_localised, r.frames_done, r.elapsed_ms)?;
        }
        _ => outln!("{:11} {}/{} frames ({:.0} ms)", kind.to_lowercase(), r.frames_done, r.frames_wanted, r.elapsed_ms)?,
    }
    Ok(())
}

fn say(args: &Args, kind: &str, text: &str) -> anyhow::Result<()> {
    if args.json {
        outln!("{}", serde_json::json!({"type": "fix", "kind": kind, "code": if kind == "timeout" { "TIMEOUT" } else { "NO_RESULT" }, "message": text}))
    } else {
        outln!("no fix      {text}")
    }
}
