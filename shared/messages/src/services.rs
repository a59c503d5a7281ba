//! The services of the live path and the one way every process opens them, so the camera, plumb
//! and its clients always ask iceoryx2 for compatible settings (a service opened with other
//! limits than it was created with is refused).
//!
//! Every pub-sub and request-response service is paired with an event service of the same name:
//! only event listeners wake an iceoryx2 WaitSet, so publishers notify after sending.

use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{FixRequest, FixResponse, FrameHeader, PoseMsg, StatusMsg};

pub type Ipc = ipc::Service;
pub type FrameService = publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;
pub type PoseService = publish_subscribe::PortFactory<Ipc, PoseMsg, ()>;
pub type StatusService = publish_subscribe::PortFactory<Ipc, StatusMsg, ()>;
pub type FixService = request_response::PortFactory<Ipc, FixRequest, (), FixResponse, ()>;
pub type EventService = event::PortFactory<Ipc>;

/// Default iceoryx2 prefix of plumb's shared-memory resources (configs/runtime.toml `[serve]`).
pub const DEFAULT_PREFIX: &str = "plumb_";

/// Service names (configs/runtime.toml `[serve.services]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    pub frames: String,
    pub pose: String,
    pub fix: String,
    pub status: String,
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self { frames: "plumb/camera/frames".into(), pose: "plumb/pose".into(), fix: "plumb/fix".into(), status: "plumb/status".into() }
    }
}

/// Capacities every opener asks for (a part of the contract: a peer asking for more is refused).
pub mod limits {
    /// Frame subscribers: plumb's loop, its fix worker, and two more (recorders, tests).
    pub const FRAME_SUBSCRIBERS: usize = 4;
    /// Frames a subscriber can hold unread; the loop drains to the newest.
    pub const FRAME_BUFFER: usize = 4;
    pub const FRAME_PUBLISHERS: usize = 2;
    pub const POSE_SUBSCRIBERS: usize = 8;
    /// A slow pose reader loses its oldest poses beyond this (never blocks plumb).
    pub const POSE_BUFFER: usize = 64;
    pub const STATUS_SUBSCRIBERS: usize = 8;
    pub const FIX_CLIENTS: usize = 4;
    /// Responses one fix may stream: ACCEPTED + PROGRESS per frame + RESULT.
    pub const FIX_RESPONSES: usize = 2 + crate::MAX_FIX_FRAMES as usize;
    pub const NODES: usize = 16;
}

/// Why a service or port could not be opened: one line naming the service.
#[derive(Debug)]
pub struct OpenError {
    pub what: String,
    pub detail: String,
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.what, self.detail)
    }
}

impl std::error::Error for OpenError {}

fn err(what: impl Into<String>) -> impl FnOnce(&dyn std::fmt::Debug) -> OpenError {
    let what = what.into();
    move |e| OpenError { what, detail: format!("{e:?}") }
}

/// The iceoryx2 config of one plumb instance: defaults (never a config file found on disk by
/// chance) with `prefix` for its shared-memory resources, so instances and tests stay apart.
pub fn config(prefix: &str) -> Result<Config, OpenError> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| err(format!("iceoryx2 prefix `{prefix}`"))(&e))?;
    Ok(cfg)
}

/// A node of this process under `prefix`. Creating it also cleans up the resources of dead
/// nodes (a crashed plumb or camera) under that prefix.
pub fn node(prefix: &str, name: &str) -> Result<Node<Ipc>, OpenError> {
    let cfg = config(prefix)?;
    let node_name = NodeName::new(name).map_err(|e| err(format!("node name `{name}`"))(&e))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        // plumb handles SIGINT/SIGTERM itself (WaitSet, node.wait): iceoryx2 only records them.
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| err(format!("iceoryx2 node `{name}` (prefix `{prefix}`)"))(&e))?;
    node.try_cleanup_dead_nodes();
    Ok(node)
}

fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|e| err(format!("service name `{name}`"))(&e))
}

pub fn frames(node: &Node<Ipc>, name: &str) -> Result<FrameService, OpenError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(limits::FRAME_PUBLISHERS)
        .max_subscribers(limits::FRAME_SUBSCRIBERS)
        .subscriber_max_buffer_size(limits::FRAME_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_nodes(limits::NODES)
        .open_or_create()
        .map_err(|e| err(format!("service `{name}` (camera frames, plumb.FrameHeader.v1 + [u8])"))(&e))
}

pub fn pose(node: &Node<Ipc>, name: &str) -> Result<PoseService, OpenError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<PoseMsg>()
        .max_publishers(2)
        .max_subscribers(limits::POSE_SUBSCRIBERS)
        .subscriber_max_buffer_size(limits::POSE_BUFFER)
        .history_size(1)
        .max_nodes(limits::NODES)
        .open_or_create()
        .map_err(|e| err(format!("service `{name}` (poses, plumb.Pose.v1)"))(&e))
}

pub fn status(node: &Node<Ipc>, name: &str) -> Result<StatusService, OpenError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<StatusMsg>()
        .max_publishers(2)
        .max_subscribers(limits::STATUS_SUBSCRIBERS)
        .subscriber_max_buffer_size(4)
        .history_size(1)
        .max_nodes(limits::NODES)
        .open_or_create()
        .map_err(|e| err(format!("service `{name}` (status, plumb.Status.v1)"))(&e))
}

pub fn fix(node: &Node<Ipc>, name: &str) -> Result<FixService, OpenError> {
    node.service_builder(&service_name(name)?)
        .request_response::<FixRequest, FixResponse>()
        // A request whose client is gone never starts a fix.
        .enable_fire_and_forget_requests(false)
        .max_servers(1)
        .max_clients(limits::FIX_CLIENTS)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(limits::FIX_RESPONSES)
        .max_nodes(limits::NODES)
        .open_or_create()
        .map_err(|e| err(format!("service `{name}` (precision fix, plumb.FixRequest.v1 / plumb.FixResponse.v1)"))(&e))
}

/// The event service paired with `name`; `deadline` is how often its notifier promises to
/// signal (the status heartbeat), `None` for none.
pub fn events(node: &Node<Ipc>, name: &str, deadline: Option<Duration>) -> Result<EventService, OpenError> {
    let builder = node.service_builder(&service_name(name)?).event().max_nodes(limits::NODES).max_listeners(16).max_notifiers(8);
    let builder = match deadline {
        Some(d) => builder.deadline(d),
        None => builder,
    };
    builder.open_or_create().map_err(|e| err(format!("event service `{name}`"))(&e))
}

pub fn notifier(events: &EventService, name: &str) -> Result<Notifier<Ipc>, OpenError> {
    events.notifier_builder().create().map_err(|e| err(format!("notifier of `{name}`"))(&e))
}

pub fn listener(events: &EventService, name: &str) -> Result<Listener<Ipc>, OpenError> {
    events.listener_builder().create().map_err(|e| err(format!("listener of `{name}`"))(&e))
}

/// CLOCK_MONOTONIC now, nanoseconds: the clock every `*_mono_ns` field uses (Python's
/// `time.monotonic_ns()`, C's `clock_gettime(CLOCK_MONOTONIC)`).
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// Removes what iceoryx2 keeps of `prefix` after its last node is gone: its 16-byte node
/// counter (`<prefix>…global_mgmt` in /dev/shm), which iceoryx2 never removes by itself. For
/// tests and benchmarks that use a fresh prefix per run; call it only when no process of the
/// prefix runs any more. Returns the files removed.
pub fn forget_prefix(prefix: &str) -> usize {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else { return 0 };
    dir.flatten()
        .filter(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            name.starts_with(prefix) && name.ends_with(".global_mgmt")
        })
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}
