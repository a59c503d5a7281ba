//! The `u32` codes of the messages as typed enums. `TryFrom<u32>` refuses unknown codes;
//! `name()` is the spelling used in JSON output and the C header (`PLUMB_<ENUM>_<NAME>`).

/// A code the enum does not have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    pub kind: &'static str,
    pub code: u32,
}

impl std::fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown {} code {}", self.kind, self.code)
    }
}

impl std::error::Error for UnknownCode {}

macro_rules! codes {
    ($(#[$doc:meta])* $name:ident { $($(#[$vdoc:meta])* $variant:ident = $value:literal => $text:literal,)+ }) => {
        $(#[$doc])*
        #[repr(u32)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$vdoc])* $variant = $value,)+
        }

        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant,)+];

            /// Upper-case name (JSON, logs, the C header's constant suffix).
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownCode;
            fn try_from(code: u32) -> Result<Self, UnknownCode> {
                match code {
                    $($value => Ok($name::$variant),)+
                    _ => Err(UnknownCode { kind: stringify!($name), code }),
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

codes! {
    /// Pixel layout of a camera frame (8 bits per channel).
    PixelFormat {
        Rgb8 = 1 => "RGB8",
        Bgr8 = 2 => "BGR8",
        Mono8 = 3 => "MONO8",
    }
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> u32 {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Mono8 => 1,
        }
    }
}

codes! {
    /// Which localiser produced a pose message.
    Method {
        None = 0 => "NONE",
        /// Scene coordinate regression, every frame.
        Scr = 1 => "SCR",
        /// Single-frame HGVL (the service re-localising after SCR was lost).
        Hgvl = 2 => "HGVL",
        /// A precision fix (several frames fused).
        Fix = 3 => "FIX",
    }
}

codes! {
    /// What a pose message says about its frame.
    PoseStatus {
        Ok = 0 => "OK",
        /// A pose, but weaker than usual (low confidence); do not act on it for precision work.
        Degraded = 1 => "DEGRADED",
        /// No pose for this frame; `reason` says why.
        Lost = 2 => "LOST",
        InvalidInput = 3 => "INVALID_INPUT",
        NotReady = 4 => "NOT_READY",
        /// The frame was already older than the budget when it arrived: not processed.
        SkippedDeadline = 5 => "SKIPPED_DEADLINE",
    }
}

codes! {
    /// Why there is no pose (or why a frame was refused).
    Reason {
        None = 0 => "NONE",
        /// Header version is not this message set's.
        BadVersion = 10 => "BAD_VERSION",
        /// Payload length differs from stride x height.
        PayloadLength = 11 => "PAYLOAD_LENGTH",
        /// Zero, huge, or not the bundle camera's aspect ratio.
        FrameSize = 12 => "FRAME_SIZE",
        PixelFormat = 13 => "PIXEL_FORMAT",
        UnknownCamera = 14 => "UNKNOWN_CAMERA",
        /// Intrinsics override not finite or not a plausible camera.
        BadIntrinsics = 15 => "BAD_INTRINSICS",
        /// seq did not increase (duplicate or backward).
        SeqNotIncreasing = 16 => "SEQ_NOT_INCREASING",
        /// Capture stamp in the future or absurdly old.
        BadStamp = 17 => "BAD_STAMP",
        /// Localiser refused the frame content (e.g. non-finite values after conversion).
        BadFrame = 18 => "BAD_FRAME",
        ScrTooFewCells = 20 => "SCR_TOO_FEW_CELLS",
        ScrNoHypothesis = 21 => "SCR_NO_HYPOTHESIS",
        ScrTooFewInliers = 22 => "SCR_TOO_FEW_INLIERS",
        ScrEngine = 23 => "SCR_ENGINE",
        /// Two look-alike places (region codes) explain the frame: no pose rather than one.
        ScrAmbiguous = 24 => "SCR_AMBIGUOUS",
        HgvlFewKeypoints = 30 => "HGVL_FEW_KEYPOINTS",
        HgvlNoCandidates = 31 => "HGVL_NO_CANDIDATES",
        HgvlPnp = 32 => "HGVL_PNP",
        HgvlEngine = 33 => "HGVL_ENGINE",
        /// A pose was solved but fails HGVL's acceptance rule (`[hgvl.acceptance]`).
        HgvlUntrusted = 34 => "HGVL_UNTRUSTED",
        /// Two look-alike places explain the frame: no pose rather than one of them.
        HgvlAmbiguous = 35 => "HGVL_AMBIGUOUS",
        /// The map points tracked between fixes gave no pose (`[track]`).
        TrackLost = 36 => "TRACK_LOST",
        /// The tracks were lost and a guided fix runs beside the loop to resume them.
        TrackRecovering = 37 => "TRACK_RECOVERING",
        /// The frame was older than the budget.
        FrameTooOld = 40 => "FRAME_TOO_OLD",
        /// No camera frame within the frame deadline.
        NoFrames = 41 => "NO_FRAMES",
        /// The service has no map (STARTING or FAULT).
        MapNotReady = 42 => "MAP_NOT_READY",
    }
}

codes! {
    /// State of the service in its status message.
    ServiceState {
        Starting = 0 => "STARTING",
        /// Services offered, no frame yet.
        Ready = 1 => "READY",
        /// Poses flowing.
        Tracking = 2 => "TRACKING",
        /// Frames flowing, no pose for several frames.
        Lost = 3 => "LOST",
        /// Frames missing (camera stalled or gone) or deadlines missed.
        Degraded = 4 => "DEGRADED",
        /// A precision fix is running.
        Fixing = 5 => "FIXING",
        Fault = 6 => "FAULT",
        Stopping = 7 => "STOPPING",
    }
}

codes! {
    /// Which response of a fix's stream this is.
    FixResponseKind {
        Accepted = 1 => "ACCEPTED",
        Progress = 2 => "PROGRESS",
        Result = 3 => "RESULT",
    }
}

codes! {
    /// The result of a fix.
    FixCode {
        Succeeded = 0 => "SUCCEEDED",
        /// Too few of the frames gave a pose.
        NoPose = 1 => "NO_POSE",
        /// The frames' poses disagree beyond the agreement limits.
        Disagree = 2 => "DISAGREE",
        /// The deadline passed first.
        Timeout = 3 => "TIMEOUT",
        /// The client went away.
        Canceled = 4 => "CANCELED",
        /// Another fix is running.
        Busy = 5 => "BUSY",
        /// No usable frame arrived before the deadline.
        NoFrames = 6 => "NO_FRAMES",
        InvalidRequest = 7 => "INVALID_REQUEST",
        NotReady = 8 => "NOT_READY",
        /// The fused pose is outside the request's search radius or angle around its prior.
        PriorConflict = 9 => "PRIOR_CONFLICT",
    }
}

codes! {
    /// What a fix request uses as prior.
    PriorMode {
        None = 0 => "NONE",
        /// The last pose the service published.
        LastPublished = 1 => "LAST_PUBLISHED",
        /// The pose in the request.
        Given = 2 => "GIVEN",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_unknown_codes_are_refused() {
        for r in Reason::ALL {
            assert_eq!(Reason::try_from(*r as u32), Ok(*r));
        }
        assert_eq!(FixCode::try_from(99), Err(UnknownCode { kind: "FixCode", code: 99 }));
        assert!(PixelFormat::try_from(0).is_err());
        assert_eq!(PixelFormat::Mono8.bytes_per_pixel(), 1);
    }
}
