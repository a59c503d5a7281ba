#!/usr/bin/env python3
"""Reads plumb's live poses (and status) over iceoryx2 and prints them as JSON lines.

A client in a second language for `plumb-run serve`: it opens the pose service (and the status
service, when there is one) under an iceoryx2 prefix and prints one JSON object per message,
every field by its name, floats at full precision (non-finite ones as null), arrays as lists:

    {"type": "pose", "version": 1, "method": 1, ..., "position": [x, y, z], ...}
    {"type": "status", "version": 1, "state": 2, ..., "counters": {"frames_in": 10, ...}, ...}

Codes are the numbers of shared/messages/include/plumb_messages.h (PLUMB_POSE_STATUS_OK, ...).
The ctypes structs below mirror that header and the Rust crate plumb-messages;
shared/messages/tests/c_header.rs checks them field by field (`--layout`).

Needs the `iceoryx2` 0.10.0 wheel (x86_64; scripts/setup.sh installs it into
$PLUMB_CACHE/tools-venv). Usage:

    tools-venv/bin/python tools/plumb_pose_client.py [--prefix plumb_] [--count N] [--duration S]

Exit status: 0 when done (--count poses printed, --duration elapsed, or interrupted), 1 when
--duration ended before --count poses came, 2 when the wheel is missing or the pose service did
not appear within --wait seconds.
"""

import argparse
import ctypes
import json
import math
import signal
import sys
import time

# ---- the messages (plumb_messages.h, shared/messages/src/lib.rs) -------------------------------

u32 = ctypes.c_uint32
u64 = ctypes.c_uint64
f32 = ctypes.c_float
f64 = ctypes.c_double


class FrameHeader(ctypes.Structure):
    """Header of one camera frame (payload: stride * height bytes)."""

    _fields_ = [
        ("version", u32),
        ("format", u32),
        ("camera_id", u32),
        ("flags", u32),
        ("seq", u64),
        ("stamp_ns", u64),
        ("mono_ns", u64),
        ("width", u32),
        ("height", u32),
        ("stride", u32),
        ("exposure_us", f32),
        ("intrinsics", f64 * 4),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.FrameHeader.v1"


class PoseMsg(ctypes.Structure):
    """One pose per processed frame, also when there is none (status and reason say why)."""

    _fields_ = [
        ("version", u32),
        ("method", u32),
        ("status", u32),
        ("reason", u32),
        ("flags", u32),
        ("inliers", u32),
        ("seq", u64),
        ("frame_seq", u64),
        ("stamp_ns", u64),
        ("capture_mono_ns", u64),
        ("received_mono_ns", u64),
        ("published_mono_ns", u64),
        ("map_id", u64),
        ("reset_counter", u64),
        ("position", f64 * 3),
        ("orientation_xyzw", f64 * 4),
        ("covariance", f64 * 36),
        ("confidence", f64),
        ("latency_ms", f64),
        ("compute_ms", f64),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.Pose.v1"


class FixRequest(ctypes.Structure):
    """A precision-fix request."""

    _fields_ = [
        ("version", u32),
        ("frames", u32),
        ("request_id", u64),
        ("earliest_stamp_ns", u64),
        ("deadline_ms", u32),
        ("prior_mode", u32),
        ("prior_position", f64 * 3),
        ("prior_orientation_xyzw", f64 * 4),
        ("search_radius_m", f64),
        ("search_angle_deg", f64),
        ("max_rot_deg", f64),
        ("max_trans_m", f64),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.FixRequest.v1"


class FixResponse(ctypes.Structure):
    """One response of a fix: ACCEPTED, PROGRESS per frame, exactly one RESULT."""

    _fields_ = [
        ("version", u32),
        ("kind", u32),
        ("request_id", u64),
        ("code", u32),
        ("frames_done", u32),
        ("frames_wanted", u32),
        ("frames_localised", u32),
        ("map_id", u64),
        ("stamp_ns", u64),
        ("position", f64 * 3),
        ("orientation_xyzw", f64 * 4),
        ("covariance", f64 * 36),
        ("spread_rot_deg", f64),
        ("spread_trans_m", f64),
        ("inliers_min", u32),
        ("inliers_total", u32),
        ("elapsed_ms", f64),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.FixResponse.v1"


class Counters(ctypes.Structure):
    """Everything the service counts since it started (inside StatusMsg)."""

    _fields_ = [
        ("frames_in", u64),
        ("upstream_gaps", u64),
        ("overwritten", u64),
        ("invalid", u64),
        ("poses_out", u64),
        ("lost", u64),
        ("deadline_misses", u64),
        ("fixes_ok", u64),
        ("fixes_failed", u64),
        ("escalations", u64),
        ("reset_counter", u64),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.Counters.v1"


class StatusMsg(ctypes.Structure):
    """Health of the service (history 1: a late joiner sees the state)."""

    _fields_ = [
        ("version", u32),
        ("state", u32),
        ("last_reason", u32),
        ("pid", u32),
        ("map_id", u64),
        ("config_hash", u64),
        ("seq", u64),
        ("mono_ns", u64),
        ("counters", Counters),
        ("latency_p50_ms", f64),
        ("latency_p99_ms", f64),
        ("latency_max_ms", f64),
        ("last_frame_age_ms", f64),
        ("budget_ms", f64),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name; it must equal the Rust `#[type_name]`."""
        return "plumb.Status.v1"


MESSAGES = [FrameHeader, PoseMsg, FixRequest, FixResponse, Counters, StatusMsg]

# Defaults and the capacities services.rs opens the services with: a service opened with other
# limits than it was created with is refused.
DEFAULT_PREFIX = "plumb_"
SERVICE_POSE = "plumb/pose"
SERVICE_STATUS = "plumb/status"
LIMIT_POSE_SUBSCRIBERS = 8
LIMIT_POSE_BUFFER = 64
LIMIT_STATUS_SUBSCRIBERS = 8
LIMIT_NODES = 16
POSE_MAX_PUBLISHERS = 2
STATUS_MAX_PUBLISHERS = 2
STATUS_BUFFER = 4
HISTORY = 1
EVENT_MAX_LISTENERS = 16
EVENT_MAX_NOTIFIERS = 8

SERVICE_OPEN_RETRY_S = 0.2
# Open errors that go away when the service's creator is done (or plumb restarts); any other
# (incompatible types or limits, permissions) is final.
TRANSIENT_OPEN_ERRORS = ("DoesNotExist", "HangsInCreation", "IsMarkedForDestruction")
STATUS_OPEN_RETRY_S = 1.0
WAKE_TIMEOUT_MS = 100


# ---- JSON --------------------------------------------------------------------------------------


def to_json_value(value):
    """A ctypes field value as JSON: structs as objects, arrays as lists, NaN/inf as null."""
    if isinstance(value, ctypes.Structure):
        return {name: to_json_value(getattr(value, name)) for name, _ in value._fields_}
    if isinstance(value, ctypes.Array):
        return [to_json_value(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def message_json(kind, msg):
    """One output line: `type` first, then every field in declaration order."""
    return json.dumps({"type": kind, **to_json_value(msg)}, allow_nan=False)


# ---- layout facts (checked against Rust by shared/messages/tests/c_header.rs) -----------------

C_TYPES = {u32: "uint32_t", u64: "uint64_t", f32: "float", f64: "double"}


def c_type(t):
    """The C spelling of a ctypes field type, as the header writes it."""
    if issubclass(t, ctypes.Array):
        return "%s[%d]" % (c_type(t._type_), t._length_)
    if issubclass(t, ctypes.Structure):
        return "Plumb" + t.__name__
    return C_TYPES.get(t, t.__name__)


def screaming_snake(camel):
    """`FrameHeader` -> `FRAME_HEADER`."""
    return "".join("_" + c if c.isupper() and i > 0 else c for i, c in enumerate(camel)).upper()


def layout_facts():
    """`key=value` lines with the keys of the C header test: sizes, offsets, types, constants."""
    lines = []
    for m in MESSAGES:
        name = "Plumb" + m.__name__
        lines.append("%s size=%d" % (name, ctypes.sizeof(m)))
        lines.append("%s align=%d" % (name, ctypes.alignment(m)))
        for field, t in m._fields_:
            lines.append("%s.%s offset=%d" % (name, field, getattr(m, field).offset))
            lines.append("%s.%s size=%d" % (name, field, getattr(m, field).size))
            lines.append("%s.%s type=%s" % (name, field, c_type(t)))
        short = m.type_name()[len("plumb.") : -len(".v1")]
        lines.append('PLUMB_TYPE_NAME_%s="%s"' % (screaming_snake(short), m.type_name()))
    lines.append('PLUMB_DEFAULT_PREFIX="%s"' % DEFAULT_PREFIX)
    lines.append('PLUMB_SERVICE_POSE="%s"' % SERVICE_POSE)
    lines.append('PLUMB_SERVICE_STATUS="%s"' % SERVICE_STATUS)
    lines.append("PLUMB_LIMIT_POSE_SUBSCRIBERS=%d" % LIMIT_POSE_SUBSCRIBERS)
    lines.append("PLUMB_LIMIT_POSE_BUFFER=%d" % LIMIT_POSE_BUFFER)
    lines.append("PLUMB_LIMIT_STATUS_SUBSCRIBERS=%d" % LIMIT_STATUS_SUBSCRIBERS)
    lines.append("PLUMB_LIMIT_NODES=%d" % LIMIT_NODES)
    return lines


# ---- iceoryx2 ----------------------------------------------------------------------------------


def log(text):
    print("plumb_pose_client: " + text, file=sys.stderr, flush=True)


def make_node(iox2, prefix):
    """A node under `prefix`: iceoryx2's defaults (never a config file found on disk), with the
    prefix as global.prefix, as services.rs `config(prefix)` does."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(prefix)
    return (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("plumb-pose-client"))
        .config(config)
        # Python keeps SIGINT (KeyboardInterrupt) and our SIGTERM handler.
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )


def open_pose(iox2, node, name):
    """The pose service and its event service, opened (never created) like services.rs pose()."""
    service = (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(PoseMsg)
        .max_publishers(POSE_MAX_PUBLISHERS)
        .max_subscribers(LIMIT_POSE_SUBSCRIBERS)
        .subscriber_max_buffer_size(LIMIT_POSE_BUFFER)
        .history_size(HISTORY)
        .max_nodes(LIMIT_NODES)
        .open()
    )
    return service, open_events(iox2, node, name)


def open_status(iox2, node, name):
    """The status service, opened like services.rs status()."""
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(StatusMsg)
        .max_publishers(STATUS_MAX_PUBLISHERS)
        .max_subscribers(LIMIT_STATUS_SUBSCRIBERS)
        .subscriber_max_buffer_size(STATUS_BUFFER)
        .history_size(HISTORY)
        .max_nodes(LIMIT_NODES)
        .open()
    )


def open_events(iox2, node, name):
    """The event service paired with `name` (services.rs events(); its deadline is not asked)."""
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .event()
        .max_nodes(LIMIT_NODES)
        .max_listeners(EVENT_MAX_LISTENERS)
        .max_notifiers(EVENT_MAX_NOTIFIERS)
        .open()
    )


def drain(subscriber, kind, message_type, on_message):
    """Prints every sample waiting in `subscriber`; returns how many."""
    n = 0
    while True:
        sample = subscriber.receive()
        if sample is None:
            return n
        msg = message_type.from_buffer_copy(sample.payload().contents)
        sample.delete()
        on_message(kind, msg)
        n += 1


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="iceoryx2 prefix (default %(default)s)")
    p.add_argument("--service", default=SERVICE_POSE, help="pose service (default %(default)s)")
    p.add_argument(
        "--status-service",
        default=SERVICE_STATUS,
        help="status service, '' for none (default %(default)s; read when it exists)",
    )
    p.add_argument("--count", type=int, help="stop after this many poses")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument(
        "--wait", type=float, default=10.0, help="seconds to wait for the pose service to appear (default %(default)s)"
    )
    p.add_argument("--layout", action="store_true", help="print the structs' layout facts and exit (no iceoryx2)")
    args = p.parse_args(argv)
    if args.count is not None and args.count < 1:
        p.error("--count must be at least 1")
    if args.duration is not None and not args.duration > 0:
        p.error("--duration must be positive")
    return args


def main(argv):
    args = parse_args(argv)
    if args.layout:
        print("\n".join(layout_facts()))
        return 0
    try:
        import iceoryx2 as iox2
    except ImportError as e:
        log("the iceoryx2 Python wheel is not importable (%s): pip install iceoryx2==0.10.0" % e)
        return 2

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    started = time.monotonic()
    end = started + args.duration if args.duration is not None else None

    node = make_node(iox2, args.prefix)
    give_up = started + args.wait
    while True:
        try:
            pose_service, pose_events = open_pose(iox2, node, args.service)
            break
        except (iox2.PublishSubscribeOpenError, iox2.EventOpenError) as e:
            if str(e) not in TRANSIENT_OPEN_ERRORS:
                log("cannot open the pose service `%s` under prefix `%s`: %r" % (args.service, args.prefix, e))
                return 2
            if time.monotonic() >= give_up or stop:
                log("no pose service `%s` under prefix `%s` within %gs: %r" % (args.service, args.prefix, args.wait, e))
                return 2
            time.sleep(SERVICE_OPEN_RETRY_S)
    poses = pose_service.subscriber_builder().create()
    listener = pose_events.listener_builder().create()
    log("subscribed to `%s` under prefix `%s`" % (args.service, args.prefix))

    status = None
    next_status_try = 0.0
    printed = 0

    def on_message(kind, msg):
        print(message_json(kind, msg), flush=True)

    try:
        while not stop:
            if args.status_service and status is None and time.monotonic() >= next_status_try:
                try:
                    status = open_status(iox2, node, args.status_service).subscriber_builder().create()
                except iox2.PublishSubscribeOpenError as e:
                    if str(e) not in TRANSIENT_OPEN_ERRORS:
                        log("cannot open the status service `%s`: %r" % (args.status_service, e))
                        return 2
                    next_status_try = time.monotonic() + STATUS_OPEN_RETRY_S
            if status is not None:
                drain(status, "status", StatusMsg, on_message)
            remaining = None if args.count is None else args.count - printed
            while remaining != 0:
                sample = poses.receive()
                if sample is None:
                    break
                msg = PoseMsg.from_buffer_copy(sample.payload().contents)
                sample.delete()
                on_message("pose", msg)
                printed += 1
                remaining = None if args.count is None else remaining - 1
            if remaining == 0 or (end is not None and time.monotonic() >= end):
                break
            try:
                # Publishers notify after sending; the timeout keeps status, --duration and
                # signals responsive when none does.
                listener.timed_wait(iox2.Duration.from_millis(WAKE_TIMEOUT_MS))
            except iox2.ListenerWaitError:
                pass
    except KeyboardInterrupt:
        stop.append("SIGINT")
    finally:
        # Release the ports first; the services and the node go with this frame.
        for port in (status, poses, listener):
            if port is not None:
                port.delete()
    if args.count is not None and printed < args.count and not stop:
        log("%d of %d poses within --duration" % (printed, args.count))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
