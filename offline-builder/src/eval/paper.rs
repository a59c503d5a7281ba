//! The numbers to beat: Ress et al.'s Table 1 (their hall; recall in % of all queries).

use plumb_report::Method;
use serde::Serialize;

use super::Variant;

/// The thresholds of their table, as keys of `plumb_geometry::metrics::RECALL_THRESHOLDS`.
pub const KEYS: [&str; 5] = ["0.5deg_0.02m", "1.5deg_0.05m", "3deg_0.1m", "5deg_0.5m", "10deg_1m"];

/// One row of their table.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Row {
    pub method: Method,
    pub variant: Variant,
    /// Recall in % at [`KEYS`], in that order.
    pub recall: [f64; 5],
}

/// Their HGVL (hloc-style retrieval + ALIKED + LightGlue + PnP) and SCR (DSAC*), keyframes only
/// (a) and with renders (b).
pub const RESS_ET_AL: [Row; 4] = [
    Row { method: Method::Hgvl, variant: Variant::A, recall: [40.9, 77.5, 85.7, 90.4, 92.4] },
    Row { method: Method::Hgvl, variant: Variant::B, recall: [69.3, 89.8, 92.3, 95.3, 97.4] },
    Row { method: Method::Scr, variant: Variant::A, recall: [0.0, 0.0, 1.5, 31.6, 56.4] },
    Row { method: Method::Scr, variant: Variant::B, recall: [0.0, 0.3, 2.3, 66.1, 80.4] },
];

/// Their row for `method` and `variant`.
pub fn row(method: Method, variant: Variant) -> &'static Row {
    RESS_ET_AL.iter().find(|r| r.method == method && r.variant == variant).expect("the table has every method and variant")
}
