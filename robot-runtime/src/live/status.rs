//! The latency window and the status message. Fixed capacity: nothing here allocates.

use heapless::HistoryBuf;

/// Latencies (capture to publish) of the last [`WINDOW`] poses.
pub const WINDOW: usize = 256;

pub struct LatencyWindow {
    recent: HistoryBuf<f32, WINDOW>,
    max_ms: f32,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        Self { recent: HistoryBuf::new(), max_ms: 0.0 }
    }
}

impl LatencyWindow {
    pub fn push(&mut self, ms: f64) {
        let ms = ms as f32;
        self.recent.write(ms);
        self.max_ms = self.max_ms.max(ms);
    }

    /// (p50, p99, max since start), nearest rank over the window; zeros before the first pose.
    pub fn summary(&self) -> (f64, f64, f64) {
        let n = self.recent.len();
        if n == 0 {
            return (0.0, 0.0, 0.0);
        }
        let mut sorted = [0f32; WINDOW];
        sorted[..n].copy_from_slice(self.recent.as_slice());
        sorted[..n].sort_unstable_by(f32::total_cmp);
        let rank = |p: f64| sorted[((p / 100.0 * n as f64).ceil() as usize).clamp(1, n) - 1] as f64;
        (rank(50.0), rank(99.0), self.max_ms as f64)
    }
}

/// The status publisher: a message at the status rate and on every state change, history 1 so
/// a late joiner sees the state at once; its event service carries the heartbeat deadline.
pub struct StatusBoard {
    publisher: iceoryx2::port::publisher::Publisher<plumb_messages::services::Ipc, plumb_messages::StatusMsg, ()>,
    notifier: iceoryx2::port::notifier::Notifier<plumb_messages::services::Ipc>,
    seq: u64,
    last_state: Option<plumb_messages::ServiceState>,
    last_sent_ns: u64,
    period_ns: u64,
}

impl StatusBoard {
    pub fn new(
        publisher: iceoryx2::port::publisher::Publisher<plumb_messages::services::Ipc, plumb_messages::StatusMsg, ()>,
        notifier: iceoryx2::port::notifier::Notifier<plumb_messages::services::Ipc>,
        rate_hz: f64,
    ) -> Self {
        Self { publisher, notifier, seq: 0, last_state: None, last_sent_ns: 0, period_ns: (1e9 / rate_hz) as u64 }
    }

    /// Publishes the status `make` builds when the state changed, a period has passed since the
    /// last one, or `force`; otherwise builds nothing (it is called on every wake of the loop).
    pub fn offer(&mut self, state: plumb_messages::ServiceState, force: bool, make: impl FnOnce() -> plumb_messages::StatusMsg) -> Result<(), String> {
        let now = plumb_messages::services::monotonic_ns();
        if !force && self.last_state == Some(state) && now.saturating_sub(self.last_sent_ns) < self.period_ns {
            return Ok(());
        }
        let mut msg = make();
        self.seq += 1;
        msg.state = state as u32;
        msg.seq = self.seq;
        msg.mono_ns = now;
        let sample = self.publisher.loan_uninit().map_err(|e| format!("status: {e:?}"))?;
        sample.write_payload(msg).send().map_err(|e| format!("status: {e:?}"))?;
        let _ = self.notifier.notify();
        self.last_state = Some(state);
        self.last_sent_ns = now;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank_over_the_last_window() {
        let mut w = LatencyWindow::default();
        assert_eq!(w.summary(), (0.0, 0.0, 0.0));
        for i in 1..=100 {
            w.push(i as f64);
        }
        assert_eq!(w.summary(), (50.0, 99.0, 100.0));
        for _ in 0..WINDOW {
            w.push(5.0);
        }
        assert_eq!(w.summary(), (5.0, 5.0, 100.0));
    }
}
