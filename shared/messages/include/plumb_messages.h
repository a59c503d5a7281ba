/*
 * plumb_messages.h: the messages of plumb's live service (`plumb-run serve`) on iceoryx2,
 * version 1, for motion controllers and other C or C++ clients.
 *
 * This header is the C view of the Rust crate plumb-messages (shared/messages/src/lib.rs,
 * codes.rs, services.rs). The test shared/messages/tests/c_header.rs compiles a program against
 * it and compares the size, alignment, offset and type of every field, every constant and every
 * string below with the Rust definitions: change both together, or the test fails.
 *
 * Conventions
 * - Every payload is plain data with no implicit padding, its `version` field first
 *   (PLUMB_VERSION), and has an explicit iceoryx2 type name ending in `.v1`
 *   (PLUMB_TYPE_NAME_*). iceoryx2 compares only the type name, size and alignment of a service's
 *   payload, never its fields: a layout change is a new message version with a new type name.
 *   A client of iceoryx2's C/C++ bindings must set these type names on its services (the user
 *   header type is none: name "()", size 0, alignment 1).
 * - Enumerations travel as uint32_t codes (PLUMB_<ENUM>_<NAME> below). A reader must treat an
 *   unknown code as unknown, never as a default.
 * - Poses are camera-to-world in the bundle's map frame, metres; orientation is a unit
 *   quaternion x y z w; covariance is 6x6 row-major in ROS order (x y z rotX rotY rotZ, map
 *   frame), valid with PLUMB_POSE_FLAG_COVARIANCE.
 * - `stamp_ns` is the camera's capture stamp, echoed unchanged; `*_mono_ns` are CLOCK_MONOTONIC
 *   nanoseconds (clock_gettime(CLOCK_MONOTONIC), one clock for every process on the host).
 * - Services live under an iceoryx2 prefix (the config's global.prefix, default
 *   PLUMB_DEFAULT_PREFIX) so instances and tests stay apart. Every publish-subscribe and
 *   request-response service is paired with an event service of the same name: publishers
 *   notify it after sending, so a listener (or a WaitSet) wakes for new data.
 * - Open the services with the capacities of services.rs (PLUMB_LIMIT_* below; the pose service:
 *   max publishers 2, max subscribers 8, subscriber buffer 64, history 1, max nodes 16; the
 *   status service: max publishers 2, max subscribers 8, subscriber buffer 4, history 1; the
 *   event services: max listeners 16, max notifiers 8, max nodes 16): a service opened with
 *   other limits than it was created with is refused.
 *
 * Requires C11 (_Static_assert) or C++11.
 */
#ifndef PLUMB_MESSAGES_H
#define PLUMB_MESSAGES_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#define PLUMB_STATIC_ASSERT(cond, msg) static_assert(cond, msg)
#define PLUMB_ALIGNOF(type) alignof(type)
#else
#define PLUMB_STATIC_ASSERT(cond, msg) _Static_assert(cond, msg)
#define PLUMB_ALIGNOF(type) _Alignof(type)
#endif

/* ---- versions and limits ------------------------------------------------------------------ */

/* The message set's version; the first field of every message. */
#define PLUMB_VERSION 1u
/* The largest frame side the service accepts (pixels); larger headers are refused. */
#define PLUMB_MAX_FRAME_SIDE 8192u
/* Most frames one fix may ask for. */
#define PLUMB_MAX_FIX_FRAMES 8u
/* Longest deadline a fix may ask for, milliseconds. */
#define PLUMB_MAX_FIX_DEADLINE_MS 60000u

/* Capacities every opener asks for (services.rs `limits`). */
#define PLUMB_LIMIT_FRAME_SUBSCRIBERS 4u
#define PLUMB_LIMIT_FRAME_BUFFER 4u
#define PLUMB_LIMIT_FRAME_PUBLISHERS 2u
#define PLUMB_LIMIT_POSE_SUBSCRIBERS 8u
#define PLUMB_LIMIT_POSE_BUFFER 64u
#define PLUMB_LIMIT_STATUS_SUBSCRIBERS 8u
#define PLUMB_LIMIT_FIX_CLIENTS 4u
#define PLUMB_LIMIT_FIX_RESPONSES 10u
#define PLUMB_LIMIT_NODES 16u

/* ---- iceoryx2 type names, default prefix and service names -------------------------------- */

#define PLUMB_TYPE_NAME_FRAME_HEADER "plumb.FrameHeader.v1"
#define PLUMB_TYPE_NAME_POSE "plumb.Pose.v1"
#define PLUMB_TYPE_NAME_FIX_REQUEST "plumb.FixRequest.v1"
#define PLUMB_TYPE_NAME_FIX_RESPONSE "plumb.FixResponse.v1"
#define PLUMB_TYPE_NAME_COUNTERS "plumb.Counters.v1"
#define PLUMB_TYPE_NAME_STATUS "plumb.Status.v1"

/* Default iceoryx2 prefix of plumb's shared-memory resources (configs/runtime.toml [serve]). */
#define PLUMB_DEFAULT_PREFIX "plumb_"
/* Default service names (configs/runtime.toml [serve.services]); each also names its event
 * service. */
#define PLUMB_SERVICE_FRAMES "plumb/camera/frames"
#define PLUMB_SERVICE_POSE "plumb/pose"
#define PLUMB_SERVICE_FIX "plumb/fix"
#define PLUMB_SERVICE_STATUS "plumb/status"

/* ---- codes -------------------------------------------------------------------------------- */

/* PlumbFrameHeader.format: pixel layout of a camera frame (8 bits per channel). */
#define PLUMB_PIXEL_FORMAT_RGB8 1u
#define PLUMB_PIXEL_FORMAT_BGR8 2u
#define PLUMB_PIXEL_FORMAT_MONO8 3u

/* PlumbPoseMsg.method: which localiser produced a pose message. */
#define PLUMB_METHOD_NONE 0u
#define PLUMB_METHOD_SCR 1u  /* scene coordinate regression, every frame */
#define PLUMB_METHOD_HGVL 2u /* single-frame HGVL (re-localising after SCR was lost) */
#define PLUMB_METHOD_FIX 3u  /* a precision fix (several frames fused) */

/* PlumbPoseMsg.status: what a pose message says about its frame. */
#define PLUMB_POSE_STATUS_OK 0u
#define PLUMB_POSE_STATUS_DEGRADED 1u /* a pose, but weaker than usual: not for precision work */
#define PLUMB_POSE_STATUS_LOST 2u     /* no pose for this frame; `reason` says why */
#define PLUMB_POSE_STATUS_INVALID_INPUT 3u
#define PLUMB_POSE_STATUS_NOT_READY 4u
#define PLUMB_POSE_STATUS_SKIPPED_DEADLINE 5u /* older than the budget on arrival: not processed */

/* PlumbPoseMsg.reason, PlumbStatusMsg.last_reason: why there is no pose (or why a frame was
 * refused). */
#define PLUMB_REASON_NONE 0u
#define PLUMB_REASON_BAD_VERSION 10u         /* header version is not this message set's */
#define PLUMB_REASON_PAYLOAD_LENGTH 11u      /* payload length differs from stride x height */
#define PLUMB_REASON_FRAME_SIZE 12u          /* zero, huge, or not the camera's aspect ratio */
#define PLUMB_REASON_PIXEL_FORMAT 13u
#define PLUMB_REASON_UNKNOWN_CAMERA 14u
#define PLUMB_REASON_BAD_INTRINSICS 15u      /* override not finite or not a plausible camera */
#define PLUMB_REASON_SEQ_NOT_INCREASING 16u  /* duplicate or backward seq */
#define PLUMB_REASON_BAD_STAMP 17u           /* capture stamp in the future or absurdly old */
#define PLUMB_REASON_BAD_FRAME 18u           /* the localiser refused the frame content */
#define PLUMB_REASON_SCR_TOO_FEW_CELLS 20u
#define PLUMB_REASON_SCR_NO_HYPOTHESIS 21u
#define PLUMB_REASON_SCR_TOO_FEW_INLIERS 22u
#define PLUMB_REASON_SCR_ENGINE 23u
#define PLUMB_REASON_SCR_AMBIGUOUS 24u      /* two look-alike places explain the frame */
#define PLUMB_REASON_HGVL_FEW_KEYPOINTS 30u
#define PLUMB_REASON_HGVL_NO_CANDIDATES 31u
#define PLUMB_REASON_HGVL_PNP 32u
#define PLUMB_REASON_HGVL_ENGINE 33u
#define PLUMB_REASON_HGVL_UNTRUSTED 34u     /* a pose was solved but fails the acceptance rule */
#define PLUMB_REASON_HGVL_AMBIGUOUS 35u     /* two look-alike places explain the frame */
#define PLUMB_REASON_TRACK_LOST 36u         /* the map points tracked between fixes gave no pose */
#define PLUMB_REASON_TRACK_RECOVERING 37u   /* tracks lost; a guided fix runs beside the loop */
#define PLUMB_REASON_FRAME_TOO_OLD 40u       /* the frame was older than the budget */
#define PLUMB_REASON_NO_FRAMES 41u           /* no camera frame within the frame deadline */
#define PLUMB_REASON_MAP_NOT_READY 42u       /* the service has no map (STARTING or FAULT) */

/* PlumbStatusMsg.state: state of the service. */
#define PLUMB_SERVICE_STATE_STARTING 0u
#define PLUMB_SERVICE_STATE_READY 1u    /* services offered, no frame yet */
#define PLUMB_SERVICE_STATE_TRACKING 2u /* poses flowing */
#define PLUMB_SERVICE_STATE_LOST 3u     /* frames flowing, no pose for several frames */
#define PLUMB_SERVICE_STATE_DEGRADED 4u /* frames missing or deadlines missed */
#define PLUMB_SERVICE_STATE_FIXING 5u   /* a precision fix is running */
#define PLUMB_SERVICE_STATE_FAULT 6u
#define PLUMB_SERVICE_STATE_STOPPING 7u

/* PlumbFixResponse.kind: ACCEPTED, then PROGRESS per frame, then exactly one RESULT. */
#define PLUMB_FIX_RESPONSE_KIND_ACCEPTED 1u
#define PLUMB_FIX_RESPONSE_KIND_PROGRESS 2u
#define PLUMB_FIX_RESPONSE_KIND_RESULT 3u

/* PlumbFixResponse.code: the result of a fix. */
#define PLUMB_FIX_CODE_SUCCEEDED 0u
#define PLUMB_FIX_CODE_NO_POSE 1u         /* too few of the frames gave a pose */
#define PLUMB_FIX_CODE_DISAGREE 2u        /* the frames' poses disagree beyond the limits */
#define PLUMB_FIX_CODE_TIMEOUT 3u         /* the deadline passed first */
#define PLUMB_FIX_CODE_CANCELED 4u        /* the client went away */
#define PLUMB_FIX_CODE_BUSY 5u            /* another fix is running */
#define PLUMB_FIX_CODE_NO_FRAMES 6u       /* no usable frame arrived before the deadline */
#define PLUMB_FIX_CODE_INVALID_REQUEST 7u
#define PLUMB_FIX_CODE_NOT_READY 8u
#define PLUMB_FIX_CODE_PRIOR_CONFLICT 9u  /* fused pose outside the search radius or angle */

/* PlumbFixRequest.prior_mode: what a fix request uses as prior. */
#define PLUMB_PRIOR_MODE_NONE 0u
#define PLUMB_PRIOR_MODE_LAST_PUBLISHED 1u /* the last pose the service published */
#define PLUMB_PRIOR_MODE_GIVEN 2u          /* the pose in the request */

/* PlumbFrameHeader.flags */
#define PLUMB_FRAME_FLAG_INTRINSICS 1u /* `intrinsics` overrides the bundle's camera */

/* PlumbPoseMsg.flags */
#define PLUMB_POSE_FLAG_VALID 1u
#define PLUMB_POSE_FLAG_COVARIANCE 2u
#define PLUMB_POSE_FLAG_JUMP 4u              /* may jump relative to the previous pose */
#define PLUMB_POSE_FLAG_PRIOR_USED 8u
#define PLUMB_POSE_FLAG_DEADLINE_MISSED 16u  /* older than the budget, or published late */
#define PLUMB_POSE_FLAG_ESCALATING 32u       /* SCR lost, re-localising with HGVL by itself */

/* ---- messages ----------------------------------------------------------------------------- */

/* Header of one camera frame (service PLUMB_SERVICE_FRAMES, payload uint8_t[stride * height],
 * rows top to bottom), type name PLUMB_TYPE_NAME_FRAME_HEADER. */
typedef struct PlumbFrameHeader {
    uint32_t version;
    uint32_t format;    /* PLUMB_PIXEL_FORMAT_* */
    uint32_t camera_id; /* the camera this frame is from */
    uint32_t flags;     /* PLUMB_FRAME_FLAG_* */
    uint64_t seq;       /* +1 per frame at the source; a larger jump is an upstream gap */
    uint64_t stamp_ns;  /* capture stamp in the camera's clock (echoed in the pose) */
    uint64_t mono_ns;   /* capture time on CLOCK_MONOTONIC */
    uint32_t width;
    uint32_t height;
    uint32_t stride;       /* bytes per row (>= width x bytes per pixel) */
    float exposure_us;     /* exposure time, microseconds (0: unknown) */
    double intrinsics[4];  /* fx fy cx cy at this frame's size, with PLUMB_FRAME_FLAG_INTRINSICS */
} PlumbFrameHeader;

/* One pose per processed frame (service PLUMB_SERVICE_POSE), also when there is none (then
 * `status` and `reason` say why and PLUMB_POSE_FLAG_VALID is clear). A precision fix is
 * published here too. Type name PLUMB_TYPE_NAME_POSE. */
typedef struct PlumbPoseMsg {
    uint32_t version;
    uint32_t method; /* PLUMB_METHOD_* */
    uint32_t status; /* PLUMB_POSE_STATUS_* */
    uint32_t reason; /* PLUMB_REASON_* (0 when the pose is OK) */
    uint32_t flags;  /* PLUMB_POSE_FLAG_* */
    uint32_t inliers;
    uint64_t seq;       /* +1 per pose message published by this plumb process */
    uint64_t frame_seq; /* the frame's seq (0 for a fix, which fuses several frames) */
    uint64_t stamp_ns;  /* the frame's capture stamp, unchanged */
    uint64_t capture_mono_ns;
    uint64_t received_mono_ns;
    uint64_t published_mono_ns;
    uint64_t map_id;        /* identity of the bundle (its manifest hash) */
    uint64_t reset_counter; /* +1 whenever the pose may jump */
    double position[3];
    double orientation_xyzw[4];
    double covariance[36]; /* row-major 6x6, ROS order, map frame; with the flag */
    double confidence;     /* in [0, 1]; HGVL: P(within 1.5 deg / 5 cm), FIX: least confident frame, SCR: soft inlier share (guided path: HGVL's figure, not calibrated there) */
    double latency_ms;     /* published_mono - capture_mono, milliseconds */
    double compute_ms;     /* time spent localising this frame, milliseconds */
} PlumbPoseMsg;

/* A precision-fix request (service PLUMB_SERVICE_FIX, request-response with a response
 * stream), type name PLUMB_TYPE_NAME_FIX_REQUEST. */
typedef struct PlumbFixRequest {
    uint32_t version;
    uint32_t frames;            /* K frames to localise and fuse, 1..=PLUMB_MAX_FIX_FRAMES */
    uint64_t request_id;        /* chosen by the client, echoed in every response */
    uint64_t earliest_stamp_ns; /* only frames captured at or after this stamp; 0: any */
    uint32_t deadline_ms;       /* 1..=PLUMB_MAX_FIX_DEADLINE_MS; TIMEOUT at it */
    uint32_t prior_mode;        /* PLUMB_PRIOR_MODE_* */
    double prior_position[3];   /* with PLUMB_PRIOR_MODE_GIVEN */
    double prior_orientation_xyzw[4];
    double search_radius_m; /* a fused pose farther from the prior is refused; 0: no limit */
    double search_angle_deg;
    double max_rot_deg; /* agreement limits between the K frames; 0: the service's defaults */
    double max_trans_m;
} PlumbFixRequest;

/* One response of a fix: ACCEPTED, then PROGRESS per frame, then exactly one RESULT. Type name
 * PLUMB_TYPE_NAME_FIX_RESPONSE. */
typedef struct PlumbFixResponse {
    uint32_t version;
    uint32_t kind; /* PLUMB_FIX_RESPONSE_KIND_* */
    uint64_t request_id;
    uint32_t code;        /* PLUMB_FIX_CODE_* of a RESULT */
    uint32_t frames_done; /* frames localised so far (PROGRESS) or in all (RESULT) */
    uint32_t frames_wanted;
    uint32_t frames_localised; /* frames that gave a pose */
    uint64_t map_id;
    uint64_t stamp_ns; /* capture stamp of the newest frame used */
    double position[3];
    double orientation_xyzw[4];
    double covariance[36]; /* row-major 6x6, ROS order, map frame (RESULT with SUCCEEDED) */
    double spread_rot_deg; /* largest deviation of a kept frame's pose from the fused pose */
    double spread_trans_m;
    uint32_t inliers_min; /* fewest inliers of a kept frame */
    uint32_t inliers_total;
    double elapsed_ms; /* since the request was accepted */
} PlumbFixResponse;

/* Everything the service counts since it started (inside PlumbStatusMsg). */
typedef struct PlumbCounters {
    uint64_t frames_in;     /* frames that reached plumb (answered or overwritten) */
    uint64_t upstream_gaps; /* frames the source skipped (seq jumps) */
    uint64_t overwritten;   /* superseded by a newer frame (taken and dropped, or by the full buffer) */
    uint64_t invalid;       /* refused as bad input */
    uint64_t poses_out;
    uint64_t lost;            /* poses without a pose (LOST) */
    uint64_t deadline_misses; /* frames skipped as too old, and poses published late */
    uint64_t fixes_ok;
    uint64_t fixes_failed;
    uint64_t escalations; /* HGVL re-localisations started by the service itself */
    uint64_t reset_counter;
} PlumbCounters;

/* Health of the service (service PLUMB_SERVICE_STATUS, history 1 so a late joiner sees the
 * state), published at the status rate and on every state change. Type name
 * PLUMB_TYPE_NAME_STATUS. */
typedef struct PlumbStatusMsg {
    uint32_t version;
    uint32_t state;       /* PLUMB_SERVICE_STATE_* */
    uint32_t last_reason; /* PLUMB_REASON_* of the last pose without one */
    uint32_t pid;
    uint64_t map_id;
    uint64_t config_hash; /* xxh3 of the effective runtime config */
    uint64_t seq;
    uint64_t mono_ns;
    PlumbCounters counters;
    double latency_p50_ms;
    double latency_p99_ms;
    double latency_max_ms;
    double last_frame_age_ms; /* age of the newest frame received, ms (-1: none yet) */
    double budget_ms;         /* the frame budget, milliseconds */
} PlumbStatusMsg;

/* The sizes of lib.rs's compile-time asserts (no implicit padding anywhere). */
PLUMB_STATIC_ASSERT(sizeof(PlumbFrameHeader) == 88 && PLUMB_ALIGNOF(PlumbFrameHeader) == 8, "PlumbFrameHeader layout");
PLUMB_STATIC_ASSERT(sizeof(PlumbPoseMsg) == 456 && PLUMB_ALIGNOF(PlumbPoseMsg) == 8, "PlumbPoseMsg layout");
PLUMB_STATIC_ASSERT(sizeof(PlumbFixRequest) == 120 && PLUMB_ALIGNOF(PlumbFixRequest) == 8, "PlumbFixRequest layout");
PLUMB_STATIC_ASSERT(sizeof(PlumbFixResponse) == 424 && PLUMB_ALIGNOF(PlumbFixResponse) == 8, "PlumbFixResponse layout");
PLUMB_STATIC_ASSERT(sizeof(PlumbCounters) == 88 && PLUMB_ALIGNOF(PlumbCounters) == 8, "PlumbCounters layout");
PLUMB_STATIC_ASSERT(sizeof(PlumbStatusMsg) == 176 && PLUMB_ALIGNOF(PlumbStatusMsg) == 8, "PlumbStatusMsg layout");

#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* PLUMB_MESSAGES_H */
