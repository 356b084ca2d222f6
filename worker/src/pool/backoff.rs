//! Exponential back-off for calls to a server that may be gone for a while.

use std::time::Duration;

/// Delays between retries: `first`, doubled after every failure, capped at `cap`, with a
/// deterministic ±20 % spread so that the pools of a cluster do not retry in lockstep.
#[derive(Debug, Clone)]
pub struct Backoff {
    /// The first delay (default 100 ms: a restarting server on loopback is back in well under
    /// a second).
    pub first: Duration,
    /// The longest delay (default 5 s, the cap: a pool notices a returning server
    /// within 5 s).
    pub cap: Duration,
    failures: u32,
    spread_state: u64,
}

impl Default for Backoff {
    fn default() -> Backoff {
        Backoff::new(Duration::from_millis(100), Duration::from_secs(5))
    }
}

impl Backoff {
    pub fn new(first: Duration, cap: Duration) -> Backoff {
        Backoff { first, cap, failures: 0, spread_state: u64::from(std::process::id()) | 1 }
    }

    /// The delay before the next attempt; every call counts one more failure.
    pub fn next_delay(&mut self) -> Duration {
        let base = self.first.as_secs_f64() * 2f64.powi(self.failures.min(30) as i32);
        self.failures = self.failures.saturating_add(1);
        let capped = base.min(self.cap.as_secs_f64());
        // xorshift64: a spread in [0.8, 1.2), different per process, no randomness crate.
        let mut x = self.spread_state;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.spread_state = x;
        let spread = 0.8 + 0.4 * (x % 1000) as f64 / 1000.0;
        Duration::from_secs_f64((capped * spread).min(self.cap.as_secs_f64()))
    }

    /// Failures since the last success.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// A call went through: start again from `first`.
    pub fn reset(&mut self) {
        self.failures = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_up_to_the_cap_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_secs(5));
        let delays: Vec<f64> = (0..10).map(|_| b.next_delay().as_secs_f64()).collect();
        assert!((0.08..0.12).contains(&delays[0]), "{delays:?}");
        assert!((0.16..0.24).contains(&delays[1]), "{delays:?}");
        assert!((0.32..0.48).contains(&delays[2]), "{delays:?}");
        assert!(delays.iter().all(|&d| d <= 5.0), "{delays:?}");
        assert!(delays[9] >= 4.0, "capped near 5 s after many failures: {delays:?}");
        assert_eq!(b.failures(), 10);
        b.reset();
        assert!(b.next_delay() < Duration::from_millis(130));
    }
}
