//! A peer that speaks another struct under the same service name (another version, another
//! layout) is refused when it opens the service, with an error naming the service and the
//! message type: iceoryx2 compares the type name, size and alignment, never the fields, which
//! is why every struct carries a versioned type name.

// The ZeroCopySend derive expands to `unsafe impl`; both structs are #[repr(C)] plain data.
#![allow(unsafe_code)]

use iceoryx2::prelude::*;
use plumb_messages::services;

/// A "v2" pose of another size that a newer controller might publish.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("plumb.Pose.v2")]
struct PoseV2 {
    version: u32,
    extra: [f64; 60],
}

/// Same size and alignment as the v1 pose but another type name.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("someone.Else.v1")]
struct Impostor {
    bytes: [u64; 57],
}

#[test]
fn a_peer_with_another_type_or_size_is_refused_by_name() {
    const _: () = assert!(size_of::<Impostor>() == size_of::<plumb_messages::PoseMsg>());
    let prefix = format!("plumb_m{}_", std::process::id());
    let node = services::node(&prefix, "mismatch").unwrap();
    let name = "plumb/test/pose";
    let pose = services::pose(&node, name).unwrap();
    let _publisher = pose.publisher_builder().create().unwrap();
    let service_name: ServiceName = name.try_into().unwrap();
    let v2 = node.service_builder(&service_name).publish_subscribe::<PoseV2>().open();
    assert!(v2.is_err(), "a v2 pose opened the v1 service");
    let impostor = node.service_builder(&service_name).publish_subscribe::<Impostor>().open();
    assert!(impostor.is_err(), "a same-size struct of another type name opened the service");
    // plumb's own opener says which service and message it wanted.
    drop(_publisher);
    drop(pose);
    let other = node.service_builder(&service_name).publish_subscribe::<PoseV2>().open_or_create().unwrap();
    let e = services::pose(&node, name).unwrap_err().to_string();
    assert!(e.contains(name) && e.contains("plumb.Pose.v1"), "{e}");
    drop(other);
    drop(node);
    services::forget_prefix(&prefix);
}
