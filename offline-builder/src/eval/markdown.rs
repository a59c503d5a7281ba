//! report.md: written from the same [`EvalReport`] as report.json, so the two never disagree;
//! every number is report.json's, rounded as [`pct`], [`deg`], [`cm`] and [`ms`] say.

use std::fmt::Write;

use plumb_geometry::metrics::RECALL_THRESHOLDS;
use plumb_report::Method;

use super::{EvalReport, ResultEntry, Variant, paper};

/// Recall and shares: one decimal.
pub fn pct(x: f64) -> String {
    format!("{x:.1}")
}
/// Rotation errors: two decimals, degrees.
pub fn deg(x: Option<f64>) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{v:.2}"))
}
/// Translation errors: one decimal, centimetres.
pub fn cm(x: Option<f64>) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{:.1}", v * 100.0))
}
/// Latency: one decimal, milliseconds.
pub fn ms(x: f64) -> String {
    format!("{x:.1}")
}

/// The row label of a method on a bundle, as in Ress et al.'s table.
pub fn row_label(method: Method, variant: Variant) -> String {
    format!("{} ({})", method.label(), variant.key())
}

/// The accuracy row of one result: Table 1's thresholds, then the 7-Scenes one, then
/// localised share, wrong poses and medians.
pub fn accuracy_row(r: &ResultEntry) -> String {
    let mut s = format!("| {} plumb |", row_label(r.method, r.variant));
    for t in RECALL_THRESHOLDS {
        let _ = write!(s, " {} |", pct(r.recall.get(t.key).copied().unwrap_or(0.0)));
    }
    let _ = write!(s, " {} | {} | {} | {} |", pct(r.localized_pct), r.wrong_poses, deg(r.median_rot_deg), cm(r.median_trans_m));
    s
}

fn paper_row(method: Method, variant: Variant) -> String {
    let p = paper::row(method, variant);
    let mut s = format!("| *{} Ress et al.* |", row_label(method, variant));
    for t in RECALL_THRESHOLDS {
        match paper::KEYS.iter().position(|k| *k == t.key) {
            Some(i) => {
                let _ = write!(s, " *{}* |", pct(p.recall[i]));
            }
            None => s.push_str(" |"),
        }
    }
    s.push_str(" | | | |");
    s
}

/// The latency row of one result.
pub fn latency_row(r: &ResultEntry) -> String {
    let l = &r.latency_ms;
    format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} |",
        row_label(r.method, r.variant),
        r.queries,
        r.every,
        ms(l.p50),
        ms(l.p95),
        ms(l.p99),
        ms(l.max),
        ms(r.setup_ms)
    )
}

/// The renders-in-use row of one HGVL result.
pub fn render_use_row(r: &ResultEntry) -> String {
    let u = r.renders.unwrap_or_default();
    let share = |part: usize, all: usize| if all == 0 { "-".to_string() } else { pct(100.0 * part as f64 / all as f64) };
    format!(
        "| {} | {} of {} | {} | {} | {} of {} |",
        row_label(r.method, r.variant),
        u.render_pairs,
        u.matched_pairs,
        share(u.render_matches, u.matches),
        share(u.render_inliers, u.inliers),
        u.frames_with_render_inliers,
        r.queries
    )
}

pub fn render(r: &EvalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# plumb evaluation: {}\n", r.query.display());
    let _ = writeln!(
        s,
        "Mapping run `{}`, query run `{}` ({} frames); bundles (a) keyframes only and (b) keyframes + {} renders per keyframe. \
         Recall is the share of **all** replayed queries within each threshold (a failure is a miss); a wrong pose is one \
         published more than 10° or 1 m off ground truth.\n",
        r.mapping.display(),
        r.query.display(),
        r.query_frames,
        r.renders_per_keyframe
    );

    let _ = writeln!(s, "## Accuracy (Table 1 of Ress et al.; their hall in italics)\n");
    let mut head = String::from("| | ");
    for t in RECALL_THRESHOLDS {
        let _ = write!(head, "{}°/{:.0} cm | ", t.rot_deg, t.trans_m * 100.0);
    }
    head.push_str("localised % | wrong poses | median ° | median cm |");
    let _ = writeln!(s, "{head}");
    let _ = writeln!(s, "|{}", "---|".repeat(RECALL_THRESHOLDS.len() + 5));
    for res in &r.results {
        let _ = writeln!(s, "{}", accuracy_row(res));
        let _ = writeln!(s, "{}", paper_row(res.method, res.variant));
    }

    let _ = writeln!(s, "\n## Latency per query (ms, this machine; `plumb-run replay` in its own process)\n");
    let _ = writeln!(s, "| | queries | every | p50 | p95 | p99 | max | set-up |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for res in &r.results {
        let _ = writeln!(s, "{}", latency_row(res));
    }

    let used: Vec<&ResultEntry> = r.results.iter().filter(|res| res.renders.is_some()).collect();
    if !used.is_empty() {
        let _ = writeln!(s, "\n## Renders in use (HGVL, summed over the replayed frames)\n");
        let _ = writeln!(s, "| | pairs matched: renders of all | matches from renders % | inliers from renders % | frames with render inliers |");
        let _ = writeln!(s, "|---|---|---|---|---|");
        for res in used {
            let _ = writeln!(s, "{}", render_use_row(res));
        }
    }

    let _ = writeln!(s, "\n## Bundles\n");
    let _ = writeln!(
        s,
        "| | views (keyframes + renders) | renders accepted of sampled | size MiB | KiB per view: all / view data | build s (stages computed) | build peak memory MiB |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for b in &r.bundles {
        let computed: Vec<&str> = b.build.stages.iter().filter(|st| st.outcome != crate::build::StageOutcome::Cached).map(|st| st.stage).collect();
        let _ = writeln!(
            s,
            "| ({}) {} | {} + {} | {} of {} | {:.1} | {:.1} / {:.1} | {:.1} ({}) | {} |",
            b.variant.key(),
            b.label,
            b.keyframe_views,
            b.render_views,
            b.build.renders_accepted,
            b.build.render_candidates,
            b.build.bundle_bytes as f64 / (1024.0 * 1024.0),
            b.build.bytes_per_view / 1024.0,
            b.build.view_data_bytes_per_view / 1024.0,
            b.build.total_seconds,
            computed.join(", "),
            b.build.peak_rss_mib.map(|m| format!("{m:.0}")).unwrap_or_else(|| "-".into())
        );
    }

    let _ = writeln!(s, "\n## Figures\n");
    for f in r.files.iter().filter(|f| f.ends_with(".png")) {
        let _ = writeln!(s, "![{f}]({f})\n");
    }

    let _ = writeln!(s, "## Provenance\n");
    let _ = writeln!(s, "- command: `{}`", r.command.join(" "));
    let _ = writeln!(s, "- plumb {} at commit `{}`", r.version, r.commit);
    let _ = writeln!(s, "- machine: {}", r.machine.summary());
    let _ = writeln!(
        s,
        "- wall time {:.0} s; effective builder and runtime settings, per-stage latency and per-frame results in report.json and replays/",
        r.wall_seconds
    );
    s
}
